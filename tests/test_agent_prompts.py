"""Each strategy builds the prompt the paper describes, with the right numbers in it."""
import re

import numpy as np
import pytest

import sim
from agent.games.pe1 import prompts
from agent.games.pe1.features import observe
from agent.strategies import StrategyError, parse
from sim import predict


def _numbers(line: str) -> list[float]:
    return [float(x) for x in re.findall(r"-?\d+(?:\.\d+)?(?:e-?\d+)?", line)]


def _line(text: str, start: str) -> str:
    hits = [ln for ln in text.splitlines() if ln.startswith(start)]
    assert hits, f"no line starting with {start!r} in:\n{text}"
    return hits[0]


@pytest.fixture(scope="module")
def obs():
    env = sim.make("pe1_e1_i3")
    o, _ = env.reset(seed=0)
    o, *_ = env.step([1.0, 0.0, 0.0, 10.0])  # make the closing speed non-trivial
    return o


def test_augmented_verbose_prompt_carries_the_papers_numbers(obs):
    f = observe(obs)
    text = prompts.user_message(parse("augmented"), f, first=True)
    r_p, r_e = obs[3:6], obs[9:12]
    rel = r_e - r_p
    d = np.linalg.norm(rel)
    assert _numbers(_line(text, "distance:"))[0] == pytest.approx(d, abs=0.05)
    # The paper prints relative position as pursuer minus evader.
    assert _numbers(_line(text, "relative position (pursuer"))[0:3] == pytest.approx(list(-rel), abs=0.05)
    assert _numbers(_line(text, "direction to accelerate to approach evader:")) == pytest.approx(list(rel / d), abs=0.005)
    ca = predict.closest_approach(obs[3:6], obs[6:9], obs[9:12], obs[12:15], horizon=300.0)
    u1 = np.asarray(ca.relative_position) / np.linalg.norm(ca.relative_position)
    assert _numbers(_line(text, "direction to accelerate to approach evader at closest"))[-3:] == pytest.approx(list(u1), abs=0.005)
    assert _numbers(_line(text, "distance at closest approach:"))[0] == pytest.approx(float(ca.distance), abs=0.05)
    assert f"happens at time {float(ca.time):.0f}s" in text
    assert float(ca.distance) < d  # closing after the burn: the prediction is ahead of us


def test_compact_style_has_the_same_facts_in_far_fewer_characters(obs):
    f = observe(obs)
    verbose = prompts.user_message(parse("augmented"), f, first=True)
    compact = prompts.user_message(parse("compact"), f, first=True)
    assert len(compact) < len(verbose) / 4
    assert f"d {f.relative.distance:.0f}" in compact
    assert f"closest in {f.t1:.0f}s" in compact
    u1 = _numbers(compact.split("u1")[1])
    assert u1 == pytest.approx(list(f.u1), abs=0.005)


def test_baseline_is_the_raw_observation_without_derived_facts(obs):
    text = prompts.user_message(parse("baseline"), observe(obs), first=True)
    assert _numbers(_line(text, "pursuer position"))[-3:] == pytest.approx(list(obs[3:6]), abs=0.05)
    assert _numbers(_line(text, "evader velocity"))[-3:] == pytest.approx(list(obs[12:15]), abs=0.005)
    assert "closest approach" not in text and "direction" not in text


def test_cot_carries_the_worked_example_once_and_a_vessel_frame_prograde(obs):
    s = parse("cot")
    f = observe(obs)
    first, later = prompts.user_message(s, f, first=True), prompts.user_message(s, f, first=False)
    assert "Now answer the following question" in first and prompts.COT_EXAMPLE_REPLY in first
    assert "Now answer" not in later and later.startswith("Given these observations")
    prograde = _numbers(later.split("prograde:")[1])
    # Vessel frame (x right, y target, z up): pursuer velocity relative to the evader.
    body = sim.frames.to_body(obs[6:9] - obs[12:15], sim.frames.body_axes(obs[3:6], obs[6:9], obs[9:12]))
    expected = np.array([body[1], body[0], -body[2]]) / np.linalg.norm(body)
    assert prograde == pytest.approx(list(expected), abs=0.005)
    assert s.action_name == "perform_action" and s.wants_reasoning
    assert "Reason step-by-step" in prompts.system_prompt(s)


