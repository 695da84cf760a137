"""The single environment: check figures, physics accuracy, fuel, episode end and the evaders."""

import math

import gymnasium
import numpy as np
import pytest

import sim
from sim import constants as C
from sim import observation as O
from sim.kepler import angular_momentum, elements_to_state, orbital_energy, period, propagate
from sim.scenarios import INITIAL_ORBITS

MU = C.MU_KERBIN
FLOW_FULL_FORWARD = 8000.0 / (C.G0 * C.ISP)  # 3.3991 kg/s
INFO_KEYS = {
    "closest_approach",
    "closest_approach_time",
    "closest_approach_speed",
    "closest_approach_pursuer_fuel_usage",
    "pursuer_fuel_usage",
    "evader_fuel_usage",
    "weighted_score",
    "closest_approach_continuous",
    "closest_approach_continuous_time",
    "closest_approach_continuous_speed",
    "closest_approach_continuous_pursuer_fuel_usage",
    "weighted_score_continuous",
}


def dist(o):
    return float(np.linalg.norm(o[O.EVADER_POS] - o[O.PURSUER_POS]))


def rel_speed(o):
    return float(np.linalg.norm(o[O.EVADER_VEL] - o[O.PURSUER_VEL]))


def pd_action(o):
    """A simple closing controller in the inertial frame, thrust in newtons (ref_frame 1, vec_type 1)."""
    rel = o[9:12] - o[3:6]
    relv = o[12:15] - o[6:9]
    d = np.linalg.norm(rel)
    vdes = rel / d * min(25.0, 0.05 * d + 1.0)
    force = 0.5 * (relv + vdes) * o[O.MASS]
    return {"burn_vec": [*force, 1.0], "ref_frame": 1, "vec_type": 1}


def run(env, policy, *, seed=0, options=None):
    o, info = env.reset(seed=seed, options=options)
    obs, infos, rewards = [o], [info], []
    while True:
        o, r, term, trunc, info = env.step(policy(o))
        obs.append(o)
        infos.append(info)
        rewards.append(r)
        if term or trunc:
            return np.array(obs), infos, rewards, term, trunc


# ---- reference integrator, written independently of sim.pe1.kernel and sim.frames ----------------


def _axes(rp, vp, re, roll_deg=37.0):
    """forward at the evader; down rolled roll_deg from radially-outward toward R x forward."""
    f = (re - rp) / np.linalg.norm(re - rp)
    R = rp - np.dot(rp, f) * f
    R /= np.linalg.norm(R)
    N = np.cross(R, f)
    g = np.radians(roll_deg)
    down = np.cos(g) * R + np.sin(g) * N
    return f, np.cross(down, f), down


def reference_burn(y0, throttle, seconds, prop_kg, dt=0.01):
    """Classical RK4 at a fixed 0.01 s step (>= 100x finer than the simulator's steps) for a pursuer
    burning body-frame ``throttle`` with its nose on a coasting evader."""
    force = np.array([throttle[0] * 8000.0, throttle[1] * 4000.0, throttle[2] * 4000.0])
    mdot = np.abs(force).sum() / (C.G0 * C.ISP)
    m0 = C.DRY_MASS + prop_kg

    def f(t, y):
        rp, vp, re, ve = y[0:3], y[3:6], y[6:9], y[9:12]
        fw, rt, dn = _axes(rp, vp, re)
        thrust = force[0] * fw + force[1] * rt + force[2] * dn
        ap = -MU * rp / np.linalg.norm(rp) ** 3 + thrust / (m0 - mdot * t)
        ae = -MU * re / np.linalg.norm(re) ** 3
        return np.concatenate([vp, ap, ve, ae])

    y = np.array(y0, dtype=float)
    n = int(round(seconds / dt))
    for k in range(n):
        t = k * dt
        k1 = f(t, y)
        k2 = f(t + dt / 2, y + dt / 2 * k1)
        k3 = f(t + dt / 2, y + dt / 2 * k2)
        k4 = f(t + dt, y + dt * k3)
        y = y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return y


# ---- check figures ------------------------------------------------------------------------------


