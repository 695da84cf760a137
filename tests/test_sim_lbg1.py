"""Lady-bandit-guard (lbg1): KSPDG's check figures, the Guard's and the Lady's policies, metrics."""

import math

import gymnasium
import numpy as np
import pytest

import sim
from sim import constants as C
from sim.lbg1 import kernel as K
from sim.lbg1.env import OBS

ACCEL_FULL = C.THRUST_FORWARD / C.WET_MASS  # 1.197 m/s^2


def d_lb(o):
    return float(np.linalg.norm(o[OBS["lady_position"]] - o[OBS["bandit_position"]]))


def d_bg(o):
    return float(np.linalg.norm(o[OBS["guard_position"]] - o[OBS["bandit_position"]]))


def d_lg(o):
    return float(np.linalg.norm(o[OBS["guard_position"]] - o[OBS["lady_position"]]))


def coast(env, dt, seed=0, options=None):
    o, info = env.reset(seed=seed, options=options)
    obs, infos = [o], [info]
    while True:
        o, r, term, trunc, info = env.step([0.0, 0.0, 0.0, dt])
        obs.append(o)
        infos.append(info)
        if term or trunc:
            return np.array(obs), infos, r, term, trunc


def test_i1_save_states_match_the_reference_state_vectors():
    o, _ = sim.make("lbg1_lg0_i1").reset(seed=0)
    assert o[0] == pytest.approx(0.9)
    np.testing.assert_allclose(o[9:12], [705435.03, -254679.04, -0.4445], atol=0.01)
    np.testing.assert_allclose(o[12:15], [736.8635, 2041.0370, 0.00356], atol=1e-4)
    np.testing.assert_allclose(o[3:6], [705404.12, -250201.52, -0.4367], atol=0.01)
    np.testing.assert_allclose(o[6:9], [738.2359, 2005.1891, 0.00350], atol=1e-4)
    np.testing.assert_allclose(o[15:18], [705657.01, -254063.33, -0.4434], atol=0.01)
    np.testing.assert_allclose(o[18:21], [735.0821, 2041.6793, 0.00356], atol=1e-4)
    assert (d_lb(o), d_bg(o), d_lg(o)) == pytest.approx((4477.63, 3870.09, 654.50), abs=0.01)
    assert o[1] == C.WET_MASS and o[2] == C.PROPELLANT_UNITS


def test_coasting_i1_ends_in_lady_capture_near_121_6_s_with_the_guard_at_28_4_m():
    obs, infos, reward, term, trunc = coast(sim.make("lbg1_lg0_i1"), 0.05)
    info = infos[-1]
    assert term and not trunc and info["is_lady_captured"] and not info["is_bandit_captured"]
    assert obs[-1, 0] == pytest.approx(121.61, abs=0.015)  # the continuous 5 m crossing
    assert info["closest_lady_bandit_approach_continuous"] == pytest.approx(5.0, abs=1e-6)
    assert info["closest_bandit_guard_approach_continuous"] == pytest.approx(28.42, abs=0.01)
    assert info["closest_bandit_guard_approach_continuous_time"] == pytest.approx(104.45, abs=0.02)
    assert info["closest_bandit_guard_approach"] == pytest.approx(28.42, abs=0.02)  # 0.05 s samples
    assert reward == pytest.approx(-info["weighted_score"])
    assert info["weighted_score"] == pytest.approx(info["closest_lady_bandit_approach"] ** 2
                                                   + 1e6 / (info["closest_bandit_guard_approach"] + 0.1))


def test_coasting_i2_keeps_its_distances_and_scores_6_854_391():
    obs, infos, reward, term, trunc = coast(sim.make("lbg1_lg0_i2"), 2.0)
    assert trunc and not term and obs[-1, 0] == pytest.approx(240.0)
    for f, expected in ((d_lb, 2617.99), (d_bg, 1963.49), (d_lg, 654.50)):
        values = [f(o) for o in obs]
        assert min(values) == pytest.approx(expected, abs=0.02) and max(values) - min(values) < 0.02
    assert infos[-1]["weighted_score"] == pytest.approx(6_854_391, rel=1e-6)
    assert reward == pytest.approx(-infos[-1]["weighted_score"])


def test_rewards_are_zero_until_the_episode_ends():
    env = sim.make("lbg1_lg0_i2")
    env.reset(seed=0)
    rewards = [env.step([0, 0, 0, 10.0])[1] for _ in range(23)]
    assert rewards == [0.0] * 23