def test_finetuned_uses_the_short_system_prompt_and_discrete_actions():
    s = parse("finetuned")
    assert prompts.system_prompt(s).startswith("You operate as an autonomous agent controlling a pursuit spacecraft.")
    assert "As a hint you should accelerate in the direction of the relative position" in prompts.system_prompt(s)
    assert s.action_name == "perform_action" and not s.wants_reasoning


@pytest.mark.parametrize("spec,name", [("augmented+fewshot", "augmented+fewshot"), ("AUGMENTED + FEWSHOT", "augmented+fewshot"),
                                       ("augmented:compact+fewshot", "compact+fewshot"), ("baseline", "baseline"),
                                       ("cot", "cot"), ("compact+reasoning", "compact+reasoning")])
def test_strategy_names_round_trip(spec, name):
    assert parse(spec).name == name
    assert parse(parse(spec).name) == parse(spec)


@pytest.mark.parametrize("spec,message", [
    ("augmnted", "unknown strategy part 'augmnted'"),
    ("cot+fewshot", "fewshot replies apply an inertial throttle"),
    ("augmented+compact", "names two observation styles"),
    ("", "empty strategy"),
])
def test_bad_strategy_specs_name_the_problem(spec, message):
    with pytest.raises(StrategyError, match=re.escape(message)):
        parse(spec)


# ---- the CoT example's reading, in the frame the env's body-frame actions push along ---------------


def _drifting(scenario):
    """A pursuer 300 m behind the evader, falling back at 1 m/s and drifting 1.5 m/s outward and 2 m/s
    north: every component of prograde has the sign of the paper's example (0.61, -0.77, -0.18) or
    its opposite, depending on the frame."""
    env = sim.make(scenario, capture_dist=None)
    o, _ = env.reset()
    re, ve = o[9:12], o[12:15]
    t, r = ve / np.linalg.norm(ve), re / np.linalg.norm(re)
    n = np.cross(r, t)
    o, _ = env.reset(options={"pursuer_state": np.concatenate([re - 300 * t, ve - 1.0 * t + 1.5 * r + 2.0 * n])})
    return env, o


def _cot_reply(p):
    """What the paper's Fig. 5 example does with each sign: x > 0 -> "left", z < 0 -> "up" (the
    opposite direction to prograde on both), and "forward" (toward the target) for y < 0."""
    from grammars.actions import DiscreteAction

    return DiscreteAction(ft="forward", rt="left" if p[0] > 0 else "right", dt="up" if p[2] < 0 else "down")


@pytest.mark.parametrize("scenario", ["pe1_e1_i3", "pe1_e1_i1", "pe1_e1_i4"])
def test_the_cot_examples_reading_still_means_what_it_says(scenario):
    """Prograde is the pursuer's velocity relative to the evader (KSP's prograde in target mode) in
    the vessel frame x right, y toward the target, z up. The example's sentences talk about the
    evader's motion; what they teach is to thrust against prograde's x and z and toward the
    target, which cancels the sideways drift and closes in, in the frame the env's body-frame
    actions push along. Read in the old frame (127 degrees off), the same rule makes it worse."""
    from agent.decision import command_from_action

    for roll_error, corrects in ((0.0, True), (127.0, False)):
        env, o = _drifting(scenario)
        before = observe(o, roll_deg=env.roll_deg).prograde_vessel
        seen = observe(o, roll_deg=env.roll_deg + roll_error).prograde_vessel
        assert seen[1] < 0  # y < 0, as in the example
        o, *_ = env.step(command_from_action(_cot_reply(seen)).kspdg_action(1.0))
        after = observe(o, roll_deg=env.roll_deg).prograde_vessel
        drift_before, drift_after = np.hypot(before[0], before[2]), np.hypot(after[0], after[2])  # 2.5 m/s
        # 1 s on both lateral axes is 0.85 m/s: the right reading takes most of it off the drift
        assert (drift_after < drift_before - 0.5) == corrects, (drift_before, drift_after)
        assert after[1] > before[1] + 1.0  # "forward" is toward the target either way (1.2 m/s in 1 s)