def test_reset_observation_layout_and_info():
    env = sim.make("pe1_e3_i3")
    o, info = env.reset(seed=0)
    assert o.dtype == np.float64 and o.shape == (15,)
    assert o[O.TIME] == 0.0 and o[O.MASS] == 6685.0 and o[O.PROPELLANT] == 1200.0
    rp, vp = elements_to_state(*INITIAL_ORBITS[3][0])
    np.testing.assert_array_equal(o[O.PURSUER_POS], rp)
    np.testing.assert_array_equal(o[O.PURSUER_VEL], vp)
    assert set(info) == INFO_KEYS
    assert info["closest_approach"] == pytest.approx(2617.99, abs=0.01)
    assert info["closest_approach_time"] == 0.0 and info["pursuer_fuel_usage"] == 0.0
    d, v = info["closest_approach"], info["closest_approach_speed"]
    assert info["weighted_score"] == pytest.approx((0.1 * d) ** 2 + (0.5 * v) ** 1.5)
    assert env.observation_space.contains(o)


def test_pe1_i3_at_mission_time_4_78_s():
    env = sim.make("pe1_e1_i3")
    env.reset(seed=0)
    o, r, term, trunc, info = env.step([0.0, 0.0, 0.0, 4.78])
    assert o[O.TIME] == pytest.approx(4.78, abs=1e-12)
    assert dist(o) == pytest.approx(2618.0, abs=1.0)
    assert rel_speed(o) == pytest.approx(7.575, abs=0.02)
    assert (r, term, trunc) == (0.0, False, False)


def test_ksp_snapshot_reproduced_with_epoch_offset():
    env = sim.make("pe1_e1_i3")
    o, _ = env.reset(options={"epoch_offset": 5.24})
    assert o[O.TIME] == 0.0  # the mission clock starts at reset
    assert np.abs(o[O.PURSUER_POS] - [707714.92, -248272.96, -0.00055]).max() < 1.0
    assert np.abs(o[O.EVADER_POS] - [708577.10, -245801.00, -0.42948]).max() < 1.0
    assert np.linalg.norm(o[O.PURSUER_VEL] - [718.2699, 2047.6551, -0.0000087]) < 0.1
    assert np.linalg.norm(o[O.EVADER_VEL] - [711.1178, 2050.1498, 0.0035782]) < 0.1
    # the same option as a make() option, and equal to stepping 5.24 s of coast
    o2, _ = sim.make("pe1_e1_i3", epoch_offset=5.24).reset()
    np.testing.assert_array_equal(o2, o)
    env.reset()
    o3, *_ = env.step([0.0, 0.0, 0.0, 5.24])
    np.testing.assert_allclose(o3[3:], o[3:], rtol=0, atol=1e-6)


def test_propellant_check_figure_forward_right_up():
    env = sim.make("pe1_e1_i3")
    o0, _ = env.reset()
    # forward 0.5, right 0.2, up 0.3 (body frame is forward, right, down)
    o1, *_ = env.step([0.5, 0.2, -0.3, 1.0])
    assert o0[O.PROPELLANT] - o1[O.PROPELLANT] == pytest.approx(0.637, abs=5e-4)
    o2, _, _, _, info = env.step([0.5, 0.2, -0.3, 1.0])
    used_units = o0[O.PROPELLANT] - o2[O.PROPELLANT]
    assert used_units == pytest.approx(1.274, abs=0.01)
    assert o0[O.MASS] - o2[O.MASS] == pytest.approx(4.0 * used_units, rel=1e-12)
    assert info["pursuer_fuel_usage"] == pytest.approx(4.0 * used_units, rel=1e-12)
    # signs of the throttle do not change the flow
    env.reset()
    o3, *_ = env.step([-0.5, -0.2, 0.3, 2.0])
    assert o0[O.PROPELLANT] - o3[O.PROPELLANT] == pytest.approx(used_units, rel=1e-12)


def test_thrust_gives_the_rocket_equation_delta_v():
    # far from the evader, a 10 s full forward burn: delta-v = g0 Isp ln(m0 / m1) along the LOS
    env = sim.make("pe1_e1_i3")
    o0, _ = env.reset()
    o1, *_ = env.step([1.0, 0.0, 0.0, 10.0])
    ballistic_r, ballistic_v = propagate(o0[3:6], o0[6:9], 10.0)
    dv = np.linalg.norm(o1[6:9] - ballistic_v)
    m1 = 6685.0 - 10 * FLOW_FULL_FORWARD
    assert dv == pytest.approx(C.G0 * C.ISP * math.log(6685.0 / m1), rel=5e-4)  # + gravity-gradient drift
    u = (o0[9:12] - o0[3:6]) / dist(o0)
    assert np.dot((o1[6:9] - ballistic_v) / dv, u) > 0.999  # LOS and gravity turn ~0.01 rad in 10 s


