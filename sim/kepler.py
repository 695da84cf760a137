"""Two-body orbits about Kerbin: Keplerian elements to state, and exact coasting.

Coasting uses the universal-variable formulation of Kepler's problem (Vallado, *Fundamentals of
Astrodynamics and Applications*, algorithm 8; Curtis, *Orbital Mechanics for Engineering
Students*, section 3.7) with Lagrange f and g coefficients. It is exact to rounding for ellipses,
parabolas and hyperbolas alike, so a coast of any length costs one Newton solve and never drifts
the way a step-by-step integrator does.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim._jit import njit
from sim.constants import MU_KERBIN

__all__ = [
    "elements_to_state",
    "state_to_elements",
    "propagate",
    "orbital_energy",
    "angular_momentum",
    "period",
    "mean_motion",
]


# --------------------------------------------------------------------------------------------
# Scalar core (compiled with numba; also called from sim.pe1.kernel and sim.predict)
# --------------------------------------------------------------------------------------------


@njit
def stumpff(z: float) -> tuple[float, float]:
    """Stumpff functions C(z), S(z); a series near 0 avoids the cancellation of the closed forms."""
    if z > 0.1:
        s = math.sqrt(z)
        return (1.0 - math.cos(s)) / z, (s - math.sin(s)) / (s * z)
    if z < -0.1:
        s = math.sqrt(-z)
        return (math.cosh(s) - 1.0) / (-z), (math.sinh(s) - s) / (s * (-z))
    # C = sum (-z)^k / (2k+2)!,  S = sum (-z)^k / (2k+3)!  (|z| <= 0.1: 8 terms reach 1e-22)
    c = 1.0 / 20922789888000.0  # 1/16!
    s_ = 1.0 / 355687428096000.0  # 1/17!
    c = 1.0 / 87178291200.0 - z * c  # 1/14!
    s_ = 1.0 / 1307674368000.0 - z * s_  # 1/15!
    c = 1.0 / 479001600.0 - z * c  # 1/12!
    s_ = 1.0 / 6227020800.0 - z * s_  # 1/13!
    c = 1.0 / 3628800.0 - z * c  # 1/10!
    s_ = 1.0 / 39916800.0 - z * s_  # 1/11!
    c = 1.0 / 40320.0 - z * c  # 1/8!
    s_ = 1.0 / 362880.0 - z * s_  # 1/9!
    c = 1.0 / 720.0 - z * c  # 1/6!
    s_ = 1.0 / 5040.0 - z * s_  # 1/7!
    c = 1.0 / 24.0 - z * c  # 1/4!
    s_ = 1.0 / 120.0 - z * s_  # 1/5!
    c = 0.5 - z * c
    s_ = 1.0 / 6.0 - z * s_
    return c, s_


@njit
def kepler_scalar(
    rx: float, ry: float, rz: float, vx: float, vy: float, vz: float, dt: float, mu: float
) -> tuple[float, float, float, float, float, float]:
    """Coast the state (r, v) by ``dt`` seconds on its two-body orbit; returns (r, v) as 6 floats."""
    if dt == 0.0:
        return rx, ry, rz, vx, vy, vz
    r0 = math.sqrt(rx * rx + ry * ry + rz * rz)
    v2 = vx * vx + vy * vy + vz * vz
    rv = rx * vx + ry * vy + rz * vz
    smu = math.sqrt(mu)
    alpha = 2.0 / r0 - v2 / mu  # 1/a
    # First guess: the short-arc value sqrt(mu) dt / r0 is excellent for the seconds-long arcs the
    # simulator uses; for long ellipse arcs Vallado's sqrt(mu) dt alpha is better.
    if alpha * r0 > 1e-8 and abs(dt) * smu * alpha > 0.5:
        chi = smu * dt * alpha
    else:
        chi = smu * dt / r0
    a1 = rv / smu
    a2 = 1.0 - alpha * r0
    c = 0.5
    s = 1.0 / 6.0
    for _ in range(60):
        z = alpha * chi * chi
        c, s = stumpff(z)
        chi2 = chi * chi
        f = a1 * chi2 * c + a2 * chi2 * chi * s + r0 * chi - smu * dt
        df = a1 * chi * (1.0 - z * s) + a2 * chi2 * c + r0
        step = f / df
        chi -= step
        if abs(step) <= 1e-12 * (abs(chi) + 1e-3):
            break
    z = alpha * chi * chi
    c, s = stumpff(z)
    chi2 = chi * chi
    f = 1.0 - chi2 / r0 * c
    g = dt - chi2 * chi / smu * s
    nx = f * rx + g * vx
    ny = f * ry + g * vy
    nz = f * rz + g * vz
    rn = math.sqrt(nx * nx + ny * ny + nz * nz)
    fdot = smu / (rn * r0) * (z * chi * s - chi)
    gdot = 1.0 - chi2 / rn * c
    return (
        nx,
        ny,
        nz,
        fdot * rx + gdot * vx,
        fdot * ry + gdot * vy,
        fdot * rz + gdot * vz,
    )


@njit
def _propagate_flat(r: NDArray, v: NDArray, dt: NDArray, mu: float, r_out: NDArray, v_out: NDArray):
    for i in range(r.shape[0]):
        x = kepler_scalar(r[i, 0], r[i, 1], r[i, 2], v[i, 0], v[i, 1], v[i, 2], dt[i], mu)
        r_out[i, 0] = x[0]
        r_out[i, 1] = x[1]
        r_out[i, 2] = x[2]
        v_out[i, 0] = x[3]
        v_out[i, 1] = x[4]
        v_out[i, 2] = x[5]


# --------------------------------------------------------------------------------------------
# Public, vectorised API
# --------------------------------------------------------------------------------------------


def propagate(
    r: ArrayLike, v: ArrayLike, dt: ArrayLike, mu: float = MU_KERBIN
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Exact two-body coast of position ``r`` [m] and velocity ``v`` [m/s] by ``dt`` seconds.

    ``r`` and ``v`` have shape ``(..., 3)``; ``dt`` broadcasts against the leading axes, so one state
    can be sampled at many times or many states coasted at once. Returns ``(r, v)`` at ``t + dt``.
    """
    r = np.asarray(r, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    dt = np.asarray(dt, dtype=np.float64)
    if r.shape[-1:] != (3,) or v.shape[-1:] != (3,):
        raise ValueError(f"r and v must have a last axis of length 3, got {r.shape} and {v.shape}")
    lead = np.broadcast_shapes(r.shape[:-1], v.shape[:-1], dt.shape)
    rb = np.ascontiguousarray(np.broadcast_to(r, lead + (3,)).reshape(-1, 3))
    vb = np.ascontiguousarray(np.broadcast_to(v, lead + (3,)).reshape(-1, 3))
    tb = np.ascontiguousarray(np.broadcast_to(dt, lead).reshape(-1))
    r_out = np.empty_like(rb)
    v_out = np.empty_like(vb)
    _propagate_flat(rb, vb, tb, float(mu), r_out, v_out)
    return r_out.reshape(lead + (3,)), v_out.reshape(lead + (3,))


def _rot3(angle: NDArray) -> NDArray:
    c, s = np.cos(angle), np.sin(angle)
    z, o = np.zeros_like(c), np.ones_like(c)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def _rot1(angle: NDArray) -> NDArray:
    c, s = np.cos(angle), np.sin(angle)
    z, o = np.zeros_like(c), np.ones_like(c)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)


