"""A history longer than the model's context (a miscounted budget, a server with a smaller context
than it was given): a counted `context overflow` failure, the history is cut shorter, and the
episode flies on instead of failing every decision from there to the end."""
from __future__ import annotations

import pytest

import backends
import sim
from agent import LLMOperator, run_episode
from agent.transcript import read

pytestmark = pytest.mark.slow


def test_a_prompt_over_the_context_shortens_the_history_and_the_episode_flies_on(tmp_path):
    model = backends.load("smollm2-135m", n_ctx=1024, threads=2)
    operator = LLMOperator(model, "compact", context_budget=6000)  # counts on far more room than there is
    path = tmp_path / "t.jsonl"
    result = run_episode(sim.make("pe1_e1_i3", episode_timeout=120.0), operator, seed=0, latency="none",
                         transcript=path)
    decisions = [r for r in read(path) if r["type"] == "decision"]
    overflow = [d for d in decisions if (d["error"] or "").startswith("context overflow: prompt is ")]
    assert result.info["complete"] and result.decisions == len(decisions) == 24
    assert 1 <= len(overflow) <= 3 and result.failure_reasons["context overflow"] == len(overflow)
    assert operator.conversation.budget < 1024  # learnt from the refusal
    last = decisions.index(overflow[-1])
    assert last < len(decisions) - 1 and all(d["command"] is not None for d in decisions[last + 1:])