# ---- integration accuracy -------------------------------------------------------------------------


@pytest.mark.parametrize(
    "setup,throttle",
    [("far", (1.0, 0.0, 0.0)), ("far", (1.0, -1.0, 1.0)), ("close", (1.0, 0.3, 0.2))],
)
def test_ten_second_full_burn_matches_a_100x_finer_reference(setup, throttle):
    env = sim.make("pe1_e1_i3", capture_dist=None)
    o, _ = env.reset()
    if setup == "close":  # 30 m behind and 5 m above the evader, closing at 3 m/s: the LOS swings fast
        re, ve = o[9:12], o[12:15]
        u = ve / np.linalg.norm(ve)
        h = np.cross(re, ve) / np.linalg.norm(np.cross(re, ve))
        o, _ = env.reset(options={"pursuer_state": np.concatenate([re - 30 * u + 5 * h, ve + 3 * u])})
    y0 = o[3:15].copy()
    o1, _, _, _, info = env.step([*throttle, 10.0])
    ref = reference_burn(y0, throttle, 10.0, 4800.0)
    assert np.linalg.norm(o1[3:6] - ref[0:3]) < 0.01  # the requirement: under 1 cm
    assert np.linalg.norm(o1[3:6] - ref[0:3]) < 1e-5  # what the integrator actually delivers
    assert np.linalg.norm(o1[6:9] - ref[3:6]) < 1e-6
    assert np.linalg.norm(o1[9:12] - ref[6:9]) < 1e-6
    if setup == "close":
        assert info["closest_approach_continuous"] < 5.0  # it really flew past the evader during the burn


def test_burn_split_into_steps_is_the_same_trajectory():
    # the body-frame throttle is the same physics whether held for 10 s or ten times 1 s
    a, b = sim.make("pe1_e1_i3"), sim.make("pe1_e1_i3")
    a.reset()
    b.reset()
    oa, *_ = a.step([1.0, 0.2, -0.1, 10.0])
    for _ in range(10):
        ob, *_ = b.step([1.0, 0.2, -0.1, 1.0])
    np.testing.assert_allclose(oa[3:], ob[3:], rtol=0, atol=1e-5)
    assert oa[O.PROPELLANT] == pytest.approx(ob[O.PROPELLANT], rel=1e-12)


def test_coast_is_exact_kepler_and_conserves_energy_and_momentum():
    env = sim.make("pe1_e1_i4")
    o0, _ = env.reset()
    obs = [o0]
    for _ in range(24):
        o, *_ = env.step([0.0, 0.0, 0.0, 10.0])
        obs.append(o)
    obs = np.array(obs)
    for pos, vel in ((O.PURSUER_POS, O.PURSUER_VEL), (O.EVADER_POS, O.EVADER_VEL)):
        e = orbital_energy(obs[:, pos], obs[:, vel])
        h = angular_momentum(obs[:, pos], obs[:, vel])
        assert np.abs(e / e[0] - 1.0).max() < 1e-12
        assert np.abs(h - h[0]).max() / np.linalg.norm(h[0]) < 1e-12
        r, v = propagate(o0[pos], o0[vel], 240.0)
        assert np.abs(obs[-1, pos] - r).max() < 1e-6
    assert obs[-1, O.MASS] == 6685.0 and obs[-1, O.PROPELLANT] == 1200.0


def test_coasting_one_period_returns_to_start():
    p = float(period(750_000.0))
    env = sim.make("pe1_e1_i3", episode_timeout=p)
    o0, _ = env.reset()
    while True:
        o, _, term, trunc, _ = env.step([0.0, 0.0, 0.0, 10.0])
        if term or trunc:
            break
    assert trunc and o[O.TIME] == p
    for s in (O.PURSUER_POS, O.EVADER_POS, O.PURSUER_VEL, O.EVADER_VEL):
        assert np.linalg.norm(o[s] - o0[s]) / np.linalg.norm(o0[s]) < 1e-6


