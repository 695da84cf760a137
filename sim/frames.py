"""Reference frames: the body axes of a vessel holding an SAS direction (roll as KSP has it), NTW.

Body frame (KSPDG's ``rhvbody``), rows forward / right / down, right-handed (forward x right = down):

* **forward** is where the nose points: for the pursuer the unit vector to the evader (it holds SAS
  "target", so its nose tracks the evader continuously, during burns too); for the E2 evader its
  velocity (SAS prograde).
* **Roll**: KSP leaves the roll about the nose wherever the starting attitude and SAS's slew put it.
  It is described by one angle ``g`` against a reference pair perpendicular to forward f:
  ``R = unit(rhat - (rhat . f) f)`` (radially outward from Kerbin) and ``N = R x f`` (north for the
  pe1 orbits, close to the orbit normal), with

      down  =  cos(g) R + sin(g) N,        right = -sin(g) R + cos(g) N.

  ``g`` is a per-scenario constant (``sim.scenarios.ROLL_DEG``; measured 37.0 degrees in real KSP
  on PE1 I3; see docs/kspdg.md), held against (R, N) at every instant: the frame is a pure
  function of the state, with nothing to carry between steps. (KSP keeps the roll by the smallest
  rotation when the line of sight swings; over the logged KSP run the two rules differ by about
  0.1 degree. They differ most where the line of sight passes close to radial, where R and this
  frame turn fast about the nose and KSP's does not; see docs/kspdg.md.)
* **Degenerate cases**: if the two vessels coincide (distance < 1 micrometre) forward falls back to
  the velocity direction (prograde), and a zero velocity to +x; if forward is within 1e-6 rad of
  the radial direction, R is taken from the velocity instead (and from the coordinate axis least
  aligned with forward if that fails too). The axes are thus always an orthonormal, right-handed
  triad.

NTW frame (KSPDG ``ref_frame`` 2), rows N / T / W: T along the velocity, W along the orbit normal
(r x v), N = T x W (radially outward on a circular orbit), as in Vallado section 3.3.3.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim._jit import njit

__all__ = ["DEFAULT_ROLL_DEG", "body_axes", "roll_pair", "roll_reference", "roll_angle", "ntw_axes", "to_body", "from_body"]

#: Roll used where no scenario says otherwise: the value measured in real KSP on PE1 I3 (the paper's case).
DEFAULT_ROLL_DEG: float = 37.0

_COINCIDENT = 1e-6  # [m] below this separation forward is undefined
_PARALLEL = 1e-6  # sine of the angle below which a roll reference counts as parallel to forward


@njit
def axes_scalar(
    rx: float, ry: float, rz: float, vx: float, vy: float, vz: float, fx: float, fy: float, fz: float,
    cg: float, sg: float,
) -> tuple[float, float, float, float, float, float, float, float, float]:
    """Body axes of a vessel at (r, v) whose nose points along (fx, fy, fz) (any length), rolled by
    the angle g (given as cos g, sin g) against the (R, N) reference.

    Returns forward, right, down as 9 floats. The one roll rule of the simulator: the pursuer (nose at
    the evader), the E2 evader (nose prograde) and every frame conversion call it. (Written with few
    divisions and roots: it runs at every integrator stage of a lateral burn.)
    """
    f2 = fx * fx + fy * fy + fz * fz
    if f2 < _COINCIDENT * _COINCIDENT:
        fx, fy, fz = vx, vy, vz
        f2 = fx * fx + fy * fy + fz * fz
        if f2 == 0.0:
            fx, fy, fz, f2 = 1.0, 0.0, 0.0, 1.0
    k = 1.0 / math.sqrt(f2)
    fx *= k
    fy *= k
    fz *= k
    # R: the radial direction made perpendicular to forward
    p = rx * fx + ry * fy + rz * fz
    ax, ay, az = rx - p * fx, ry - p * fy, rz - p * fz
    a2 = ax * ax + ay * ay + az * az
    if not a2 > _PARALLEL * _PARALLEL * (rx * rx + ry * ry + rz * rz):
        # forward (nearly) radial: take the velocity's perpendicular part instead
        p = vx * fx + vy * fy + vz * fz
        ax, ay, az = vx - p * fx, vy - p * fy, vz - p * fz
        a2 = ax * ax + ay * ay + az * az
        if not a2 > _PARALLEL * _PARALLEL * (vx * vx + vy * vy + vz * vz) or a2 == 0.0:
            # any perpendicular: the coordinate axis least aligned with forward
            ux, uy, uz = abs(fx), abs(fy), abs(fz)
            if ux <= uy and ux <= uz:
                ux, uy, uz = 1.0, 0.0, 0.0
            elif uy <= uz:
                ux, uy, uz = 0.0, 1.0, 0.0
            else:
                ux, uy, uz = 0.0, 0.0, 1.0
            p = ux * fx + uy * fy + uz * fz
            ax, ay, az = ux - p * fx, uy - p * fy, uz - p * fz
            a2 = ax * ax + ay * ay + az * az
    k = 1.0 / math.sqrt(a2)
    ax *= k
    ay *= k
    az *= k
    # N = R x f
    nx = ay * fz - az * fy
    ny = az * fx - ax * fz
    nz = ax * fy - ay * fx
    return (
        fx,
        fy,
        fz,
        cg * nx - sg * ax,
        cg * ny - sg * ay,
        cg * nz - sg * az,
        cg * ax + sg * nx,
        cg * ay + sg * ny,
        cg * az + sg * nz,
    )


@njit
def ntw_scalar(
    rx: float, ry: float, rz: float, vx: float, vy: float, vz: float
) -> tuple[float, float, float, float, float, float, float, float, float]:
    """NTW axes (N, T, W as 9 floats) of the state (r, v)."""
    vn = math.sqrt(vx * vx + vy * vy + vz * vz)
    tx, ty, tz = vx / vn, vy / vn, vz / vn
    hx = ry * vz - rz * vy
    hy = rz * vx - rx * vz
    hz = rx * vy - ry * vx
    hn = math.sqrt(hx * hx + hy * hy + hz * hz)
    wx, wy, wz = hx / hn, hy / hn, hz / hn
    return ty * wz - tz * wy, tz * wx - tx * wz, tx * wy - ty * wx, tx, ty, tz, wx, wy, wz


@njit
def _body_axes_flat(rp: NDArray, vp: NDArray, re: NDArray, cg: float, sg: float, out: NDArray):
    for i in range(rp.shape[0]):
        a = axes_scalar(
            rp[i, 0], rp[i, 1], rp[i, 2], vp[i, 0], vp[i, 1], vp[i, 2],
            re[i, 0] - rp[i, 0], re[i, 1] - rp[i, 1], re[i, 2] - rp[i, 2], cg, sg,
        )
        for k in range(9):
            out[i, k // 3, k % 3] = a[k]


@njit
def _ntw_flat(r: NDArray, v: NDArray, out: NDArray):
    for i in range(r.shape[0]):
        a = ntw_scalar(r[i, 0], r[i, 1], r[i, 2], v[i, 0], v[i, 1], v[i, 2])
        for k in range(9):
            out[i, k // 3, k % 3] = a[k]


def flat3(*arrays: ArrayLike) -> tuple[tuple[int, ...], list[NDArray]]:
    """Broadcast 3-vectors (or batches of them) together: the leading shape and (n, 3) copies."""
    arrs = [np.asarray(a, dtype=np.float64) for a in arrays]
    for a in arrs:
        if a.shape[-1:] != (3,):
            raise ValueError(f"vectors must have a last axis of length 3, got shape {a.shape}")
    lead = np.broadcast_shapes(*(a.shape[:-1] for a in arrs))
    return lead, [np.ascontiguousarray(np.broadcast_to(a, lead + (3,)).reshape(-1, 3)) for a in arrs]


def roll_pair(roll_deg: float) -> tuple[float, float]:
    """(cos g, sin g) of a roll angle in degrees, checked finite."""
    g = float(roll_deg)
    if not math.isfinite(g):
        raise ValueError(f"roll_deg must be a finite angle in degrees, got {roll_deg!r}")
    r = math.radians(g)
    return math.cos(r), math.sin(r)


def body_axes(r_p: ArrayLike, v_p: ArrayLike, r_e: ArrayLike, roll_deg: float = DEFAULT_ROLL_DEG) -> NDArray[np.float64]:
    """Pursuer body axes: a ``(..., 3, 3)`` array whose rows are forward, right, down (inertial).

    ``r_p``, ``v_p`` are the pursuer's position and velocity, ``r_e`` the evader's position (the SAS
    target), ``roll_deg`` the scenario's roll (``env.unwrapped.roll_deg``; default: the value
    measured on PE1 I3). See the module docstring for the roll rule and the degenerate cases.
    """
    cg, sg = roll_pair(roll_deg)
    lead, (rp, vp, re) = flat3(r_p, v_p, r_e)
    out = np.empty((rp.shape[0], 3, 3))
    _body_axes_flat(rp, vp, re, cg, sg, out)
    return out.reshape(lead + (3, 3))


def roll_reference(r: ArrayLike, forward: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The (R, N) pair the roll is measured against: R the radial direction made perpendicular to
    ``forward``, N = R x forward (shapes ``(..., 3)``; ``forward`` need not be a unit vector)."""
    ax = body_axes(r, np.zeros(3), np.asarray(r, dtype=np.float64) + np.asarray(forward, dtype=np.float64), 0.0)
    return ax[..., 2, :], ax[..., 1, :]  # at g = 0, down is R and right is N


