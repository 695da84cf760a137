"""SmolLM2-135M's GGUF through transformers (gguf_file=, offline) constrained by outlines."""
from __future__ import annotations

import pytest

import backends
from benchmarks.backend_bench import messages
from grammars import action_format

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def model():
    b = backends.load("smollm2-135m", backend="hf")
    yield b
    b.close()


def test_twenty_decisions_all_valid(model):
    fmt = action_format("apply_throttle")
    decisions = [model.decide(messages(k), fmt, max_tokens=40) for k in range(20)]
    assert [(d.text, d.error) for d in decisions if d.action is None] == []
    for d in decisions:
        assert fmt.grammar.matches(d.text)  # the regex given to outlines is the GBNF language
        assert all(-1.0 <= x <= 1.0 for x in d.action.throttle)
    assert model.describe()["backend"] == "hf" and model.count_tokens("0.75") == 4


def test_json_schema_output_type_and_discrete_format():
    b = backends.load("smollm2-135m", backend="hf", output="json_schema")
    try:
        d = b.decide(messages(0), action_format("perform_action"), max_tokens=40)
        assert d.action is not None, (d.text, d.error)
    finally:
        b.close()
