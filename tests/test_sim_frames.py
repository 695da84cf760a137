"""Body axes (SAS target, the roll as KSP has it) and the NTW frame."""

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

import sim
from sim.frames import body_axes, from_body, ntw_axes, roll_angle, roll_reference, to_body
from sim.kepler import elements_to_state
from sim.scenarios import INITIAL_ORBITS, ROLL_DEG

RP, VP = elements_to_state(*INITIAL_ORBITS[3][0])
RE, VE = elements_to_state(*INITIAL_ORBITS[3][1])


def _check_triad(ax):
    np.testing.assert_allclose(ax @ ax.T, np.eye(3), atol=1e-12)
    # right-handed (forward, right, down): forward x right = down
    np.testing.assert_allclose(np.cross(ax[0], ax[1]), ax[2], atol=1e-12)


def test_forward_points_at_the_evader_and_down_is_rolled_37_degrees_from_radial_toward_north():
    ax = body_axes(RP, VP, RE, 37.0)
    _check_triad(ax)
    u = (RE - RP) / np.linalg.norm(RE - RP)
    np.testing.assert_allclose(ax[0], u, atol=1e-14)
    # written out independently: R = radial made perpendicular to forward, N = R x forward
    rh = RP / np.linalg.norm(RP)
    R = rh - np.dot(rh, u) * u
    R /= np.linalg.norm(R)
    N = np.cross(R, u)
    g = np.radians(37.0)
    np.testing.assert_allclose(ax[2], np.cos(g) * R + np.sin(g) * N, atol=1e-12)
    np.testing.assert_allclose(ax[1], -np.sin(g) * R + np.cos(g) * N, atol=1e-12)
    # I3: the evader is ahead on the same equatorial orbit, so N is north (+z) and "down" points
    # 37 degrees up from radially outward, toward north; "right" points north and slightly inward
    assert N[2] > 0.999
    assert ax[2] @ rh == pytest.approx(np.cos(g), abs=1e-3) and ax[2][2] == pytest.approx(np.sin(g), abs=1e-3)
    assert ax[1][2] > 0.79 and ax[1] @ rh < -0.6


def test_the_old_south_down_frame_is_127_degrees_away():
    # the frame before the measurement had down = minus the orbit normal: g = -90 in this rule
    old = body_axes(RP, VP, RE, -90.0)
    h = -np.cross(RP, VP)
    h -= np.dot(h, old[0]) * old[0]
    np.testing.assert_allclose(old[2], h / np.linalg.norm(h), atol=1e-6)  # N is the orbit normal here
    new = body_axes(RP, VP, RE, 37.0)
    assert np.degrees(np.arccos(np.clip(old[2] @ new[2], -1, 1))) == pytest.approx(127.0, abs=1e-6)


@settings(max_examples=60, deadline=None)
@example(g=180.0, dx=0.0, dy=1.0, dz=1.0)  # CI's failure: the arctan2 seam
@given(g=st.floats(-179.9, 180.0), dx=st.floats(-3000, 3000), dy=st.floats(-3000, 3000), dz=st.floats(-3000, 3000))
def test_roll_angle_reads_back_the_roll_for_any_line_of_sight(g, dx, dy, dz):
    target = RP + np.array([dx, dy, dz])
    if np.linalg.norm(target - RP) < 1.0:
        return
    ax = body_axes(RP, VP, target, g)
    _check_triad(ax)
    got = roll_angle(ax, RP)
    assert -180.0 < got <= 180.0
    # compared round the circle: a roll of 180 may read back as -179.99999999994 (the seam of arctan2)
    assert (got - g + 180.0) % 360.0 - 180.0 == pytest.approx(0.0, abs=1e-7)
    R, N = roll_reference(RP, target - RP)
    np.testing.assert_allclose(np.cross(N, R), ax[0], atol=1e-12)  # N = R x forward


def test_every_scenario_has_its_roll_and_the_option_overrides_it():
    for i in (1, 2, 3, 4):
        for e in (1, 2, 3, 4):
            assert sim.make(f"pe1_e{e}_i{i}").roll_deg == ROLL_DEG[i]
    assert ROLL_DEG[3] == 37.0
    assert sim.make("pe1_e1_i3", roll_deg=-12.5).roll_deg == -12.5
    assert sim.make_vec("pe1_e2_i4", 2).roll_deg == ROLL_DEG[4]
    assert sim.make_vec("pe1_e2_i4", 2, roll_deg=3.0).roll_deg == 3.0
    with pytest.raises(ValueError, match="roll_deg"):
        sim.make("pe1_e1_i3", roll_deg=float("nan"))


def test_modelled_rolls_come_from_the_documented_model():
    # the saved attitude (nose north) slewed to the target reproduces I3's measurement by its
    # calibration; the table for I1, I2, I4 is what that model gives
    from sim import attitude

    assert attitude.slew_roll_deg(*INITIAL_ORBITS[3][:2]) == pytest.approx(19.9, abs=0.05)  # "about 20"
    assert attitude.sas_offset_deg() == pytest.approx(17.1, abs=0.05)
    for i in (1, 2, 3, 4):
        assert attitude.modelled_roll_deg(i) == pytest.approx(ROLL_DEG[i], abs=0.05)


def test_to_body_and_back():
    ax = body_axes(RP, VP, RE)
    vec = np.array([3.0, -4.0, 12.0])
    b = to_body(vec, ax)
    assert b[0] == pytest.approx(np.dot(vec, ax[0]))
    np.testing.assert_allclose(from_body(b, ax), vec, atol=1e-12)
    # the evader direction is pure "forward"
    np.testing.assert_allclose(to_body(RE - RP, ax), [np.linalg.norm(RE - RP), 0, 0], atol=1e-6)


def test_degenerate_target_straight_above_takes_r_from_the_velocity():
    target = RP * 1.001
    ax = body_axes(RP, VP, target, 0.0)
    _check_triad(ax)
    t = VP - np.dot(VP, RP) * RP / np.dot(RP, RP)
    np.testing.assert_allclose(ax[2], t / np.linalg.norm(t), atol=1e-9)  # g = 0: down = R


def test_degenerate_coincident_vessels_point_prograde():
    ax = body_axes(RP, VP, RP)
    _check_triad(ax)
    np.testing.assert_allclose(ax[0], VP / np.linalg.norm(VP), atol=1e-14)


def test_degenerate_radial_state_still_gives_a_triad():
    r = np.array([700_000.0, 0.0, 0.0])
    ax = body_axes(r, np.array([10.0, 0.0, 0.0]), r + np.array([1000.0, 0.0, 0.0]))
    _check_triad(ax)
    np.testing.assert_allclose(ax[0], [1, 0, 0])


def test_body_axes_batched_equals_single():
    rp = np.stack([RP, RP + 10.0, RP * 1.001])
    vp = np.stack([VP, VP, VP * 0.999])
    re = np.stack([RE, RP, RE + 500.0])
    axs = body_axes(rp, vp, re)
    assert axs.shape == (3, 3, 3)
    for k in range(3):
        np.testing.assert_array_equal(axs[k], body_axes(rp[k], vp[k], re[k]))


def test_ntw_frame():
    n = ntw_axes(RP, VP)
    _check_triad(n)  # N x T = W as well: rows are an orthonormal right-handed set
    np.testing.assert_allclose(n[1], VP / np.linalg.norm(VP), atol=1e-14)
    h = np.cross(RP, VP)
    np.testing.assert_allclose(n[2], h / np.linalg.norm(h), atol=1e-14)
    # circular orbit: N is radially outward
    np.testing.assert_allclose(n[0], RP / np.linalg.norm(RP), atol=1e-9)