def roll_angle(axes: ArrayLike, r: ArrayLike) -> float | NDArray[np.float64]:
    """The roll g [degrees, in (-180, 180]] of body axes (rows forward, right, down) at position r:
    the angle of "down" in the (R, N) reference. Inverse of the ``roll_deg`` of :func:`body_axes`."""
    a = np.asarray(axes, dtype=np.float64)
    R, N = roll_reference(r, a[..., 0, :])
    g = np.degrees(np.arctan2(np.sum(a[..., 2, :] * N, axis=-1), np.sum(a[..., 2, :] * R, axis=-1)))
    return float(g) if g.ndim == 0 else g


def ntw_axes(r: ArrayLike, v: ArrayLike) -> NDArray[np.float64]:
    """NTW axes of the orbit (r, v): a ``(..., 3, 3)`` array with rows N, T, W (inertial)."""
    lead, (rr, vv) = flat3(r, v)
    out = np.empty((rr.shape[0], 3, 3))
    _ntw_flat(rr, vv, out)
    return out.reshape(lead + (3, 3))


def to_body(vec: ArrayLike, axes: ArrayLike) -> NDArray[np.float64]:
    """Components of the inertial vector(s) ``vec`` along the rows of ``axes`` (forward, right, down)."""
    return np.einsum("...ij,...j->...i", np.asarray(axes, dtype=np.float64), np.asarray(vec, dtype=np.float64))


def from_body(vec: ArrayLike, axes: ArrayLike) -> NDArray[np.float64]:
    """Inertial vector(s) from components ``vec`` along the rows of ``axes`` (inverse of to_body)."""
    return np.einsum("...ji,...j->...i", np.asarray(axes, dtype=np.float64), np.asarray(vec, dtype=np.float64))
