"""One owner per setting: an engine or an executor registered at run time is a name every reader
accepts (models.toml, `--backend`, a study file, `--executor`), and a latency is parsed in one place."""
from __future__ import annotations

from typing import Any

import pytest

import backends
from agent.cli import _parser
from agent.latency import Latency
from backends.base import Backend, Decision
from backends.registry import load_registry
from comparison.cli import make_executor
from comparison.running import executors
from comparison.running.executor import LocalExecutor
from comparison.running.study import StudyError, build


class EchoBackend(Backend):
    """An engine of a user's: never asked anything here, only named."""

    name = "echo"

    def __init__(self, model: Any, **options: Any) -> None:
        self.model_name, self.options = str(model), options

    def _decide(self, messages, fmt, *, max_tokens, temperature, seed) -> Decision:  # pragma: no cover
        raise NotImplementedError

    def count_tokens(self, text: str) -> int:
        return len(text.split())

    @property
    def context_length(self) -> int:
        return 2048

    def describe(self) -> dict[str, Any]:
        return {"backend": self.name, "model": self.model_name}


@pytest.fixture
def echo():
    backends.register_backend("echo", EchoBackend)
    yield
    backends.BACKENDS.pop("echo", None)


def test_a_registered_engine_is_a_name_models_toml_the_cli_and_a_study_accept(echo, tmp_path, monkeypatch):
    toml = tmp_path / "models.toml"
    toml.write_text('[models.mine]\ndescription = "a served model"\nbackends = ["echo"]\nmodel = "mine"\n'
                    'parameters = "?"\ncontext_length = 2048\nlicence = "?"\n')
    monkeypatch.setenv("LSO_MODELS_TOML", str(toml))
    assert load_registry()["mine"].backends == ("echo",)
    assert _parser().parse_args(["run", "--backend", "echo"]).backend == "echo"
    assert backends.backend_class("echo") is EchoBackend and backends.engine_for("mine") == "echo"
    study = build({"name": "s", "models": [{"name": "mine", "backend": "echo"}], "strategies": ["compact"],
                   "scenarios": ["pe1_e1_i3"]}, "s.toml")
    assert {j.backend for j in study.jobs} == {"echo"}


def test_an_unregistered_engine_is_refused_by_every_reader(tmp_path):
    with pytest.raises(SystemExit):
        _parser().parse_args(["run", "--backend", "echo"])
    with pytest.raises(StudyError, match="unknown backend 'echo'; choose from llamacpp, hf, openai"):
        build({"name": "s", "models": [{"name": "m", "backend": "echo"}], "scenarios": ["pe1_e1_i3"]}, "s.toml")


class Inline(LocalExecutor):
    """An executor of a user's (this machine's processes under another name)."""

    name = "inline"


def test_a_registered_executor_is_a_name_a_study_and_the_command_accept():
    executors.register("inline", Inline)
    try:
        study = build({"name": "s", "baselines": ["naive"], "scenarios": ["pe1_e1_i3"], "executor": "inline"}, "s.toml")
        assert study.executor == "inline"
        assert isinstance(make_executor("inline", address=None, workers=1), Inline)
        assert isinstance(make_executor("local", address=None, workers=1), LocalExecutor)
    finally:
        executors.EXECUTORS.pop("inline", None)
    with pytest.raises(StudyError, match="executor 'inline': choose from local, ray"):
        build({"name": "s", "baselines": ["naive"], "scenarios": ["pe1_e1_i3"], "executor": "inline"}, "s.toml")


def test_a_latency_is_parsed_once_into_one_value():
    assert Latency.parse(" Calibrated ") == Latency("calibrated") and Latency.parse("250").value == 250.0
    assert Latency.parse(250) == Latency("fixed", 250.0) and Latency.parse(None) == Latency("none")
    assert [Latency.parse(s).known_s for s in ("none", "1500", "measured", "calibrated")] == [0.0, 1.5, None, None]
    # a baseline asks no model: under calibrated latency it is charged none, every other setting kept
    assert Latency.parse("calibrated").without_model() == Latency("none")
    assert Latency.parse("500").without_model() == Latency("fixed", 500.0)
    for bad, says in (("fast", "is not valid"), ("-1", "must be a finite number"), ("inf", "must be a finite number")):
        with pytest.raises(ValueError, match=says):
            Latency.parse(bad)
    with pytest.raises(ValueError, match="needs a cost model"):
        Latency.parse("calibrated").charger()
