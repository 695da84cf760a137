"""KSPDG's own environment classes, runner and example agent, unchanged, against `agent serve`
(issue 28): every public environment resets, steps with each action form and closes; the runner
flies; a throttle schedule agrees with `sim.make`; our `LLMOperatorAgent` flies through the runner.

KSPDG's classes connect to kRPC's default ports (127.0.0.1:50000 and 50001), so these tests hold
them for the module. Without KSPDG they skip with one line; in CI (CI=true) they must run.
"""
from __future__ import annotations

import os
import time

import numpy as np
import pytest

INSTALL = ("KSPDG is not installed: `make setup` installs it from ../shared/kspdg where that folder is; "
           "elsewhere pip install 'git+https://github.com/mit-ll/spacegym-kspdg' (and pip install -e '.[kspdg]')")
try:
    import kspdg  # noqa: F401
except ImportError:
    if os.environ.get("CI") == "true":
        raise RuntimeError(f"CI must run the KSPDG tests. {INSTALL}") from None
    pytest.skip(INSTALL, allow_module_level=True)

from kspdg.agent_api.example_agent import NaivePursuitAgent  # noqa: E402
from kspdg.agent_api.runner import AgentEnvRunner  # noqa: E402
from kspdg.lbg1.lg0_envs import LBG1_LG0_I1_Env, LBG1_LG0_I2_Env  # noqa: E402
from kspdg.lbg1.lg1_envs import LBG1_LG1_I1_Env, LBG1_LG1_I2_Env  # noqa: E402
from kspdg.lbg1.lg2_envs import LBG1_LG2_I1_Env, LBG1_LG2_I2_Env  # noqa: E402
from kspdg.pe1 import e1_envs, e2_envs, e3_envs, e4_envs  # noqa: E402
from kspdg.pe1.e1_envs import PE1_E1_I3_Env  # noqa: E402
from kspdg.sb1 import e1_envs as sb1_envs  # noqa: E402

import sim  # noqa: E402
from kspserver import KRPCServer  # noqa: E402

PE1 = [getattr(m, f"PE1_E{e}_I{i}_Env") for e, m in enumerate((e1_envs, e2_envs, e3_envs, e4_envs), 1) for i in range(1, 5)]
LBG1 = [LBG1_LG0_I1_Env, LBG1_LG0_I2_Env, LBG1_LG1_I1_Env, LBG1_LG1_I2_Env, LBG1_LG2_I1_Env, LBG1_LG2_I2_Env]
SB1 = [getattr(sb1_envs, f"SB1_E1_I{i}_Env") for i in range(1, 6)]
ACTIONS = [  # every form KSPDG's vessel_step takes
    {"burn_vec": [1.0, 0.0, 0.0, 0.2], "ref_frame": 0, "vec_type": 0},
    {"burn_vec": [0.0, 0.0, -4000.0, 0.2], "ref_frame": 0, "vec_type": 1},
    {"burn_vec": [0.0, 0.5, 0.0, 0.2], "ref_frame": 1},
    {"burn_vec": [0.0, 8000.0, 0.0, 0.2], "ref_frame": 2, "vec_type": 1},
    [0.0, 0.5, 0.0, 0.2],
]
INFO_KEYS = {
    15: {"closest_approach", "closest_approach_time", "closest_approach_speed", "pursuer_fuel_usage",
         "evader_fuel_usage", "weighted_score", "is_episode_done"},
    21: {"closest_lady_bandit_approach", "closest_bandit_guard_approach", "bandit_fuel_usage", "weighted_score"},
    18: {"min_reward", "max_reward", "pursuer_fuel_usage", "weighted_score"},
}


@pytest.fixture(scope="module")
def server():
    try:
        s = KRPCServer()  # KSPDG connects to kRPC's defaults
    except OSError as exc:
        pytest.fail(f"ports 50000/50001 are taken ({exc}): stop the other kRPC server (agent serve?) first")
    s.start()
    yield s
    s.stop()


def _sim_name(cls: type) -> str:
    return sim.games.normalise(cls.__name__)


@pytest.mark.parametrize("cls", PE1 + LBG1 + SB1, ids=lambda c: c.__name__)
def test_every_public_environment_resets_steps_and_closes(server, cls):
    env = cls()
    obs, info = env.reset()
    try:
        n = len(obs)
        assert n == {"pe1": 15, "lbg1": 21, "sb1": 18}[sim.game_of(_sim_name(cls))]
        assert INFO_KEYS[n] <= set(info)
        # where the save starts: the simulator's own state, coasted to the same mission time
        ref = sim.make(_sim_name(cls))
        ref_obs, _ = ref.reset(seed=0)
        ref_obs, *_ = ref.step([0.0, 0.0, 0.0, float(obs[0] - ref_obs[0])])
        # KSPDG reads the clock and each position in calls of their own, a physics tick (44 m of
        # flight) or two apart: the position must be the simulator's at one of those ticks
        ticks = np.arange(4) * sim.constants.PHYSICS_TICK
        along, _ = sim.kepler.propagate(ref_obs[3:6], ref_obs[6:9], ticks[:, None])
        assert np.min(np.linalg.norm(along - np.asarray(obs[3:6]), axis=1)) < 1.0  # [m]
        fuel = [float(obs[2])]
        for action in ACTIONS:
            obs, reward, done, info = env.step(action)
            fuel.append(float(obs[2]))
            assert len(obs) == n and INFO_KEYS[n] <= set(info) and not done
        burnt = -np.diff(fuel)  # each 0.2 s burn (+- a 0.02 s tick) spends propellant
        assert np.all(burnt > 0.02) and np.all(burnt < 0.3), burnt
    finally:
        env.close()


