"""Sun-blocking (sb1): the Sun model, KSPDG's reward and its trapezoid score, pe1 underneath."""

import math

import gymnasium
import numpy as np
import pytest

import sim
from sim.sb1.sun import sun_direction, sun_position


def coast(env, dt, seed=0):
    o, info = env.reset(seed=seed)
    obs, rewards, infos = [o], [env.reward], [info]
    while True:
        o, r, term, trunc, info = env.step([0.0, 0.0, 0.0, dt])
        obs.append(o)
        rewards.append(r)
        infos.append(info)
        if term or trunc:
            return np.array(obs), np.array(rewards), infos, term, trunc


def reward(o, d0=100.0, k=1e-5):
    """KSPDG's get_reward, written from its formula: -(u_E . u_S) exp(-k (d - d0)^2)."""
    e = o[9:12] - o[3:6]
    s = sun_position(o[0]) - o[3:6]
    d = np.linalg.norm(e)
    return -np.dot(e / d, s / np.linalg.norm(s)) * math.exp(-k * (d - d0) ** 2)


def test_the_sun_sits_along_plus_x_and_turns_slowly():
    np.testing.assert_allclose(sun_direction(0.0), [0.9999987, -0.0015927, 0.0], atol=1e-7)
    turn = math.degrees(math.acos(np.dot(sun_direction(0.0), sun_direction(240.0))))
    assert turn == pytest.approx(0.0094, abs=1e-4)
    assert np.linalg.norm(sun_position(0.0)) == pytest.approx(13_599_840_256.0)


def test_i5_starts_in_the_blocking_position_with_reward_one():
    env = sim.make("sb1_e1_i5")
    o, info = env.reset(seed=0)
    assert o.shape == (18,) and o[0] == pytest.approx(0.64)
    np.testing.assert_allclose(o[9:12], [749998.71, 1388.78, 0.0024], atol=0.01)
    np.testing.assert_allclose(o[12:15], [-4.0182, 2169.9732, 0.00379], atol=1e-4)
    np.testing.assert_allclose(o[3:6], [750098.34, 1388.65, 0.0], atol=0.01)
    np.testing.assert_allclose(o[6:9], [-4.0171, 2169.7575, 0.0], atol=1e-4)
    np.testing.assert_allclose(o[15:18], sun_direction(0.64), atol=1e-12)
    assert env.reward == pytest.approx(1.0, abs=1e-3)  # KSPDG's in-game test_sb1_i5
    assert env.reward == pytest.approx(0.999999, abs=1e-6)
    assert info == {"is_episode_done": False, "min_reward": env.reward, "max_reward": env.reward,
                    "pursuer_fuel_usage": 0.0, "evader_fuel_usage": 0.0, "weighted_score": 0.0}


def test_coasting_i5_integrates_a_reward_of_about_234():
    obs, rewards, infos, term, trunc = coast(sim.make("sb1_e1_i5"), 0.1)
    assert trunc and not term and obs[-1, 0] == pytest.approx(240.0)
    np.testing.assert_allclose(rewards, [reward(o) for o in obs], atol=1e-12)
    trapezoid = float(np.sum(0.5 * (rewards[1:] + rewards[:-1]) * np.diff(obs[:, 0])))
    assert infos[-1]["weighted_score"] == pytest.approx(trapezoid, rel=1e-12)
    # the reference's 234.04 sums the 0.1 s grid to 239.94 s; the last 0.06 s add 0.06
    assert infos[-1]["weighted_score"] == pytest.approx(234.04 + 0.06 * rewards[-1], abs=0.01)
    assert infos[-1]["min_reward"] == pytest.approx(rewards.min()) and rewards.min() >= 0.955


@pytest.mark.parametrize("case, score, low", [(1, -0.027, -0.112), (2, 0.0, 0.0), (3, 0.0, 0.0), (4, -0.0045, -0.0003)])
def test_coasting_i1_to_i4_score_what_the_reference_integrates(case, score, low):
    obs, rewards, infos, *_ = coast(sim.make(f"sb1_e1_i{case}"), 0.1)
    assert infos[-1]["weighted_score"] == pytest.approx(score, abs=5e-4)
    assert infos[-1]["min_reward"] == pytest.approx(low, abs=1e-3)
    assert obs[0, 0] == pytest.approx({1: 0.02, 2: 0.14, 3: 0.02, 4: 0.06}[case])


def test_the_reward_is_minus_one_with_the_evader_between_pursuer_and_sun():
    env = sim.make("sb1_e1_i5")
    o, _ = env.reset(seed=0)
    sun = sun_direction(o[0])
    behind = o[9:12] - 100.0 * sun  # 100 m from the evader, on the far side from the Sun
    env.reset(seed=0, options={"pursuer_state": [*behind, *o[12:15]]})
    assert env.reward == pytest.approx(-1.0, abs=1e-6)
    far = o[9:12] + 1000.0 * sun
    env.reset(seed=0, options={"pursuer_state": [*far, *o[12:15]]})
    assert env.reward == pytest.approx(math.exp(-1e-5 * 900.0**2), rel=1e-6)  # 0.0003


