"""The `tuned` strategy: a short system prompt, the compact observation, no history, either action format."""
import re
import time

import numpy as np
import pytest

import sim
from agent import LLMOperator, prompts, run_episode
from agent.features import observe
from agent.operator import BODY, INERTIAL
from agent.strategies import StrategyError, parse
from backends import Decision
from sim import frames


class CannedReplies:
    """Stands in for a model (the only fake here): a fixed reply parsed by the format's real strict
    parser; records every message list it is sent. Speaks the Backend interface."""

    name = "canned"
    mode = "constrained"
    context_length = 2048

    def __init__(self, reply):
        self.reply, self.seen = reply, []

    def count_tokens(self, text):
        return len(text.split())

    def decide(self, messages, action_format, *, max_tokens=None, temperature=0.0, seed=None):
        start = time.perf_counter()
        self.seen.append([dict(m) for m in messages])
        return Decision(text=self.reply, action=action_format.parse(self.reply), error=None,
                        latency_s=time.perf_counter() - start, prompt_tokens=0, cached_tokens=0, completion_tokens=0)


def test_tuned_prompt_is_short_and_carries_the_compact_facts():
    env = sim.make("pe1_e1_i3")
    obs, _ = env.reset(seed=0)
    s = parse("tuned")
    assert s.system_prompt() == prompts.TUNED_SYSTEM and len(s.system_prompt().split()) <= 16
    assert "apply_throttle" in s.system_prompt() and s.action_name == "apply_throttle"
    f = observe(obs)
    assert s.user_message(f, first=True) == prompts.compact_observation(f) == s.user_message(f, first=False)
    d = parse("tuned+discrete")
    assert d.action_name == "perform_action" and "perform_action" in d.system_prompt()
    assert d.name == "tuned+discrete" and parse(d.name) == d


def _numbers(text):
    return [float(x) for x in re.findall(r"-?\d+(?:\.\d+)?", text)]


@pytest.mark.parametrize("scenario", ["pe1_e1_i1", "pe1_e3_i3", "pe1_e4_i4"])
def test_tuned_discrete_reads_the_observation_in_the_vessel_frame_its_keys_push_along(scenario):
    env = sim.make(scenario)
    obs, _ = env.reset(seed=3)
    f = observe(obs, roll_deg=env.roll_deg)
    text = parse("tuned+discrete").user_message(f, first=True)
    assert text == prompts.vessel_observation(f) and " u (" not in text  # the nose is on the evader: u is (1,0,0)
    t, d, vf, vr, vd, t1, d1, uf, ur, ud = _numbers(re.sub(r"\b[a-z]1\b", "", text))  # labels d1, u1 out
    assert (t, d) == (0.0, round(f.relative.distance)) and d1 == round(float(f.closest.distance))
    # the body components rotate back to the inertial relative velocity and closest-approach direction
    axes = f.body_axes
    np.testing.assert_allclose(frames.from_body([vf, vr, vd], axes), f.v_rel_paper, atol=0.09)
    np.testing.assert_allclose(frames.from_body([uf, ur, ud], axes), f.u1, atol=0.009)
    # forward is the closing speed along the line of sight
    assert vf == pytest.approx(float(np.dot(f.v_rel_paper, f.u)), abs=0.051)


@pytest.mark.parametrize("spec", ["tuned+fewshot", "tuned+reasoning"])
def test_tuned_refuses_few_shot_turns_and_reasoning(spec):
    with pytest.raises(StrategyError, match=re.escape("use tuned or tuned+discrete")):
        parse(spec)


@pytest.mark.parametrize("spec,reply,frame", [("tuned", '{"throttle": [0.5, -0.25, 0]}', INERTIAL),
                                              ("tuned+discrete", '{"ft": "forward", "rt": "none", "dt": "up"}', BODY)])
def test_every_tuned_decision_is_the_system_prompt_and_one_observation(spec, reply, frame):
    backend = CannedReplies(reply)
    op = LLMOperator(backend, spec)
    result = run_episode(sim.make("pe1_e1_i3"), op, seed=0, latency="none")
    assert result.decisions == len(backend.seen) >= 40 and result.failures == 0
    for messages in backend.seen:
        assert [m["role"] for m in messages] == ["system", "user"]
        assert messages[0]["content"] == parse(spec).system_prompt()
    first, last = backend.seen[0][1]["content"], backend.seen[-1][1]["content"]
    assert first.startswith("t 0; d 2") and last.startswith("t 2")  # each message is that decision's observation
    assert op.conversation.turns == []  # nothing accumulates
    command = op.decide(sim.make("pe1_e1_i3").reset(seed=0)[0]).command
    assert command.throttle == {"tuned": (0.5, -0.25, 0.0), "tuned+discrete": (1.0, 0.0, -1.0)}[spec]
    assert command.ref_frame == frame
