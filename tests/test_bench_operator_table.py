"""`make bench` from a fresh clone runs to its end: the operator table skips a model whose file is
not installed here (the tuned Qwen, whose base `make setup` does not fetch) with one line naming
the fetch command, and still times the models that are here."""
from __future__ import annotations

import pytest

from benchmarks import agent_bench

pytestmark = pytest.mark.slow


def test_a_tuned_model_whose_base_is_not_installed_is_skipped_in_one_line(tmp_path, monkeypatch, capsys):
    # an empty model cache: the Qwen's parts and its Q4_0 are nowhere, as after `make setup`;
    # SmolLM2 is used in place from its package, so its tuned model still flies
    monkeypatch.setenv("LSO_MODEL_CACHE", str(tmp_path / "cache"))
    rows = agent_bench.run(["smollm2-135m-mpc-discrete", "qwen2.5-coder-0.5b-q4_0-mpc-discrete"], n=1)
    assert capsys.readouterr().out.splitlines() == ["skipped qwen2.5-coder-0.5b-q4_0-mpc-discrete: it needs qwen2.5-coder-0.5b, which is not "
                    "installed; fetch it with `agent models fetch qwen2.5-coder-0.5b`"]
    assert [(r["model"], r["strategy"], r["n"], r["valid"]) for r in rows] == [
        ("smollm2-135m-mpc-discrete", "tuned+discrete", 1, "2/2")]
    assert rows[0]["p50_ms"] > 0
    assert "<- goal" in agent_bench.format_table(rows)  # the table still prints with its goal beside it


def test_a_merged_model_is_missing_only_when_the_file_it_is_merged_into_is(tmp_path, monkeypatch):
    """The decision table (benchmarks.decision_bench) flies the merged models; a merged file is made
    on first use from the file its adapter is merged into, so only that file's absence skips it."""
    monkeypatch.setenv("LSO_MODEL_CACHE", str(tmp_path / "cache"))
    assert agent_bench.missing("smollm2-135m-q4_0-mpc-dagger-merged") is None  # SmolLM2's package is installed
    assert agent_bench.missing("qwen2.5-coder-0.5b-q4_0-mpc-discrete-merged") == (
        "skipped qwen2.5-coder-0.5b-q4_0-mpc-discrete-merged: it needs qwen2.5-coder-0.5b, which is not installed; "
        "fetch it with `agent models fetch qwen2.5-coder-0.5b`")
