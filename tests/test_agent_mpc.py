"""The `mpc` expert: its model predicts the flown trajectory, and it captures every evader under latency."""
import numpy as np
import pytest

import sim
from agent import run_episode
from agent.build import build_operator
from agent.games.pe1.mpc import MPCPolicy
from agent.decision import INERTIAL
from grammars import ThrottleAction, action_format


def test_the_model_predicts_what_the_loop_then_flies():
    """Latency with the previous command held, the new command to the next answer, then a coast:
    the predicted closest approach is the one the real environment produces for that timeline."""
    env = sim.make("pe1_e4_i3", capture_dist=None)
    obs, _ = env.reset(seed=0)
    policy = MPCPolicy("pe1_e4_i3", latency=1.0, horizon=60.0)
    policy.hold([0.3, -0.2, 0.1], INERTIAL)
    throttle = np.array([[0.8, 0.6, -0.2]])
    pred = policy.predict(obs, throttle)
    held = {"burn_vec": [0.3, -0.2, 0.1, 1.0], "ref_frame": 1}
    env.step(held)
    dist = []
    for burn in (4.0, 1.0):
        o, *_ = env.step({"burn_vec": [*throttle[0], burn], "ref_frame": 1})
    for _ in range(54 * 20):  # the coast, sampled every 0.05 s
        o, *_ = env.step([0.0, 0.0, 0.0, 0.05])
        dist.append((o[0], np.linalg.norm(o[9:12] - o[3:6])))
    t, d = min(dist, key=lambda x: x[1])
    assert 6.0 < t < 60.0  # the minimum lies in the coast, where the samples are dense
    assert pred["distance"][0] == pytest.approx(d, abs=0.05)
    assert pred["time"][0] == pytest.approx(t, abs=0.25)


@pytest.mark.parametrize("scenario", ["pe1_e1_i3", "pe1_e2_i3", "pe1_e3_i3", "pe1_e4_i3"])
def test_the_expert_captures_each_evader_with_one_second_of_latency(scenario):
    result = run_episode(sim.make(scenario), build_operator(policy="mpc"), seed=0, latency=1000)
    assert result.captured and result.closest_approach == pytest.approx(5.0, abs=1e-6)
    assert result.mission_time < 230.0


def test_replies_are_exactly_what_the_grammar_carries_and_the_loop_conditions_are_known(tmp_path):
    policy = MPCPolicy()
    policy.set_episode(scenario="pe1_e3_i3", interval=5.0, latency=1000)
    assert policy.latency == 1.0 and policy.describe()["scenario_model"] == "pe1_e3_i3"
    policy.set_episode(scenario="pe1_e2_i3", interval=4.0, latency="measured")
    assert policy.latency == 1.0 and policy.interval == 4.0
    assert policy.describe()["scenario_model"] == "pe1_e1_i3"  # E2's draws are unknown: a coasting evader
    policy.set_episode(scenario="pe1_e2_i3", interval=5.0, latency="none")
    assert policy.latency == 0.0
    obs, _ = sim.make("pe1_e3_i3").reset(seed=0)
    decision = MPCPolicy("pe1_e3_i3").decide(obs)
    fmt = action_format("apply_throttle")
    text = fmt.serialise(ThrottleAction(decision.command.throttle))
    assert fmt.parse(text).throttle == decision.command.throttle  # the flown command is the label, exactly
    assert decision.command.ref_frame == INERTIAL and max(map(abs, decision.command.throttle)) > 0.3


def test_without_a_scenario_the_expert_says_what_it_needs():
    obs, _ = sim.make("pe1_e1_i3").reset(seed=0)
    with pytest.raises(ValueError, match="needs the scenario it flies"):
        MPCPolicy().decide(obs)


def test_agent_run_flies_the_expert_on_the_scenario_it_names(tmp_path):
    import json

    from agent.cli import main

    assert main(["run", "--policy", "mpc", "--scenario", "pe1_e3_i3", "--latency", "1000", "--out", str(tmp_path),
                 "--quiet"]) == 0
    result = json.loads((tmp_path / "pe1_e3_i3_seed0" / "result.json").read_text())
    assert result["operator"] == "mpc" and result["captured"] and result["latency_p50"] < 1.0


def test_the_expert_turns_back_a_start_that_is_drifting_apart():
    """Vessels separating faster than one 5 s burn can reverse: every candidate's closest approach
    is "now", so a planner that scored from now would coast for ever (this start, a demo start,
    once did: 2,648 m at the start, 2,869 m at 35 s)."""
    from training.demos import draw_start

    start = draw_start(10, 1_000_010)
    p, e = start.states()
    env = sim.make(start.scenario, episode_timeout=60.0)
    result = run_episode(env, MPCPolicy(), seed=start.seed, latency=1000, scenario=start.scenario,
                         options={"pursuer_state": p, "evader_state": e})
    assert start.distance() > 2500.0
    assert result.closest_approach < 0.8 * start.distance()  # 1,728 m at 60 s; the coasting planner: 2,648
