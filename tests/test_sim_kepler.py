"""Two-body mechanics of sim.kepler against the reference's check figures and conservation laws."""

import numpy as np
import pytest

from sim import constants as C
from sim.kepler import (
    angular_momentum,
    elements_to_state,
    mean_motion,
    orbital_energy,
    period,
    propagate,
    state_to_elements,
)
from sim.scenarios import INITIAL_ORBITS, SCENARIOS

# Real KSP snapshot a few seconds into PE1 I3 (reference document).
SNAP_P_R = np.array([707714.92, -248272.96, -0.00055])
SNAP_P_V = np.array([718.2699, 2047.6551, -0.0000087])
SNAP_E_R = np.array([708577.10, -245801.00, -0.42948])
SNAP_E_V = np.array([711.1178, 2050.1498, 0.0035782])


def test_constants_match_reference():
    assert C.WET_MASS == 6685.0
    assert C.THRUST_FORWARD == 8000.0 and C.THRUST_RIGHT == 4000.0 and C.THRUST_UP == 4000.0
    # the reference's flow formula and check figure: (0.5, 0.2, 0.3) -> 0.637 units/s
    flow_units = (0.5 * 8000 + 0.2 * 4000 + 0.3 * 4000) / (C.G0 * C.ISP) / C.KG_PER_UNIT
    assert flow_units == pytest.approx(0.637, abs=5e-4)


def test_mean_motion_of_750_km_orbit():
    assert float(mean_motion(750_000.0)) == pytest.approx(2.8933e-3, rel=1e-4)
    assert float(period(750_000.0)) == pytest.approx(2171.6, abs=0.1)


def test_i3_elements_reproduce_ksp_snapshot_5_24_s_after_epoch():
    p, e, _ = INITIAL_ORBITS[3]
    rp, vp = propagate(*elements_to_state(*p), 5.24)
    re, ve = propagate(*elements_to_state(*e), 5.24)
    assert np.abs(rp - SNAP_P_R).max() < 1.0
    assert np.abs(re - SNAP_E_R).max() < 1.0
    # KSP reports velocity about half a physics tick behind position (~0.06 m/s)
    assert np.linalg.norm(vp - SNAP_P_V) < 0.1
    assert np.linalg.norm(ve - SNAP_E_V) < 0.1
    # and the figures the reference quotes for that snapshot
    assert np.linalg.norm(re - rp) == pytest.approx(2618.0, abs=1.0)
    assert np.linalg.norm(ve - vp) == pytest.approx(7.575, abs=0.02)


def test_equatorial_orbits_run_counter_clockwise_about_z():
    r, v = elements_to_state(*INITIAL_ORBITS[3][0])
    h = np.cross(r, v)
    assert h[2] > 0 and abs(h[0]) < 1e-6 * h[2] and abs(h[1]) < 1e-6 * h[2]


def test_elements_to_state_matches_conic_geometry():
    # I1 pursuer: r must equal a(1 - e cos E) and the vis-viva speed
    el = INITIAL_ORBITS[1][0]
    r, v = elements_to_state(*el)
    rn, vn = np.linalg.norm(r), np.linalg.norm(v)
    assert vn**2 == pytest.approx(C.MU_KERBIN * (2 / rn - 1 / el.sma), rel=1e-12)
    back = state_to_elements(r, v)
    assert float(back["sma"]) == pytest.approx(el.sma, rel=1e-10)
    assert float(back["ecc"]) == pytest.approx(el.ecc, rel=1e-8)
    assert float(back["inc_deg"]) == pytest.approx(el.inc_deg, rel=1e-6)


@pytest.mark.parametrize("name", ["pe1_e1_i1", "pe1_e1_i2", "pe1_e1_i3", "pe1_e1_i4"])
def test_state_to_elements_round_trip(name):
    sc = SCENARIOS[name]
    for el in (sc.pursuer, sc.evader):
        r, v = elements_to_state(*el)
        e2 = state_to_elements(r, v)
        r2, v2 = elements_to_state(e2["sma"], e2["ecc"], e2["inc_deg"], e2["lpe_deg"], e2["lan_deg"], e2["mna"])
        assert np.abs(r2 - r).max() < 1e-6
        assert np.abs(v2 - v).max() < 1e-9


@pytest.mark.parametrize("case", [1, 2, 3, 4])
def test_one_period_returns_to_start(case):
    for el in INITIAL_ORBITS[case][:2]:
        r0, v0 = elements_to_state(*el)
        r1, v1 = propagate(r0, v0, float(period(el.sma)))
        assert np.linalg.norm(r1 - r0) / np.linalg.norm(r0) < 1e-6
        assert np.linalg.norm(v1 - v0) / np.linalg.norm(v0) < 1e-6
        # much better than required, actually
        assert np.linalg.norm(r1 - r0) < 1e-3


def test_propagation_matches_mean_anomaly_advance():
    el = INITIAL_ORBITS[4][0]  # eccentric, inclined
    dt = 123.456
    r0, v0 = elements_to_state(*el)
    r1, v1 = propagate(r0, v0, dt)
    moved = el._replace(mna=el.mna + float(mean_motion(el.sma)) * dt)
    r2, v2 = elements_to_state(*moved)
    assert np.abs(r1 - r2).max() < 1e-6
    assert np.abs(v1 - v2).max() < 1e-9


def test_coast_conserves_energy_and_angular_momentum():
    r0, v0 = elements_to_state(*INITIAL_ORBITS[1][0])
    times = np.linspace(0.0, 3000.0, 61)
    r, v = propagate(r0, v0, times)
    e = orbital_energy(r, v)
    h = angular_momentum(r, v)
    assert np.abs(e / e[0] - 1).max() < 1e-12
    assert np.abs(h - h[0]).max() / np.linalg.norm(h[0]) < 1e-12
    # and it really moved (a quarter of an orbit is over 1,000 km)
    assert np.linalg.norm(r[-1] - r0) > 1e6


def test_propagate_is_vectorised_and_composes():
    r0, v0 = elements_to_state(*INITIAL_ORBITS[4][0])
    batch_r = np.stack([r0, r0 * 1.01, r0 * 0.99])
    batch_v = np.stack([v0, v0, v0 * 1.001])
    r, v = propagate(batch_r, batch_v, np.array([10.0, -20.0, 500.0]))
    assert r.shape == (3, 3) and v.shape == (3, 3)
    for k, dt in enumerate([10.0, -20.0, 500.0]):
        rk, vk = propagate(batch_r[k], batch_v[k], dt)
        np.testing.assert_allclose(r[k], rk, rtol=0, atol=1e-9)
    # 100 s then 200 s equals 300 s; backwards undoes forwards
    ra, va = propagate(*propagate(r0, v0, 100.0), 200.0)
    rb, vb = propagate(r0, v0, 300.0)
    assert np.abs(ra - rb).max() < 1e-6 and np.abs(va - vb).max() < 1e-9
    rc, vc = propagate(rb, vb, -300.0)
    assert np.abs(rc - r0).max() < 1e-6


def test_hyperbolic_coast_conserves_energy():
    r0 = np.array([750_000.0, 0.0, 0.0])
    v0 = np.array([0.0, 3500.0, 100.0])  # above escape speed (3069 m/s)
    assert float(orbital_energy(r0, v0)) > 0
    r, v = propagate(r0, v0, np.array([100.0, 1000.0, 5000.0]))
    e = orbital_energy(r, v)
    assert np.abs(e / float(orbital_energy(r0, v0)) - 1).max() < 1e-10