# ---- closest approach between step boundaries ----------------------------------------------------


def test_closest_approach_found_between_step_boundaries_on_a_coast():
    env = sim.make("pe1_e1_i4")
    obs, infos, *_ = run(env, lambda o: [0.0, 0.0, 0.0, 10.0])
    info = infos[-1]
    boundary_min = min(dist(o) for o in obs)
    # brute force on a 1 ms grid around the minimum with exact Kepler states
    t = np.arange(info["closest_approach_continuous_time"] - 1.0, info["closest_approach_continuous_time"] + 1.0, 1e-3)
    rp, _ = propagate(obs[0, 3:6], obs[0, 6:9], t)
    re, _ = propagate(obs[0, 9:12], obs[0, 12:15], t)
    d = np.linalg.norm(re - rp, axis=1)
    assert info["closest_approach_continuous"] == pytest.approx(999.5375, abs=1e-3)
    assert info["closest_approach_continuous"] <= d.min() + 1e-9
    assert d.min() - info["closest_approach_continuous"] < 1e-6
    assert info["closest_approach_continuous_time"] == pytest.approx(t[d.argmin()], abs=2e-3)
    assert boundary_min - info["closest_approach_continuous"] > 5.0  # the boundaries alone would miss ~7 m


def test_closest_approach_during_burns_does_not_depend_on_the_step_length():
    coarse, fine = sim.make("pe1_e1_i3"), sim.make("pe1_e1_i3")
    _, infos_c, *_ = run(coarse, lambda o: [1.0, 0.0, 0.0, 1.0])
    obs_f, infos_f, *_ = run(fine, lambda o: [1.0, 0.0, 0.0, 0.1])
    c, f = infos_c[-1], infos_f[-1]
    assert c["closest_approach_continuous"] == pytest.approx(f["closest_approach_continuous"], abs=1e-5)
    assert c["closest_approach_continuous_time"] == pytest.approx(f["closest_approach_continuous_time"], abs=1e-4)
    assert c["closest_approach_continuous_speed"] == pytest.approx(f["closest_approach_continuous_speed"], abs=1e-5)
    assert c["closest_approach_continuous_pursuer_fuel_usage"] == pytest.approx(
        FLOW_FULL_FORWARD * c["closest_approach_continuous_time"], rel=1e-9
    )
    # even 0.1 s boundaries sit above the continuous minimum
    assert min(dist(o) for o in obs_f) >= f["closest_approach_continuous"]


def test_kspdg_keys_carry_the_closest_approach_sampled_at_reset_and_step_ends():
    # KSPDG's get_info looks at the distance only when it runs: once at reset, then at the end of
    # every step. Same trajectory, two step lengths: the continuous minimum agrees, the samples differ.
    def fly(step):
        env = sim.make("pe1_e1_i4")
        obs, infos, *_ = run(env, lambda o: [0.0, 0.0, 0.0, step])
        return obs, infos[-1]

    obs10, i10 = fly(10.0)
    obs1, i1 = fly(1.0)
    assert i10["closest_approach_continuous"] == pytest.approx(i1["closest_approach_continuous"], abs=1e-6)
    for obs, info in ((obs10, i10), (obs1, i1)):
        d = np.linalg.norm(obs[:, 9:12] - obs[:, 3:6], axis=1)
        k = int(d.argmin())
        assert info["closest_approach"] == d[k] and info["closest_approach_time"] == obs[k, O.TIME]
        assert info["closest_approach_speed"] == pytest.approx(rel_speed(obs[k]), rel=1e-12)
        assert info["closest_approach"] >= info["closest_approach_continuous"]
        s = info
        assert s["weighted_score"] == pytest.approx((0.1 * s["closest_approach"]) ** 2 + (0.5 * s["closest_approach_speed"]) ** 1.5
                                                    + 0.01 * s["closest_approach_time"])
    assert i10["closest_approach"] - i10["closest_approach_continuous"] > 5.0  # 10 s samples miss ~7 m
    assert i1["closest_approach"] - i1["closest_approach_continuous"] < 0.1