def test_no_capture_even_on_contact_and_rewards_every_step():
    env = sim.make("sb1_e1_i5")
    env.reset(seed=0)
    rewards = []
    for _ in range(30):
        o, r, term, trunc, info = env.step([1.0, 0.0, 0.0, 1.0])  # full throttle at the evader
        rewards.append(r)
        assert not term
    assert len(set(rewards)) == 30 and info["pursuer_fuel_usage"] > 90.0
    assert info["max_reward"] >= max(rewards) and info["min_reward"] <= min(rewards)


def test_batched_rows_equal_single_episodes():
    rng = np.random.default_rng(2)
    n = 3
    venv = sim.make_vec("sb1_e1_i5", n, autoreset_mode="disabled")
    ov, iv = venv.reset(seed=0)
    envs = [sim.make("sb1_e1_i5") for _ in range(n)]
    for i, e in enumerate(envs):
        np.testing.assert_array_equal(e.reset(seed=i)[0], ov[i])
    for _ in range(60):
        acts = np.column_stack([rng.uniform(-0.3, 0.3, (n, 3)), rng.uniform(0.5, 9, n)])
        ov, rv, tv, trv, iv = venv.step(acts)
        for i, e in enumerate(envs):
            if e.done:
                continue
            o, r, te, tr, info = e.step(acts[i])
            np.testing.assert_array_equal(o, ov[i])
            assert r == rv[i] and tr == trv[i]
            assert info["weighted_score"] == iv["weighted_score"][i]
    assert trv.all() and set(iv) >= {"min_reward", "max_reward", "weighted_score", "_weighted_score"}


@pytest.mark.parametrize("gid", [g for g in sim.ALL_GYM_IDS if g.startswith("kspdg-sim/SB1")])
def test_every_sb1_gymnasium_id_makes_its_scenario(gid):
    env = gymnasium.make(gid)
    o, info = env.reset(seed=1)
    assert o.shape == (18,) and set(info) == {"is_episode_done", "min_reward", "max_reward", "pursuer_fuel_usage",
                                              "evader_fuel_usage", "weighted_score"}
    o2, *_ = env.step({"burn_vec": np.array([1.0, 0.0, 0.0, 1.0]), "ref_frame": 0, "vec_type": 0})
    assert o2[0] == pytest.approx(o[0] + 1.0) and env.unwrapped.scenario.gym_id == gid


def test_names_and_options():
    env = gymnasium.make("kspdg-sim/SB1_E1_I5-v0")
    assert env.unwrapped.scenario.kspdg_class == "SB1_E1_I5_Env" and env.observation_space.shape == (18,)
    assert sim.make("SB1_E1_I2_V1").scenario.name == "sb1_e1_i2" and sim.game_of("sb1_e1_i1") == "sb1"
    with pytest.raises(ValueError, match="unknown option"):
        sim.make("sb1_e1_i5", capture_dist=5.0)
    with pytest.raises(ValueError, match="target_viewing_distance must be"):
        sim.make("sb1_e1_i5", target_viewing_distance=0.0)
    env = sim.make("sb1_e1_i5", target_viewing_distance=200.0)
    env.reset(seed=0)
    assert env.reward == pytest.approx(math.exp(-1e-5 * (99.63 - 200.0) ** 2), abs=1e-4)
    env = sim.make("sb1_e1_i5", epoch_offset=10.0)
    o, _ = env.reset(seed=0)
    assert o[0] == 10.0


def test_each_sb1_case_flies_its_roll_i1_to_i4_pe1s_and_i5_modelled():
    from sim.attitude import modelled_roll_for
    from sim.scenarios import ROLL_DEG

    for i in range(1, 5):
        assert sim.make(f"sb1_e1_i{i}").unwrapped.roll_deg == ROLL_DEG[i] == sim.roll_of(f"sb1_e1_i{i}")
    sc = sim.sb1.env.lookup("sb1_e1_i5")
    assert sim.make("sb1_e1_i5").unwrapped.roll_deg == pytest.approx(modelled_roll_for(sc.pursuer, sc.evader), abs=0.05)
    assert sim.make("sb1_e1_i5", roll_deg=5.0).unwrapped.roll_deg == 5.0
    env = sim.make("sb1_e1_i3", roll_deg=-40.0)
    o, _ = env.reset(seed=0)
    down = sim.frames.body_axes(o[3:6], o[6:9], o[9:12], -40.0)[2]
    burned = env.step([0.0, 0.0, 1.0, 2.0])[0]
    env.reset(seed=0)
    coasted = env.step([0.0, 0.0, 0.0, 2.0])[0]
    dv = burned[6:9] - coasted[6:9]
    assert float(dv @ down) / np.linalg.norm(dv) > 0.999