def test_weighted_score_reproduces_the_kspdg_readme_example():
    env = sim.make("lbg1_lg0_i2", bandit_capture_dist=None)
    o, _ = env.reset(seed=0)
    r_b, v_b = o[3:6], o[6:9]
    ahead = r_b + np.array([0.0, 0.0, 334.47956])
    beside = r_b + np.array([0.0, 0.0, -4.22778])
    _, info = env.reset(seed=0, options={"lady_state": [*ahead, *v_b], "guard_state": [*beside, *v_b]})
    assert info["closest_lady_bandit_approach"] == pytest.approx(334.47956, abs=1e-6)
    assert info["closest_bandit_guard_approach"] == pytest.approx(4.22778, abs=1e-6)
    # the README prints the distances to 5 decimals: +-5e-6 m of d_BG moves the score by +-0.27
    assert info["weighted_score"] == pytest.approx(342_942.156, abs=0.3)


def test_a_guard_closer_than_5_m_captures_the_bandit():
    env = sim.make("lbg1_lg0_i2")
    o, _ = env.reset(seed=0)
    near = o[3:6] + np.array([0.0, 0.0, 30.0])
    _, info = env.reset(seed=0, options={"guard_state": [*near, *(o[6:9] + np.array([0, 0, -1.0]))]})
    for _ in range(3):
        o, r, term, trunc, info = env.step([0, 0, 0, 10.0])
        if term:
            break
    assert term and info["is_bandit_captured"] and not info["is_lady_captured"]
    # out-of-plane relative motion on a circular orbit: z(t) = 30 cos(nt) - sin(nt) / n
    n = math.sqrt(C.MU_KERBIN / 750_000.0**3)
    ts = np.linspace(24.0, 26.0, 200_001)
    t_cross = ts[np.argmax(30.0 * np.cos(n * ts) - np.sin(n * ts) / n < 5.0)]
    assert d_bg(o) == pytest.approx(5.0, abs=1e-6) and o[0] - 1.54 == pytest.approx(t_cross, abs=2e-3)


def test_sampled_metrics_are_kspdg_samples_and_the_continuous_ones_are_minima():
    """Without capture the Bandit passes 6 cm from the Lady at 121.73 s (37.7 m/s): the continuous
    minimum finds it, KSPDG's samples see what the step ends see (0.66 m with 0.05 s steps)."""
    env = sim.make("lbg1_lg0_i1", lady_capture_dist=None)
    o, _ = env.reset(seed=0)
    ts = np.linspace(121.6, 121.9, 300_001) - 0.9
    true = np.linalg.norm(sim.kepler.propagate(o[9:12], o[12:15], ts)[0] - sim.kepler.propagate(o[3:6], o[6:9], ts)[0], axis=1)
    obs, infos, *_ = coast(env, 10.0)
    info = infos[-1]
    assert round(info["closest_lady_bandit_approach_time"], 6) in set(np.round(obs[:, 0], 6))
    assert info["closest_lady_bandit_approach"] == pytest.approx(min(d_lb(o) for o in obs))
    assert info["closest_bandit_guard_approach"] == pytest.approx(min(d_bg(o) for o in obs))
    assert info["closest_lady_bandit_approach"] > 30.0
    assert info["closest_lady_bandit_approach_continuous"] == pytest.approx(true.min(), abs=1e-6)
    assert info["closest_lady_bandit_approach_continuous_time"] == pytest.approx(ts[true.argmin()] + 0.9, abs=1e-5)
    assert info["weighted_score_continuous"] == pytest.approx(
        info["closest_lady_bandit_approach_continuous"] ** 2 + 1e6 / (info["closest_bandit_guard_approach_continuous"] + 0.1))
    speeds = [np.linalg.norm(o[6:9] - o[12:15]) for o in obs]
    assert info["minimum_lady_bandit_distance_speed_product"] == pytest.approx(
        min(d_lb(o) * s for o, s in zip(obs, speeds)))
    _, infos, *_ = coast(env, 0.05)
    assert infos[-1]["closest_lady_bandit_approach"] == pytest.approx(0.66, abs=0.005)
    assert infos[-1]["closest_lady_bandit_approach_time"] == pytest.approx(121.75, abs=1e-6)


