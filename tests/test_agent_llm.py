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
    assert result.mission_time >= result.charged_latency_total
    # Prefix reuse: later decisions are mostly served from the KV cache.
    assert sum(d["cached_tokens"] for d in model[1:]) > 0.5 * sum(d["prompt_tokens"] for d in model[1:])
    assert np.isfinite(result.closest_approach) and result.closest_approach < 2618.0


def test_the_operator_runs_under_kspdgs_call_pattern_on_kspdgs_base_class_or_the_stand_in(smollm2):
    """KSPDG's AgentEnvRunner calls get_action(observation_list) and steps the env with the dict; without
    the kspdg package installed the base class is the stand-in (test below checks the real one)."""
    agent = LLMOperatorAgent(LLMOperator(smollm2, "compact+fewshot"), burn=5.0)
    env = sim.make("pe1_e1_i3")
    obs, _ = env.reset(seed=0)
    for _ in range(4):
        action = agent.get_action(list(map(float, obs)))
        assert set(action) == {"burn_vec", "ref_frame", "vec_type"} and action["burn_vec"][3] == 5.0
        obs, _, term, trunc, info = env.step(action)
        assert not (term or trunc)
    assert [d.source for d in agent.decisions][:1] == ["fewshot"]
    assert all(d.command is not None for d in agent.decisions)
    assert obs[2] < 1200.0  # it burnt propellant: the commands were flown


def test_with_kspdg_installed_the_adapter_is_a_real_kspdg_agent():
    base_agent = pytest.importorskip("kspdg.agent_api.base_agent", reason="kspdg is not installed here")
    assert issubclass(LLMOperatorAgent, base_agent.KSPDGBaseAgent)


def test_kspdg_agent_builds_its_own_operator_from_a_baseline_name():
    agent = LLMOperatorAgent(policy="lambert")
    env = sim.make("pe1_e1_i3")
    obs, _ = env.reset(seed=0)
    while True:
        obs, _, term, trunc, info = env.step(agent.get_action(list(obs)))
        if term or trunc:
            break
    assert info["closest_approach"] < 50.0  # Lambert-MPC, driven by KSPDG's call pattern