def test_sampled_fuel_and_reward_are_kspdgs():
    env = sim.make("pe1_e1_i3")
    env.reset()
    total = 0.0
    while True:
        o, r, term, trunc, info = env.step([1.0, 0.0, 0.0, 5.0])
        if term or trunc:
            break
    # fuel at the sampled closest approach: what had burnt by that step's end, as KSPDG's mass difference
    assert info["closest_approach_pursuer_fuel_usage"] == pytest.approx(
        FLOW_FULL_FORWARD * min(info["closest_approach_time"], info["pursuer_fuel_usage"] / FLOW_FULL_FORWARD), rel=1e-9)
    assert info["closest_approach_time"] % 5.0 == pytest.approx(0.0, abs=1e-9)
    assert r == -info["weighted_score"] and info["weighted_score"] >= info["weighted_score_continuous"]


# ---- fuel -------------------------------------------------------------------------------------------


def test_thrust_stops_when_the_tank_is_empty():
    env = sim.make("pe1_e1_i3", pursuer_propellant=1.0)  # 4 kg: 1.177 s of full forward thrust
    o0, _ = env.reset()
    o1, _, _, _, info = env.step([1.0, 0.0, 0.0, 10.0])
    assert o1[O.PROPELLANT] == 0.0 and o1[O.MASS] == C.DRY_MASS
    assert info["pursuer_fuel_usage"] == 4.0
    # same as burning exactly until dry, then coasting
    t_dry = 4.0 / FLOW_FULL_FORWARD
    ref = sim.make("pe1_e1_i3", pursuer_propellant=1.0)
    ref.reset()
    ref.step([1.0, 0.0, 0.0, t_dry])
    o2, *_ = ref.step([0.0, 0.0, 0.0, 10.0 - t_dry])
    np.testing.assert_allclose(o1[3:], o2[3:], rtol=0, atol=1e-6)
    _, bv = propagate(o0[3:6], o0[6:9], 10.0)
    assert np.linalg.norm(o1[6:9] - bv) == pytest.approx(C.G0 * C.ISP * math.log(1889.0 / 1885.0), rel=1e-3)
    # an empty tank does nothing any more
    e1, e2 = sim.make("pe1_e1_i3", pursuer_propellant=1.0), sim.make("pe1_e1_i3", pursuer_propellant=1.0)
    for e in (e1, e2):
        e.reset()
        e.step([1.0, 0.0, 0.0, 2.0])
    a, *_ = e1.step([1.0, 1.0, 1.0, 5.0])
    b, *_ = e2.step([0.0, 0.0, 0.0, 5.0])
    np.testing.assert_array_equal(a, b)


def test_propellant_never_negative_under_random_burns():
    env = sim.make("pe1_e1_i3", pursuer_propellant=5.0)
    env.reset()
    rng = np.random.default_rng(3)
    prev = 5.0
    for _ in range(60):
        o, *_ = env.step([*rng.uniform(-3, 3, 3), rng.uniform(0, 2)])
        assert 0.0 <= o[O.PROPELLANT] <= prev
        assert o[O.MASS] == pytest.approx(C.DRY_MASS + 4.0 * o[O.PROPELLANT], abs=1e-9)
        prev = o[O.PROPELLANT]
    assert prev == 0.0


# ---- action forms -------------------------------------------------------------------------------


def _pair(name="pe1_e1_i3"):
    a, b = sim.make(name), sim.make(name)
    a.reset()
    b.reset()
    return a, b


def test_inertial_thrust_toward_evader_equals_body_forward_throttle():
    a, b = _pair()
    o = a.reset()[0]
    u = (o[9:12] - o[3:6]) / dist(o)
    oa, *_ = a.step({"burn_vec": [*(8000.0 * u), 3.0], "ref_frame": 1, "vec_type": 1})
    ob, *_ = b.step([1.0, 0.0, 0.0, 3.0])
    np.testing.assert_allclose(oa, ob, rtol=0, atol=1e-9)
    # a throttle vector in the inertial frame, vec_type omitted (KSPDG defaults to throttle)
    a.reset()
    oc, *_ = a.step({"burn_vec": [*(0.5 * u), 3.0], "ref_frame": 1})
    b.reset()
    od, *_ = b.step([0.5, 0.0, 0.0, 3.0])
    np.testing.assert_allclose(oc, od, rtol=0, atol=1e-9)


