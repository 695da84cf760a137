"""The paper's long few-shot prompts fit the on-board 2k context for a whole episode: the history
leaves room for the reply the backend will ask for, and pinned few-shot turns give way when they
alone would overflow. Real llama.cpp backend (its tokenizer, chat template and context check) and
the real simulator; only the reply text is scripted, so a 48-decision episode takes seconds."""
from __future__ import annotations

import pytest

import backends
import sim
from agent import LLMOperator, run_episode
from agent.transcript import read
from backends.base import FREE_MAX_TOKENS

pytestmark = pytest.mark.slow
REPLIES = {"throttle": 'We accelerate towards the evader.\n{"throttle": [0.3, 0.9, 0.0]}',
           "discrete": '{"reasoning": "We are far, so we close in.", "ft": "forward", "rt": "none", "dt": "none"}'}


@pytest.fixture(scope="module")
def scripted_free_backend():
    """SmolLM2 in free mode at n_ctx=2048 (the on-board profile) whose generation step is replaced
    by a fixed reply: everything before it (template, tokens, the overflow check) is the real one."""
    b = backends.load("smollm2-135m", mode="free", n_ctx=2048)
    b.reply = REPLIES["throttle"]
    b._free_loop = lambda batch, max_tokens, temperature, rng: (b.reply, 20, 0, False)
    yield b
    b.close()


@pytest.mark.parametrize("strategy", ["augmented+fewshot", "augmented", "cot"])
def test_a_whole_episode_of_long_prompts_never_overflows_a_2k_context(scripted_free_backend, strategy, tmp_path):
    scripted_free_backend.reply = REPLIES["discrete" if strategy == "cot" else "throttle"]
    op = LLMOperator(scripted_free_backend, strategy)
    result = run_episode(sim.make("pe1_e1_i3"), op, seed=0, latency="none", transcript=tmp_path / "t.jsonl")
    records = [r for r in read(tmp_path / "t.jsonl") if r.get("type") == "decision" and r["source"] == "model"]
    overflow = [r["error"] for r in records if r.get("error")]
    assert result.decisions >= 40 and result.failures == 0, overflow[:2]
    # every prompt left the free reply's full allowance inside the context
    assert max(r["prompt_tokens"] for r in records) + FREE_MAX_TOKENS <= 2048
    if strategy == "augmented+fewshot":
        assert result.fewshot_decisions >= 2
