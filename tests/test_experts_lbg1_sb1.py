"""The lbg1 and sb1 `mpc` experts: registered as each game's "mpc", valid commands, and each beats a
named baseline on one case by a measured margin (decision time is the bench's, not asserted here)."""
import numpy as np
import pytest

import sim
from agent import games, run_episode
from agent.decision import INERTIAL
from agent.games.lbg1.expert import LBG1Expert
from agent.games.sb1.expert import SB1Expert


@pytest.mark.parametrize("scenario, cls", [("lbg1_lg1_i2", LBG1Expert), ("sb1_e1_i3", SB1Expert)])
def test_mpc_is_the_games_expert_and_its_decision_is_a_valid_command(scenario, cls):
    game = games.for_scenario(scenario)
    policy = games.make_policy("mpc", game=game.name)
    assert isinstance(policy, cls) and policy.name == "mpc"
    policy.set_episode(scenario=scenario, interval=5.0, latency=1000)
    policy.reset()
    obs, _ = sim.make(scenario).reset(seed=0)
    decision = policy.decide(obs)
    throttle = np.asarray(decision.command.throttle)
    assert decision.command.ref_frame == INERTIAL and throttle.shape == (3,)
    assert np.all(np.abs(throttle) <= 1.0) and np.all(np.isfinite(throttle))
    assert np.allclose(throttle, np.round(throttle, 2))  # what a reply carries
    assert max(abs(throttle)) > 0.05  # far from its target it burns
    assert policy.describe()["scenario_model"] == scenario


def test_without_a_scenario_the_sb1_expert_says_what_it_needs():
    with pytest.raises(ValueError, match="scenario"):
        SB1Expert().decide(sim.make("sb1_e1_i3").reset(seed=0)[0])


def _score(scenario, policy, seed=0):
    op = games.make_policy(policy, game=sim.game_of(scenario))
    return run_episode(sim.make(scenario), op, seed=seed, latency=1000, scenario=scenario).weighted_score


def test_the_lbg1_expert_passes_the_guard_wide_and_takes_the_lady():
    """LG0 I2: the passive Guard sits on the line to the Lady; Lambert flies past it (measured: score
    3,931 over 5 seeds, the Guard at ~255 m), the expert goes round it (~1,541: the Lady captured,
    the Guard no nearer than it is to her)."""
    expert, lambert = _score("lbg1_lg0_i2", "mpc"), _score("lbg1_lg0_i2", "lambert")
    assert expert < 2_000 and expert < 0.6 * lambert


def test_the_sb1_expert_reaches_and_holds_the_blocking_point_sooner():
    """I3: 2.6 km from the blocking point; predictive measured 114 (5 seeds), the expert ~140."""
    assert _score("sb1_e1_i3", "mpc") > _score("sb1_e1_i3", "predictive") + 15.0