def test_lg1_guard_runs_its_three_phases_on_the_tick_grid():
    env = sim.make("lbg1_lg1_i2")
    o, _ = env.reset(seed=0)
    assert env.guard_phase == "engaging"
    phases, t, speed, mass = [], [], [], []
    v0 = np.linalg.norm(o[6:9] - o[18:21])
    while len(phases) < 5:
        o, *_ = env.step([0, 0, 0, 0.02])
        if not phases or env.guard_phase != phases[-1]:
            phases.append(env.guard_phase)
            t.append(env.state[K.G_START])
            speed.append(np.linalg.norm(o[6:9] - o[18:21]))
            mass.append(C.DRY_MASS + env.state[K.PROP_G])
    assert phases == ["engaging", "zero-out", "turning", "direct burn", "coast"]
    t0 = 1.54
    assert t[1] == pytest.approx(t0 + 1.0)
    # reverse RCS at 8 kN brings 5.68 m/s of relative speed under 0.2 m/s: the first tick after that
    assert v0 == pytest.approx(5.681, abs=1e-3)
    assert t[2] - t[1] == pytest.approx((v0 - 0.2) / ACCEL_FULL, abs=0.03)
    assert t[3] - t[2] == pytest.approx(1.0)
    assert speed[3] < 0.25
    assert t[4] - t[3] == pytest.approx((10.0 - speed[3]) * mass[3] / C.THRUST_FORWARD, abs=0.05)  # to 10 m/s
    assert all(abs((x - t0) / 0.02 - round((x - t0) / 0.02)) < 1e-6 for x in t)
    o, *_ = env.step([0, 0, 0, 0.02])
    assert np.linalg.norm(o[6:9] - o[18:21]) == pytest.approx(10.0, abs=0.05)
    assert env.state[K.PROP0_G] - env.state[K.PROP_G] == pytest.approx(
        (t[4] - t[1] - 1.0) * C.THRUST_FORWARD / C.EXHAUST_VELOCITY, rel=1e-3)


def test_lg0_guard_never_moves_and_lg1_guard_uses_propellant():
    for name, moves in (("lbg1_lg0_i2", False), ("lbg1_lg1_i2", True)):
        obs, infos, *_ = coast(sim.make(name), 10.0)
        assert (infos[-1]["guard_fuel_usage"] > 100.0) is moves
        assert infos[-1]["lady_fuel_usage"] == 0.0


def _lg2_run(seed):
    env = sim.make("lbg1_lg2_i1")
    o, _ = env.reset(seed=seed)
    before = None
    while True:
        o, r, term, trunc, info = env.step([0, 0, 0, 0.1])
        if env.lady_phase == "burning" and before is None:
            before = o.copy()
        if env.lady_phase == "burn done" or term or trunc:
            return env, before, o, info


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_lg2_lady_burns_once_out_of_plane_10_s_after_detection(seed):
    env, before, after, info = _lg2_run(seed)
    t_det = env.lady_detection_time
    # the Bandit comes within 500 m of the Guard from 91.24 s; KSPDG checks every 0.1 s from the start
    assert t_det == pytest.approx(91.3, abs=1e-6)
    assert info["lady_fuel_usage"] == pytest.approx(0.5 * 125_000 / (354 * C.G0), rel=1e-9)  # 18.0 kg
    assert after[0] - before[0] == pytest.approx(0.5)
    dv = after[12:15] - sim.kepler.propagate(before[9:12], before[12:15], 0.5)[1]  # minus the coast
    assert np.linalg.norm(dv) == pytest.approx(14.86, abs=0.02)
    h = np.cross(before[9:12], before[12:15])
    assert abs(np.dot(dv, h / np.linalg.norm(h))) == pytest.approx(np.linalg.norm(dv), rel=1e-3)
    assert env.guard_phase == "engaging" and env.state[K.G_START] == pytest.approx(t_det + 10.5)


def test_lg2_burn_side_follows_the_seed_and_both_sides_occur():
    sides = []
    for seed in range(8):
        env, before, after, _ = _lg2_run(seed)
        h = np.cross(before[9:12], before[12:15])
        sides.append(np.sign(np.dot(after[12:15] - before[12:15], h)))  # gravity stays in the plane
        env2, b2, a2, _ = _lg2_run(seed)
        assert np.array_equal(a2, after)
    assert set(sides) == {-1.0, 1.0}


def test_lg2_lady_and_guard_stay_passive_when_the_bandit_stays_away():
    env = sim.make("lbg1_lg2_i2")
    env.reset(seed=0)
    for _ in range(24):
        _, _, term, trunc, info = env.step([0, 0, 0, 10.0])
    assert trunc and env.lady_phase == "watching" and env.guard_phase == "passive"
    assert info["guard_fuel_usage"] == 0.0 and info["lady_fuel_usage"] == 0.0