def test_ntw_frame_prograde_thrust_equals_inertial_prograde():
    a, b = _pair("pe1_e1_i4")
    o = a.reset()[0]
    t_hat = o[6:9] / np.linalg.norm(o[6:9])
    oa, *_ = a.step({"burn_vec": [0.0, 2000.0, 0.0, 4.0], "ref_frame": 2, "vec_type": 1})
    ob, *_ = b.step({"burn_vec": [*(2000.0 * t_hat), 4.0], "ref_frame": 1, "vec_type": 1})
    np.testing.assert_allclose(oa, ob, rtol=0, atol=1e-9)


def test_frame_conversion_happens_once_at_step_start():
    # KSPDG converts an inertial vector to body throttle at the start and holds the throttle
    from sim.frames import body_axes, to_body

    a, b = _pair("pe1_e1_i1")
    o = a.reset()[0]
    vec = np.array([0.3, -0.6, 0.2])
    body = to_body(vec, body_axes(o[3:6], o[6:9], o[9:12], a.roll_deg))  # I1: the modelled 57.5 deg
    oa, *_ = a.step({"burn_vec": [*vec, 8.0], "ref_frame": 1, "vec_type": 0})
    ob, *_ = b.step([*body, 8.0])
    np.testing.assert_allclose(oa, ob, rtol=0, atol=1e-9)


def test_throttle_outside_unit_range_is_clipped():
    a, b = _pair()
    oa, *_ = a.step([7.0, -3.0, 1.5, 2.0])
    ob, *_ = b.step([1.0, -1.0, 1.0, 2.0])
    np.testing.assert_array_equal(oa, ob)
    a.reset()
    b.reset()
    oa, *_ = a.step({"burn_vec": [1e6, 0.0, -1e6, 2.0], "ref_frame": 0, "vec_type": 1})
    b.reset()
    ob, *_ = b.step([1.0, 0.0, -1.0, 2.0])
    np.testing.assert_array_equal(oa, ob)