def elements_to_state(
    sma: ArrayLike,
    ecc: ArrayLike,
    inc_deg: ArrayLike,
    lpe_deg: ArrayLike,
    lan_deg: ArrayLike,
    mna: ArrayLike,
    mu: float = MU_KERBIN,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Position and velocity from Keplerian elements (elliptic orbits), in KSPDG's rhcbci frame.

    Arguments follow KSP's save files: semi-major axis [m], eccentricity, inclination, argument of
    periapsis (``LPE``) and longitude of the ascending node (``LAN``) in degrees, mean anomaly
    (``MNA``) in radians. The perifocal state is rotated by R3(LAN) R1(INC) R3(LPE), the standard
    mapping, which reproduces KSPDG's recorded telemetry (see the tests).
    """
    a, e = np.asarray(sma, dtype=np.float64), np.asarray(ecc, dtype=np.float64)
    i = np.radians(np.asarray(inc_deg, dtype=np.float64))
    w = np.radians(np.asarray(lpe_deg, dtype=np.float64))
    om = np.radians(np.asarray(lan_deg, dtype=np.float64))
    m = np.asarray(mna, dtype=np.float64)
    a, e, i, w, om, m = np.broadcast_arrays(a, e, i, w, om, m)
    if np.any(e >= 1.0) or np.any(e < 0.0) or np.any(a <= 0.0):
        raise ValueError("elements_to_state handles elliptic orbits only (0 <= ecc < 1, sma > 0)")
    big_e = m + e * np.sin(m)  # Kepler's equation by Newton from a standard first guess
    for _ in range(50):
        d = (big_e - e * np.sin(big_e) - m) / (1.0 - e * np.cos(big_e))
        big_e = big_e - d
        if np.all(np.abs(d) < 1e-15):
            break
    nu = 2.0 * np.arctan2(np.sqrt(1.0 + e) * np.sin(big_e / 2.0), np.sqrt(1.0 - e) * np.cos(big_e / 2.0))
    p = a * (1.0 - e * e)
    rad = a * (1.0 - e * np.cos(big_e))
    zero = np.zeros_like(nu)
    r_pf = np.stack([rad * np.cos(nu), rad * np.sin(nu), zero], -1)
    k = np.sqrt(mu / p)
    v_pf = np.stack([-k * np.sin(nu), k * (e + np.cos(nu)), zero], -1)
    rot = _rot3(om) @ _rot1(i) @ _rot3(w)
    return np.einsum("...ij,...j->...i", rot, r_pf), np.einsum("...ij,...j->...i", rot, v_pf)


def state_to_elements(r: ArrayLike, v: ArrayLike, mu: float = MU_KERBIN) -> dict[str, NDArray]:
    """Keplerian elements (same names and units as :func:`elements_to_state`) of a state.

    Angles that are undefined for circular or equatorial orbits are set by the usual conventions
    (node along +x, periapsis at the node), so the mapping round-trips positions exactly.
    """
    r = np.asarray(r, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    h = np.cross(r, v)
    rn = np.linalg.norm(r, axis=-1)
    hn = np.linalg.norm(h, axis=-1)
    n = np.cross(np.array([0.0, 0.0, 1.0]), h)
    nn = np.linalg.norm(n, axis=-1)
    e_vec = np.cross(v, h) / mu - r / rn[..., None]
    ecc = np.linalg.norm(e_vec, axis=-1)
    energy = 0.5 * np.einsum("...i,...i->...", v, v) - mu / rn
    sma = -mu / (2.0 * energy)
    inc = np.arctan2(np.hypot(h[..., 0], h[..., 1]), h[..., 2])  # accurate for tiny inclinations
    lan = np.where(nn > 1e-12 * hn, np.arctan2(n[..., 1], n[..., 0]), 0.0)
    node = np.stack([np.cos(lan), np.sin(lan), np.zeros_like(lan)], -1)
    hhat = h / hn[..., None]
    perp = np.cross(hhat, node)

    def angle_from_node(vec: NDArray) -> NDArray:
        return np.arctan2(np.einsum("...i,...i->...", vec, perp), np.einsum("...i,...i->...", vec, node))

    u = angle_from_node(r)  # argument of latitude
    circular = ecc < 1e-11
    lpe = np.where(circular, 0.0, angle_from_node(e_vec))
    nu = u - lpe
    big_e = 2.0 * np.arctan2(np.sqrt(1.0 - ecc) * np.sin(nu / 2.0), np.sqrt(1.0 + ecc) * np.cos(nu / 2.0))
    mna = np.mod(big_e - ecc * np.sin(big_e), 2.0 * np.pi)
    return {
        "sma": sma,
        "ecc": ecc,
        "inc_deg": np.degrees(inc),
        "lpe_deg": np.mod(np.degrees(lpe), 360.0),
        "lan_deg": np.mod(np.degrees(lan), 360.0),
        "mna": mna,
    }


def orbital_energy(r: ArrayLike, v: ArrayLike, mu: float = MU_KERBIN) -> NDArray[np.float64]:
    """Specific orbital energy v^2/2 - mu/r [J/kg]; constant on a coast, raised by prograde thrust."""
    r = np.asarray(r, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    return 0.5 * np.einsum("...i,...i->...", v, v) - mu / np.linalg.norm(r, axis=-1)


def angular_momentum(r: ArrayLike, v: ArrayLike) -> NDArray[np.float64]:
    """Specific angular momentum vector r x v [m^2/s]; constant on a coast."""
    return np.cross(np.asarray(r, dtype=np.float64), np.asarray(v, dtype=np.float64))


def mean_motion(sma: ArrayLike, mu: float = MU_KERBIN) -> NDArray[np.float64]:
    """Mean motion sqrt(mu / a^3) [rad/s]."""
    return np.sqrt(mu / np.asarray(sma, dtype=np.float64) ** 3)


def period(sma: ArrayLike, mu: float = MU_KERBIN) -> NDArray[np.float64]:
    """Orbital period 2 pi sqrt(a^3 / mu) [s]."""
    return 2.0 * np.pi / mean_motion(sma, mu)