def test_every_action_form_pushes_the_same_way():
    """Body throttle, inertial throttle, NTW throttle and newtons: one thrust toward the Lady."""
    env = sim.make("lbg1_lg0_i2")
    o, _ = env.reset(seed=0)
    u = (o[9:12] - o[3:6]) / d_lb(o)
    ntw = sim.frames.ntw_axes(o[3:6], o[6:9])
    forms = [
        [1.0, 0.0, 0.0, 3.0],
        {"burn_vec": [1.0, 0.0, 0.0, 3.0], "ref_frame": 0},
        {"burn_vec": [*u, 3.0], "ref_frame": 1, "vec_type": 0},
        {"burn_vec": [*(ntw @ u), 3.0], "ref_frame": 2},
        {"burn_vec": [8000.0, 0.0, 0.0, 3.0], "ref_frame": 0, "vec_type": 1},
        {"burn_vec": [*(8000.0 * u), 3.0], "ref_frame": 1, "vec_type": 1},
    ]
    ends = []
    for a in forms:
        env.reset(seed=0)
        ends.append(env.step(a)[0])
    for e in ends[1:]:
        np.testing.assert_allclose(e, ends[0], rtol=0, atol=1e-6)
    assert ends[0][2] == pytest.approx(1200.0 - 3.0 * 8000.0 / C.EXHAUST_VELOCITY / 4.0)


def test_batched_rows_equal_single_episodes_bit_for_bit():
    rng = np.random.default_rng(3)
    n = 4
    venv = sim.make_vec("lbg1_lg2_i2", n, autoreset_mode="disabled")
    ov, _ = venv.reset(seed=5)
    envs = [sim.make("lbg1_lg2_i2") for _ in range(n)]
    for i, e in enumerate(envs):
        np.testing.assert_array_equal(e.reset(seed=5 + i)[0], ov[i])
    for _ in range(40):
        acts = np.column_stack([rng.uniform(-1, 1, (n, 3)), rng.uniform(1, 8, n)])
        ov, rv, tv, trv, iv = venv.step(acts)
        for i, e in enumerate(envs):
            if e.done:
                continue
            o, r, te, tr, info = e.step(acts[i])
            np.testing.assert_array_equal(o, ov[i])
            assert (r, te, tr) == (rv[i], tv[i], trv[i])
            assert info["weighted_score"] == iv["weighted_score"][i]


def test_vector_autoreset_next_step_restarts_a_finished_row():
    venv = sim.make_vec("lbg1_lg0_i1", 2)
    venv.reset(seed=0)
    acts = np.array([[0, 0, 0, 10.0], [0, 0, 0, 10.0]])
    for _ in range(13):
        o, r, term, trunc, info = venv.step(acts)
    assert term.all() and (r < 0).all() and info["is_lady_captured"].all()
    o, r, term, trunc, info = venv.step(acts)
    assert not term.any() and (r == 0).all() and o[0, 0] == pytest.approx(0.9)


def test_a_plug_in_guard_policy_flies_the_guard():
    """A user's Guard (here a velocity-matching pursuit) replaces LG1's and captures a coasting Bandit."""
    calls = []

    def pursue(obs):
        calls.append(obs[..., 0].copy())
        p = obs[..., 3:6] - obs[..., 15:18]
        v = obs[..., 6:9] - obs[..., 18:21]
        d = np.linalg.norm(p, axis=-1, keepdims=True)
        wanted = p / d * np.minimum(0.05 * d + 1.0, 15.0)  # close at up to 15 m/s, slower when near
        return np.clip(wanted + v, -1, 1) / np.sqrt(3)

    env = sim.make("lbg1_lg1_i2", guard_policy=pursue, guard_period=0.5)
    o, _ = env.reset(seed=0)
    assert env.guard_phase == "plug-in"
    while True:
        o, r, term, trunc, info = env.step([0, 0, 0, 2.0])
        if term or trunc:
            break
    assert term and info["is_bandit_captured"] and o[0] < 200.0
    assert np.diff(calls).max() == pytest.approx(0.5) and calls[0] == pytest.approx(1.54)
    assert info["guard_fuel_usage"] > 10.0
    venv = sim.make_vec("lbg1_lg1_i2", 2, guard_policy=pursue, guard_period=0.5, autoreset_mode="disabled")
    venv.reset(seed=0)
    while True:
        ov, rv, tv, trv, iv = venv.step(np.tile([0, 0, 0, 2.0], (2, 1)))
        if (tv | trv).all():
            break
    assert iv["is_bandit_captured"].all() and ov[0, 0] == pytest.approx(o[0])


