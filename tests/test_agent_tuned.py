"""The `tuned` strategy: a short system prompt, the compact observation, no history, either action format."""
import re
import time

import numpy as np
import pytest

import sim
from agent import LLMOperator, run_episode
from agent.games.pe1 import prompts
from agent.games.pe1.features import observe
from agent.decision import BODY, INERTIAL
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
    assert prompts.system_prompt(s) == prompts.TUNED_SYSTEM and len(prompts.system_prompt(s).split()) <= 16
    assert "apply_throttle" in prompts.system_prompt(s) and s.action_name == "apply_throttle"
    f = observe(obs)
    assert prompts.user_message(s, f, first=True) == prompts.compact_observation(f) == prompts.user_message(s, f, first=False)
    d = parse("tuned+discrete")
    assert d.action_name == "perform_action" and "perform_action" in prompts.system_prompt(d)
    assert d.name == "tuned+discrete" and parse(d.name) == d


SIGN = {"forward": 1, "backward": -1, "right": 1, "left": -1, "down": 1, "up": -1}


def _worded(text):
    """`6.2 right, 7.5 up` -> the signed body-frame components, in forward, right, down order."""
    pairs = re.findall(r"(\d+(?:\.\d+)?) (forward|backward|right|left|down|up)", text)
    assert len(pairs) == 3
    assert [w in axis for (_, w), axis in zip(pairs, (("forward", "backward"), ("right", "left"), ("down", "up")))] == [True] * 3
    return np.array([SIGN[w] * float(x) for x, w in pairs])


@pytest.mark.parametrize("scenario", ["pe1_e1_i1", "pe1_e3_i3", "pe1_e4_i4"])
def test_tuned_discrete_reads_the_observation_in_the_vessel_frame_its_keys_push_along(scenario):
    env = sim.make(scenario)
    obs, _ = env.reset(seed=3)
    env.step(np.array([1.0, 0.4, -0.7, 1.0]))  # some lateral drift
    obs, *_ = env.step(np.array([0.0, 0.0, 0.0, 1.0]))
    f = observe(obs, roll_deg=env.roll_deg)
    text = prompts.user_message(parse("tuned+discrete"), f, first=True)
    assert text == prompts.vessel_observation(f)
    m = re.fullmatch(r"t (\d+); d (\d+); you move (.*); closest in (\d+)s: d1 (\d+), evader (.*)", text)
    assert m, text
    assert int(m[2]) == round(f.relative.distance) and int(m[5]) == round(float(f.closest.distance))
    move, toward = _worded(m[3]), _worded(m[6])
    # each axis is named by the key that pushes along it; rotated back, they are the inertial vectors
    axes = f.body_axes
    np.testing.assert_allclose(frames.from_body(move, axes), f.v_rel_paper, atol=0.09)
    np.testing.assert_allclose(frames.from_body(toward, axes), f.u1, atol=0.009)
    assert move[0] == pytest.approx(float(np.dot(f.v_rel_paper, f.u)), abs=0.051)  # forward: the closing speed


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
        assert messages[0]["content"] == prompts.system_prompt(parse(spec))
    first, last = backend.seen[0][1]["content"], backend.seen[-1][1]["content"]
    assert first.startswith("t 0; d 2") and last.startswith("t 2")  # each message is that decision's observation
    assert op.conversation.turns == []  # nothing accumulates
    command = op.decide(sim.make("pe1_e1_i3").reset(seed=0)[0]).command
    assert command.throttle == {"tuned": (0.5, -0.25, 0.0), "tuned+discrete": (1.0, 0.0, -1.0)}[spec]
    assert command.ref_frame == frame


def test_agent_run_flies_the_shipped_tuned_model_on_pe1_and_the_base_model_for_anything_else():
    from agent.build import BASE_MODEL, DEFAULT_MODEL, default_model
    import backends

    entry = backends.load_registry()[DEFAULT_MODEL]
    # the DAgger adapter merged into the base's Q4_1 weights, as one Q4_0 file
    assert entry.merge_from == "smollm2-135m-q4_0-mpc-dagger" and entry.merge_into == BASE_MODEL
    assert entry.strategy == "tuned+discrete" and entry.quantisation == "Q4_0" and not entry.adapter
    assert default_model("pe1") == default_model("pe1", "tuned+discrete") == DEFAULT_MODEL
    assert default_model("pe1", "compact+fewshot") == BASE_MODEL  # a tuned model only knows its own prompt
    assert default_model("lbg1") == default_model("sb1") == BASE_MODEL  # tuned on pe1 only


def test_the_default_model_loads_without_llama_cpp_chatter_and_answers_keys(capfd):
    """The bindings print llama.cpp's warnings as errors: a LoRA on the repacked Q4_0 file used to
    put 210 "fallback to CPU" lines in front of every `agent run` and `make demo`."""
    from agent.build import DEFAULT_MODEL, build_operator

    capfd.readouterr()
    op = build_operator(model=DEFAULT_MODEL, threads=1, scenario="pe1_e1_i3")
    decision = op.decide(sim.make("pe1_e1_i3").reset(seed=0)[0])
    op.backend.close()
    err = capfd.readouterr().err
    assert "fallback to CPU" not in err and "llama_" not in err, err[:500]
    assert decision.command is not None and decision.command.ref_frame == BODY
    assert set(decision.command.throttle) <= {-1.0, 0.0, 1.0}  # perform_action keys
