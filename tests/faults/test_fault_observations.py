"""Bad input at the edges of the loop: NaN, infinite and wrong-length observations through the KSPDG
adapter (a real model behind it), and malformed actions into the simulator's `step`."""
from __future__ import annotations

import math

import numpy as np
import pytest

import sim
from agent.kspdg import LLMOperatorAgent

BAD_OBSERVATIONS = {
    3: lambda o: [math.nan] + o[1:],
    5: lambda o: o[:9] + [math.inf] + o[10:],
    7: lambda o: o[:14],
    9: lambda o: o + [0.0],
    11: lambda o: ["telemetry lost"] * 15,
}


@pytest.mark.slow
def test_broken_observations_through_the_kspdg_adapter_are_counted_failures_and_the_episode_completes():
    """KSPDG's runner calls get_action(list) each step; five of the observations it hands over are broken.
    The agent answers with 5 s actions every 5 s, so every step is a decision."""
    agent = LLMOperatorAgent(model="smollm2-135m", strategy="compact", burn=5.0, action_duration=5.0, interval=5.0,
                             max_tokens=48, scenario="pe1_e1_i3", idle_s=0.0)
    env = sim.make("pe1_e1_i3", episode_timeout=70.0)
    obs, _ = env.reset(seed=0)
    actions, step = [], 0
    while True:
        given = list(map(float, obs))
        if step in BAD_OBSERVATIONS:
            given = BAD_OBSERVATIONS[step](given)
        actions.append(agent.get_action(given))
        obs, _, term, trunc, info = env.step(actions[-1])
        step += 1
        if term or trunc:
            break
    assert step == 14 and len(agent.decisions) == 14  # the whole episode, one decision a step
    bad = [agent.decisions[i] for i in BAD_OBSERVATIONS]
    assert all(d.source == "input" and d.command is None and d.error.startswith("bad observation: ") for d in bad)
    assert [d.error for d in bad[2:]] == ["bad observation: expected 15 numbers, got shape (14,)",
                                          "bad observation: expected 15 numbers, got shape (16,)",
                                          "bad observation: not a list of numbers (could not convert string "
                                          "to float: 'telemetry lost')"]
    assert "mission_elapsed_time=nan" in bad[0].error and "posx_e_cb__rhcbci=inf" in bad[1].error
    for i in BAD_OBSERVATIONS:  # the vessel coasts for that step
        assert actions[i] == {"burn_vec": [0.0, 0.0, 0.0, 5.0], "ref_frame": 0, "vec_type": 0}
    good = [d for i, d in enumerate(agent.decisions) if i not in BAD_OBSERVATIONS]
    assert all(d.source in ("model", "fewshot") for d in good)  # the model saw only the good ones
    assert np.isfinite(info["closest_approach"])


MALFORMED = [
    ({"burn_vec": [1, 0, 0]}, "action['ref_frame'] is missing"),
    ({"burn_vec": [1, 0, 0], "ref_frame": 0}, "burn_vec must hold 4 numbers [x, y, z, duration_s], got 3"),
    ({"burn_vec": [math.nan, 0, 0, 1.0], "ref_frame": 0}, "must be a finite real number, got nan"),
    ({"burn_vec": [1, 0, 0, 11.0], "ref_frame": 0}, "(duration_s) must be in [0, 10] seconds, got 11.0"),
    ({"burn_vec": [1, 0, 0, 1.0], "ref_frame": 7}, "ref_frame must be one of"),
    ({"burn_vec": [1, 0, 0, 1.0], "ref_frame": 0, "throttle": 1}, "action has unknown key(s) ['throttle']"),
    ("full throttle", "action must be"),
]


def test_a_malformed_action_into_step_names_the_field_changes_nothing_and_the_episode_goes_on():
    env = sim.make("pe1_e2_i3", episode_timeout=60.0)
    env.reset(seed=0)
    env.step({"burn_vec": [1.0, 0.0, 0.0, 5.0], "ref_frame": 0, "vec_type": 0})
    for action, message in MALFORMED:
        before = env.unwrapped.state
        with pytest.raises(ValueError) as err:
            env.step(action)
        assert message in str(err.value), str(err.value)
        assert np.array_equal(env.unwrapped.state, before)  # rejected whole: the world did not move
    steps = 1
    while True:
        _, _, term, trunc, info = env.step({"burn_vec": [1.0, 0.0, 0.0, 5.0], "ref_frame": 0, "vec_type": 0})
        steps += 1
        if term or trunc:
            break
    assert steps == 12 and env.unwrapped.mission_time == pytest.approx(60.0)