def test_zero_duration_step_changes_nothing():
    env = sim.make("pe1_e4_i3")
    o0, _ = env.reset()
    o1, r, term, trunc, _ = env.step([1.0, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(o0, o1)
    assert (r, term, trunc) == (0.0, False, False)


# ---- episode end ---------------------------------------------------------------------------------


def test_capture_ends_the_episode_at_the_capture_distance():
    env = sim.make("pe1_e1_i3")
    o, _ = env.reset()
    re, ve = o[9:12], o[12:15]
    u = ve / np.linalg.norm(ve)
    o, _ = env.reset(options={"pursuer_state": np.concatenate([re - 50.0 * u, ve + 2.0 * u])})
    o, r, term, trunc, info = env.step([0.0, 0.0, 0.0, 10.0])
    assert not term
    o, r, term, trunc, info = env.step([0.0, 0.0, 0.0, 10.0])
    assert not term
    o, r, term, trunc, info = env.step([0.0, 0.0, 0.0, 10.0])
    assert term and not trunc
    assert o[O.TIME] == pytest.approx(22.5, abs=0.1)  # (50 - 5) m at 2 m/s, cut mid-step
    assert dist(o) == pytest.approx(5.0, abs=1e-6)
    assert info["closest_approach"] == pytest.approx(5.0, abs=1e-6)
    assert info["closest_approach_time"] == o[O.TIME]
    assert r == -info["weighted_score"] and r < 0
    with pytest.raises(ValueError, match="reset"):
        env.step([0.0, 0.0, 0.0, 1.0])


def test_closing_controller_captures_in_pe1_e1_i3():
    obs, infos, rewards, term, trunc = run(sim.make("pe1_e1_i3"), pd_action)
    assert term and not trunc
    assert obs[-1, O.TIME] < 240.0
    assert infos[-1]["closest_approach"] == pytest.approx(5.0, abs=1e-6)
    assert all(r == 0.0 for r in rewards[:-1]) and rewards[-1] == -infos[-1]["weighted_score"]


def test_timeout_at_240_s():
    obs, infos, rewards, term, trunc = run(sim.make("pe1_e1_i3"), lambda o: [0.0, 0.0, 0.0, 1.0])
    assert trunc and not term
    assert len(rewards) == 240 and obs[-1, O.TIME] == 240.0
    assert rewards[:-1] == [0.0] * 239 and rewards[-1] == -infos[-1]["weighted_score"]
    # a step that would run past the timeout is cut at it
    obs, _, rewards, _, trunc = run(sim.make("pe1_e1_i3"), lambda o: [0.0, 0.0, 0.0, 7.0])
    assert trunc and len(rewards) == 35 and obs[-1, O.TIME] == 240.0 and obs[-2, O.TIME] == 238.0
    # option: a shorter episode
    obs, *_ = run(sim.make("pe1_e1_i3", episode_timeout=30.0), lambda o: [0.0, 0.0, 0.0, 4.0])
    assert obs[-1, O.TIME] == 30.0


# ---- evaders -------------------------------------------------------------------------------------


def test_e1_never_manoeuvres():
    obs, infos, *_ = run(sim.make("pe1_e1_i3"), pd_action)
    assert infos[-1]["evader_fuel_usage"] == 0.0
    r, v = propagate(obs[0, 9:12], obs[0, 12:15], obs[-1, 0])
    assert np.abs(obs[-1, 9:12] - r).max() < 1e-5


def test_e3_fires_only_inside_200_m():
    env = sim.make("pe1_e3_i3")
    o, _ = env.reset(seed=0)
    prev, steps = o, []
    while True:
        d = dist(prev)
        act = pd_action(prev)
        if d < 400.0:  # finer steps near the threshold so each step is nearly monotone in distance
            act["burn_vec"][3] = 0.25
        o, _, term, trunc, info = env.step(act)
        if dist(o) < 195.0 or dist(o) > 205.0:
            assert env.evader_evading == (dist(o) < 200.0)
        steps.append((dist(prev), dist(o), o[0] - prev[0], info["evader_fuel_usage"], prev, o))
        prev = o
        if term or trunc:
            break
    fuel_before = 0.0
    entered = False
    inside_steps = 0
    for d0, d1, dt, fuel, p, q in steps:
        used = fuel - fuel_before
        fuel_before = fuel
        if d0 > 200.0 and d1 > 200.0 and max(d0, d1) - 200.0 > 5.0:
            assert used == 0.0  # outside: never fires
        elif d0 < 200.0 and d1 < 200.0:
            entered = True
            inside_steps += 1
            assert used == pytest.approx(FLOW_FULL_FORWARD * dt, rel=1e-9)  # full throttle 1.0
            # and it thrusts along its orbit normal
            _, kv = propagate(p[9:12], p[12:15], dt)
            dv = q[12:15] - kv
            h = np.cross(p[9:12], p[12:15])
            assert abs(np.dot(dv / np.linalg.norm(dv), h / np.linalg.norm(h))) > 0.999
    assert entered and inside_steps > 5
    # it got away: the pursuer never captured it, closest approach ~37.3 m (the controller's
    # newtons saturate per body axis, so this figure depends on the roll: 31.8 m at the old frame)
    assert info["closest_approach_continuous"] == pytest.approx(37.33, abs=0.05)
    assert info["closest_approach"] >= info["closest_approach_continuous"]
    assert info["evader_fuel_usage"] > 100.0


def test_e3_evade_distance_is_an_option():
    env = sim.make("pe1_e3_i3", evade_dist=3000.0)  # now the pursuer starts inside it...
    env.reset()
    # ... but E3 only acts within the control range (2,200 m): 2,618 m away it still coasts
    _, _, _, _, info = env.step([0.0, 0.0, 0.0, 10.0])
    assert info["evader_fuel_usage"] == 0.0
    env = sim.make("pe1_e3_i3", evade_dist=3000.0, control_range=3000.0, evader_throttle=0.5)
    env.reset()
    _, _, _, _, info = env.step([0.0, 0.0, 0.0, 10.0])
    assert info["evader_fuel_usage"] == pytest.approx(0.5 * FLOW_FULL_FORWARD * 10.0, rel=1e-12)


def test_e4_raises_orbit_energy_monotonically():
    obs, infos, *_ = run(sim.make("pe1_e4_i3"), lambda o: [0.0, 0.0, 0.0, 1.0])
    e = orbital_energy(obs[:, 9:12], obs[:, 12:15])
    assert np.all(np.diff(e) > 0.0)
    fuel = infos[-1]["evader_fuel_usage"]
    assert fuel == pytest.approx(0.2 * FLOW_FULL_FORWARD * 240.0, rel=1e-12)  # 163.15 kg
    dv = C.G0 * C.ISP * math.log(6685.0 / (6685.0 - fuel))  # 58.15 m/s, prograde
    gain = (e[-1] - e[0]) / (np.linalg.norm(obs[0, 12:15]) * dv)
    assert gain == pytest.approx(1.0, abs=0.02)
    # whatever the pursuer does
    obs2, infos2, *_ = run(sim.make("pe1_e4_i3"), pd_action)
    assert infos2[-1]["evader_fuel_usage"] == pytest.approx(0.2 * FLOW_FULL_FORWARD * obs2[-1, 0], rel=1e-12)


def test_e2_stays_passive_outside_the_control_range():
    # I3 starts 2,618 m apart, outside 2,200 m: with a passive pursuer E2 never wakes up
    obs, infos, *_ = run(sim.make("pe1_e2_i3"), lambda o: [0.0, 0.0, 0.0, 5.0])
    assert infos[-1]["evader_fuel_usage"] == 0.0


def test_e2_repeats_for_one_seed_and_differs_between_seeds():
    naive = lambda o: [1.0, 0.0, 0.0, 1.0]  # noqa: E731
    a, ia, *_ = run(sim.make("pe1_e2_i3"), naive, seed=7)
    b, ib, *_ = run(sim.make("pe1_e2_i3"), naive, seed=7)
    c, ic, *_ = run(sim.make("pe1_e2_i3"), naive, seed=8)
    np.testing.assert_array_equal(a, b)
    assert ia[-1] == ib[-1]
    assert np.abs(a[-1, 9:15] - c[-1, 9:15]).max() > 1.0
    assert ia[-1]["evader_fuel_usage"] != ic[-1]["evader_fuel_usage"]
    # it moves only once the pursuer has come inside 2,200 m
    first_in = next(k for k, o in enumerate(a) if dist(o) < 2200.0)
    assert 0 < first_in
    assert ia[first_in - 1]["evader_fuel_usage"] == 0.0
    r, _ = propagate(a[0, 9:12], a[0, 12:15], a[first_in - 1, 0])
    assert np.abs(a[first_in - 1, 9:12] - r).max() < 1e-6
    assert ia[-1]["evader_fuel_usage"] > 50.0


def test_e2_mean_fuel_rate_matches_the_policy():
    # half the bursts fire; a firing burst's throttles are uniform in [-1, 1] on three axes,
    # so the mean thrust is 0.5 * (8000 + 4000 + 4000) / 2 = 4000 N, i.e. 1.70 kg/s on average.
    # I2 starts inside the control range (457 m) and separates at ~38 m/s, leaving it after ~46 s.
    rates = []
    for seed in range(12):
        env = sim.make("pe1_e2_i2")
        o, _ = env.reset(seed=seed)
        t_in = 0.0
        while dist(o) < 2200.0:
            o, _, _, _, info = env.step([0.0, 0.0, 0.0, 0.5])
            t_in = o[0]
        rates.append(info["evader_fuel_usage"] / t_in)
    assert np.mean(rates) == pytest.approx(4000.0 / (C.G0 * C.ISP), rel=0.15)


# ---- API -----------------------------------------------------------------------------------------


def test_unknown_scenario_lists_the_valid_names():
    with pytest.raises(ValueError, match="pe1_e1_i1.*pe1_e4_i4"):
        sim.make("pe1_e5_i1")
    with pytest.raises(ValueError, match="capture_dist"):
        sim.make("pe1_e1_i1", capture_distance=3.0)
    assert sim.make("PE1_E3_I3").scenario.name == "pe1_e3_i3"
    assert len(sim.SCENARIOS) == 16


@pytest.mark.parametrize("gid", sim.GYM_IDS)
def test_gymnasium_registration(gid):
    env = gymnasium.make(gid)
    o, info = env.reset(seed=1)
    assert o.shape == (15,) and set(info) == INFO_KEYS
    o2, *_ = env.step({"burn_vec": np.array([1.0, 0.0, 0.0, 1.0]), "ref_frame": 0, "vec_type": 0})
    assert o2[0] == 1.0


@pytest.mark.filterwarnings("ignore:.*(Box|recommend).*:UserWarning")  # KSPDG's unbounded spaces, on purpose
def test_gymnasium_env_checker_passes():
    from gymnasium.utils.env_checker import check_env

    check_env(sim.make("pe1_e2_i2"), skip_render_check=True)
