"""Pursuer body axes (SAS target, documented roll convention) and the NTW frame."""

import numpy as np
import pytest

from sim.frames import body_axes, from_body, ntw_axes, to_body
from sim.kepler import elements_to_state
from sim.scenarios import INITIAL_ORBITS

RP, VP = elements_to_state(*INITIAL_ORBITS[3][0])
RE, VE = elements_to_state(*INITIAL_ORBITS[3][1])


def _check_triad(ax):
    np.testing.assert_allclose(ax @ ax.T, np.eye(3), atol=1e-12)
    # right-handed (forward, right, down): forward x right = down
    np.testing.assert_allclose(np.cross(ax[0], ax[1]), ax[2], atol=1e-12)


def test_forward_points_at_the_evader_and_roll_follows_minus_orbit_normal():
    ax = body_axes(RP, VP, RE)
    _check_triad(ax)
    u = (RE - RP) / np.linalg.norm(RE - RP)
    np.testing.assert_allclose(ax[0], u, atol=1e-14)
    h = np.cross(RP, VP)
    h /= np.linalg.norm(h)
    # down = component of -h perpendicular to forward (I3: the evader is ahead on the same orbit)
    d = -h - np.dot(-h, u) * u
    np.testing.assert_allclose(ax[2], d / np.linalg.norm(d), atol=1e-12)
    assert ax[2][2] < -0.999  # "down" is south for these counter-clockwise equatorial orbits
    # right points away from Kerbin for a target ahead along the track
    assert np.dot(ax[1], RP / np.linalg.norm(RP)) > 0.99


def test_to_body_and_back():
    ax = body_axes(RP, VP, RE)
    vec = np.array([3.0, -4.0, 12.0])
    b = to_body(vec, ax)
    assert b[0] == pytest.approx(np.dot(vec, ax[0]))
    np.testing.assert_allclose(from_body(b, ax), vec, atol=1e-12)
    # the evader direction is pure "forward"
    np.testing.assert_allclose(to_body(RE - RP, ax), [np.linalg.norm(RE - RP), 0, 0], atol=1e-6)


def test_degenerate_target_along_orbit_normal_uses_nadir():
    h = np.cross(RP, VP)
    target = RP + 100.0 * h / np.linalg.norm(h)
    ax = body_axes(RP, VP, target)
    _check_triad(ax)
    nadir = -RP / np.linalg.norm(RP)
    np.testing.assert_allclose(ax[2], nadir, atol=1e-9)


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
