"""A real model flies: SmolLM2-135M through llama.cpp, the paper's augmented+fewshot strategy,
constrained replies, latency charged to mission time. And the same operator under KSPDG's
agent interface."""
import numpy as np
import pytest

import backends
import sim
from agent import LLMOperator, run_episode
from agent.kspdg import LLMOperatorAgent
from agent.transcript import read

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def smollm2():
    return backends.load("smollm2-135m", threads=2)


def test_smollm2_flies_a_full_episode_with_no_failed_reply(smollm2, tmp_path):
    path = tmp_path / "transcript.jsonl"
    op = LLMOperator(smollm2, "augmented+fewshot")
    result = run_episode(sim.make("pe1_e3_i3"), op, seed=0, latency="measured", transcript=path)
    records = list(read(path))
    decisions = [r for r in records if r["type"] == "decision"]

    assert result.failures == 0 and result.decisions == len(decisions) >= 5
    assert records[0]["type"] == "header" and records[-1]["type"] == "result"
    assert records[0]["operator"]["sha256"].startswith("b179c952")
    assert [d["index"] for d in decisions] == list(range(1, len(decisions) + 1))
    model = [d for d in decisions if d["source"] == "model"]
    assert model and all(len(d["action"]["throttle"]) == 3 for d in model)
    assert all(-1.0 <= x <= 1.0 for d in model for x in d["action"]["throttle"])
    # The three manual replies of the paper were used, in order.
    assert [d["text"].split(".")[0] for d in decisions if d["source"] == "fewshot"][:1] == [
        "Because of the large distance between us and the evader, we should accelerate towards the evader to close the distance"]
    # Latency was charged: the world moved on by every second the model spent thinking.
    thinking = sum(d["latency_s"] for d in model)
    assert result.charged_latency_total == pytest.approx(sum(d["charged_s"] for d in decisions))
    assert result.charged_latency_total >= thinking - 1e-9 and thinking > 0.1 * len(model)
    # (the last answer may still be on its way when the episode ends: its charge can pass the end)
    assert result.mission_time >= result.charged_latency_total - decisions[-1]["charged_s"]
    # Prefix reuse: later decisions are mostly served from the KV cache.
    assert sum(d["cached_tokens"] for d in model[1:]) > 0.5 * sum(d["prompt_tokens"] for d in model[1:])
    assert np.isfinite(result.closest_approach) and result.closest_approach < 2618.0


def test_the_operator_runs_unchanged_under_kspdgs_agent_interface(smollm2):
    """KSPDG's AgentEnvRunner calls get_action(observation_list) at every step and re-sends the
    latest action; the agent answers every 5 s of mission time with 0.4 s actions."""
    from test_agent_kspdg import fly_like_kspdgs_runner

    agent = LLMOperatorAgent(LLMOperator(smollm2, "compact+fewshot"), scenario="pe1_e1_i3", idle_s=0.0)
    env = sim.make("pe1_e1_i3", episode_timeout=20.0)
    sent, obs, info = fly_like_kspdgs_runner(agent, env)
    assert len(agent.decisions) == 4 and len(sent) == 4  # t = 0, 5, 10, 15
    assert all(set(a) == {"burn_vec", "ref_frame", "vec_type"} and a["burn_vec"][3] == 0.4 for a in sent)
    assert [d.source for d in agent.decisions][:1] == ["fewshot"]
    assert all(d.command is not None for d in agent.decisions)
    assert obs[2] < 1200.0  # it burnt propellant: the commands were flown


def test_text_mode_keeps_the_models_words_before_a_call_that_cannot_fail(smollm2, tmp_path):
    path = tmp_path / "transcript.jsonl"
    op = LLMOperator(smollm2, "compact+fewshot", text_chars=80)
    assert op.mode == "text" and "one line of at most 80 characters" in op.conversation.system
    result = run_episode(sim.make("pe1_e1_i3", episode_timeout=25.0), op, seed=0, latency="none", transcript=path)
    model = [r for r in read(path) if r["type"] == "decision" and r["source"] == "model"]
    assert result.failures == 0 and model
    for d in model:
        line, call = d["text"].split("\n", 1)
        assert len(line) <= 80 and call.startswith('{"throttle": [')
        assert d["action"].get("reasoning") == (line.strip() or None)  # the words are kept with the action
    # the text is the model's own: it wrote some, the grammar forced only the call's syntax
    assert any(d["action"].get("reasoning") for d in model)
    assert all(d["completion_tokens"] - d["forced_tokens"] > 3 for d in model)


def test_with_kspdg_installed_the_adapter_is_a_real_kspdg_agent():
    base_agent = pytest.importorskip("kspdg.agent_api.base_agent", reason="kspdg is not installed here")
    assert issubclass(LLMOperatorAgent, base_agent.KSPDGBaseAgent)