def test_kspdgs_runner_flies_its_example_agent(server):
    out = AgentEnvRunner(agent=NaivePursuitAgent(), env_cls=PE1_E1_I3_Env, env_kwargs=None, runner_timeout=8.0).run()
    info = out["agent_env_results"]
    assert info["closest_approach"] < 2617.0  # it burnt toward the evader, 2.6 km away at the start
    # about 5 s of full forward thrust (0.85 units a second); more when KSPDG's runner loses an
    # observation request (docs/kspdg-server.md) and the environment flies the last action 20 s
    assert info["pursuer_fuel_usage"] / 4.0 > 3.0


def test_a_throttle_schedule_agrees_with_the_simulator(server):
    """KSPDG's PE1_E1_I3_Env on the server against sim.make("pe1_e1_i3"): the same burns at the
    same mission times end within 1% or 5 m, with the same propellant to 0.5 units."""
    schedule = [[1.0, 0.0, 0.0, 2.0], [0.0, 1.0, 0.0, 1.0], [0.0, 0.0, 0.0, 3.0], [-1.0, 0.0, 0.5, 1.5],
                [0.0, -0.5, -1.0, 2.0]]
    env = PE1_E1_I3_Env()
    obs, _ = env.reset()
    times, observations = [float(obs[0])], [np.asarray(obs, dtype=float)]
    try:
        for a in schedule:
            obs, *_ = env.step(a)
            times.append(float(obs[0]))
            observations.append(np.asarray(obs, dtype=float))
    finally:
        env.close()
    ref = sim.make("pe1_e1_i3")
    ref_obs, _ = ref.reset(seed=0)
    ref_obs, *_ = ref.step([0.0, 0.0, 0.0, times[0] - ref_obs[0]])
    for k, a in enumerate(schedule):  # the burn, then the rest of the step KSPDG's calls took
        ref_obs, *_ = ref.step(a)
        gap = times[k + 1] - ref_obs[0]
        if gap > 0.0:
            ref_obs, *_ = ref.step([0.0, 0.0, 0.0, gap])
    served = observations[-1]
    d_served = np.linalg.norm(served[9:12] - served[3:6])
    d_sim = np.linalg.norm(ref_obs[9:12] - ref_obs[3:6])
    assert abs(d_served - d_sim) <= max(5.0, 0.01 * d_sim), (d_served, d_sim)
    assert abs(served[2] - ref_obs[2]) <= 0.5, (served[2], ref_obs[2])
    assert 1200.0 - served[2] > 4.5  # the schedule really burnt: 4.99 units of its 1,200 in sim


@pytest.mark.slow
def test_our_operator_flies_kspdgs_runner(server):
    """The default tuned model as a KSPDGBaseAgent, through AgentEnvRunner, a short episode."""
    from agent.kspdg import LLMOperatorAgent

    agent = LLMOperatorAgent(scenario="pe1_e3_i3")
    warm, _ = sim.make("pe1_e3_i3").reset(seed=0)
    agent.operator.decide(warm)  # the model's first call loads it: not part of the flight
    agent.operator.reset()
    start = time.monotonic()
    out = AgentEnvRunner(agent=agent, env_cls=e3_envs.PE1_E3_I3_Env, env_kwargs=None, runner_timeout=20.0).run()
    info = out["agent_env_results"]
    assert time.monotonic() - start < 120
    # the runner keeps KSPDG's wall clock: at load 5 on two cores one decision took 18 s of the 20,
    # so how many fit is the machine's to say; that each was asked for, answered and flown is ours
    assert len(agent.decisions) >= 1
    assert [d for d in agent.decisions if d.command is None] == []  # every reply flown
    assert info["closest_approach"] < 2661.4  # closer than where the reset left it
    assert info["pursuer_fuel_usage"] > 0.0


def test_an_agent_answering_at_once_keeps_kspdgs_runner_going(server):
    """A baseline decides in microseconds, and LBG1's Guard and termination threads keep the
    environment's interpreter busy: KSPDG's runner loses an observation request answered that fast
    and ends the episode as non-responsive after 20 s. Our agent answers no sooner than idle_s."""
    from agent.kspdg import LLMOperatorAgent

    agent = LLMOperatorAgent(policy="naive", scenario="lbg1_lg1_i2")
    out = AgentEnvRunner(agent=agent, env_cls=LBG1_LG1_I2_Env, env_kwargs=None, runner_timeout=40.0).run()
    info = out["agent_env_results"]
    assert len(agent.decisions) >= 7  # one every 5 s of the 40 s: no 20 s stall
    assert info["closest_lady_bandit_approach_time"] > 30.0