def test_a_plug_in_guard_that_returns_nonsense_is_named():
    env = sim.make("lbg1_lg1_i2", guard_policy=lambda obs: [1.0, 2.0])
    env.reset(seed=0)
    with pytest.raises(ValueError, match="guard_policy must return finite numbers of shape"):
        env.step([0, 0, 0, 1.0])


@pytest.mark.parametrize("gid", [g for g in sim.ALL_GYM_IDS if g.startswith("kspdg-sim/LBG1")])
def test_every_lbg1_gymnasium_id_makes_its_scenario(gid):
    env = gymnasium.make(gid)
    o, info = env.reset(seed=1)
    assert o.shape == (21,) and set(info) == set(sim.lbg1.env.INFO_KEYS)
    o2, *_ = env.step({"burn_vec": np.array([1.0, 0.0, 0.0, 1.0]), "ref_frame": 0, "vec_type": 0})
    assert o2[0] == pytest.approx(o[0] + 1.0) and env.unwrapped.scenario.gym_id == gid


def test_names_options_and_errors():
    assert sim.make("LBG1_LG1_I2_V1").scenario.name == "lbg1_lg1_i2"
    assert gymnasium.make("kspdg-sim/LBG1_LG2_I1-v0").unwrapped.scenario.kspdg_class == "LBG1_LG2_I1_Env"
    assert sim.game_of("lbg1_lg0_i1") == "lbg1"
    with pytest.raises(ValueError, match="obfuscated"):
        sim.make("lbg1_lg3_i2")
    with pytest.raises(ValueError, match="unknown option"):
        sim.make("lbg1_lg1_i2", capture_dist=5.0)
    with pytest.raises(ValueError, match="guard_policy must be a callable"):
        sim.make("lbg1_lg1_i2", guard_policy=3)
    env = sim.make("lbg1_lg0_i1")
    with pytest.raises(ValueError, match="call reset"):
        env.step([0, 0, 0, 1.0])
    coast(env, 10.0)
    with pytest.raises(ValueError, match="Lady captured"):
        env.step([0, 0, 0, 1.0])
    assert env.observation_space.shape == (21,) and math.isinf(env.observation_space.high[0])


@pytest.mark.parametrize("roll", [37.0, -20.0, 120.0])
def test_a_right_burn_pushes_along_the_right_axis_of_the_bandits_roll(roll):
    """The Bandit's body frame follows sim.frames' roll rule at the env's roll_deg: a 3 s burn
    "right" changes the velocity along body_axes(...)[1] at that roll, and nowhere else."""
    env = sim.make("lbg1_lg0_i2", roll_deg=roll)
    assert env.unwrapped.roll_deg == roll
    o, _ = env.reset(seed=0)
    right = sim.frames.body_axes(o[3:6], o[6:9], o[9:12], roll)[1]
    burned = env.step([0.0, 1.0, 0.0, 3.0])[0]
    env.reset(seed=0)
    coasted = env.step([0.0, 0.0, 0.0, 3.0])[0]
    dv = burned[6:9] - coasted[6:9]
    assert np.linalg.norm(dv) == pytest.approx(3.0 * 4000.0 / 6685.0, rel=0.02)  # 4 kN lateral, ~6.7 t
    assert float(dv @ right) / np.linalg.norm(dv) > 0.999


def test_the_default_roll_is_pe1_i3s_measurement_and_a_burn_along_the_nose_ignores_it():
    """Only the lateral axes turn with the roll: a burn at the Lady flies the same at any roll, a
    lateral inertial one does not (it is converted to body-frame throttle, each axis its own thrust)."""
    assert sim.make("lbg1_lg1_i1").unwrapped.roll_deg == 37.0 == sim.roll_of("lbg1_lg1_i1")
    assert sim.make_vec("lbg1_lg1_i1", 2).roll_deg == 37.0
    along, lateral = [], []
    for roll in (37.0, -90.0):
        env = sim.make("lbg1_lg0_i2", roll_deg=roll)
        o, _ = env.reset(seed=0)
        u = (o[9:12] - o[3:6]) / d_lb(o)
        along.append(env.step({"burn_vec": [*u, 3.0], "ref_frame": 1})[0])
        env.reset(seed=0)
        side = np.cross(u, o[3:6] / np.linalg.norm(o[3:6]))
        lateral.append(env.step({"burn_vec": [*(0.6 * side / np.linalg.norm(side) + 0.8 * u), 3.0], "ref_frame": 1})[0])
    np.testing.assert_allclose(along[0], along[1], rtol=0, atol=1e-9)
    assert abs(lateral[0][2] - lateral[1][2]) > 1e-3  # propellant: the throttle split over other thrusters
