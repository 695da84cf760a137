"""sim.predict: closest approach on Kepler coasts against brute force, relative state from obs."""

import numpy as np
import pytest

import sim
from sim.kepler import propagate
from sim.predict import closest_approach, relative_state


def brute_force(rp, vp, re, ve, horizon=300.0):
    t = np.linspace(0.0, horizon, int(horizon * 20) + 1)  # 0.05 s grid
    a, _ = propagate(rp, vp, t)
    b, _ = propagate(re, ve, t)
    d = np.linalg.norm(b - a, axis=1)
    k = int(d.argmin())
    lo, hi = t[max(k - 1, 0)], t[min(k + 1, len(t) - 1)]
    t2 = np.linspace(lo, hi, 2001)  # then 0.05 ms around the minimum
    a, _ = propagate(rp, vp, t2)
    b, _ = propagate(re, ve, t2)
    d2 = np.linalg.norm(b - a, axis=1)
    return t2[d2.argmin()], d2.min()


def initial(name):
    o, _ = sim.make(name).reset()
    return o[3:6], o[6:9], o[9:12], o[12:15]


def test_i1_conjunction_is_predicted_as_a_near_miss():
    ca = closest_approach(*initial("pe1_e1_i1"))
    t, d = brute_force(*initial("pe1_e1_i1"))
    assert ca.time == pytest.approx(121.73, abs=0.01)
    assert ca.distance == pytest.approx(0.0603, abs=1e-3)  # the unactuated I1 conjunction
    assert ca.distance <= d + 1e-9 and d - ca.distance < 1e-3
    assert ca.time == pytest.approx(t, abs=1e-3)


def test_i4_minimum_inside_the_horizon():
    ca = closest_approach(*initial("pe1_e1_i4"))
    t, d = brute_force(*initial("pe1_e1_i4"))
    assert ca.time == pytest.approx(62.9956, abs=1e-3)
    assert ca.distance == pytest.approx(999.5375, abs=1e-3)
    assert abs(ca.distance - d) < 1e-6 and ca.time == pytest.approx(t, abs=1e-3)


def test_separating_vessels_have_their_minimum_now():
    ca = closest_approach(*initial("pe1_e1_i2"))  # I2: 457 m apart and separating at 38 m/s
    assert ca.time == 0.0
    assert ca.distance == pytest.approx(456.78, abs=0.01)


def test_closing_vessels_have_their_minimum_at_the_horizon():
    rp, vp, re, ve = initial("pe1_e1_i3")
    u = (re - rp) / np.linalg.norm(re - rp)
    rp2, vp2 = rp, vp + 5.0 * u  # closing at ~5 m/s: 2.6 km takes ~500 s, beyond a 100 s horizon
    ca = closest_approach(rp2, vp2, re, ve, horizon=100.0)
    assert ca.time == 100.0
    _, d = brute_force(rp2, vp2, re, ve, horizon=100.0)
    assert ca.distance == pytest.approx(d, abs=1e-6)


def test_fields_are_consistent():
    rp, vp, re, ve = initial("pe1_e1_i4")
    ca = closest_approach(rp, vp, re, ve)
    p, pv = propagate(rp, vp, ca.time)
    e, ev = propagate(re, ve, ca.time)
    np.testing.assert_allclose(ca.pursuer_position, p, atol=1e-6)
    np.testing.assert_allclose(ca.evader_velocity, ev, atol=1e-9)
    np.testing.assert_allclose(ca.relative_position, e - p, atol=1e-6)
    np.testing.assert_allclose(ca.relative_velocity, ev - pv, atol=1e-9)
    assert np.linalg.norm(ca.direction) == pytest.approx(1.0)
    assert ca.distance == pytest.approx(np.linalg.norm(e - p), abs=1e-6)
    assert ca.speed == pytest.approx(np.linalg.norm(ev - pv), abs=1e-9)
    # at a true interior minimum the relative velocity is perpendicular to the relative position
    assert abs(np.dot(ca.relative_position, ca.relative_velocity)) / (ca.distance * ca.speed) < 1e-6


def test_random_geometries_against_brute_force_and_batched():
    rng = np.random.default_rng(42)
    rp, vp, re, ve = initial("pe1_e1_i3")
    n = 12
    rps = rp + rng.normal(0, 500.0, (n, 3))
    vps = vp + rng.normal(0, 15.0, (n, 3))
    batch = closest_approach(rps, vps, np.tile(re, (n, 1)), np.tile(ve, (n, 1)))
    assert batch.distance.shape == (n,) and batch.relative_position.shape == (n, 3)
    for k in range(n):
        one = closest_approach(rps[k], vps[k], re, ve)
        assert one.distance == batch.distance[k] and one.time == batch.time[k]
        t, d = brute_force(rps[k], vps[k], re, ve)
        assert one.distance <= d + 1e-9
        assert d - one.distance < 1e-4


def test_horizon_must_be_positive():
    with pytest.raises(ValueError, match="horizon"):
        closest_approach(*initial("pe1_e1_i3"), horizon=0.0)
    with pytest.raises(ValueError, match="finite"):
        closest_approach(np.array([np.nan, 0, 0]), *initial("pe1_e1_i3")[1:])


def test_relative_state():
    env = sim.make("pe1_e1_i3")
    o, _ = env.reset()
    rs = relative_state(o)
    np.testing.assert_array_equal(rs.position, o[9:12] - o[3:6])
    np.testing.assert_array_equal(rs.velocity, o[12:15] - o[6:9])
    assert rs.distance == pytest.approx(2617.99, abs=0.01)
    assert rs.speed == pytest.approx(7.5746, abs=1e-4)
    np.testing.assert_allclose(rs.direction, rs.position / rs.distance)
    venv = sim.make_vec("pe1_e1_i3", num_envs=3)
    obs, _ = venv.reset()
    rsb = relative_state(obs)
    assert rsb.distance.shape == (3,) and rsb.direction.shape == (3, 3)
    assert rsb.distance[2] == rs.distance
    with pytest.raises(ValueError, match="15"):
        relative_state(np.zeros(14))
