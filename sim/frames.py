"""Reference frames: the pursuer's body axes (SAS target mode) and the NTW orbital frame.

Body frame (KSPDG's ``rhvbody``), rows forward / right / down, right-handed (forward x right = down):

* **forward** is the unit vector from the pursuer to the evader: the pursuer holds SAS "target", so
  its nose tracks the evader continuously, during burns too.
* **Roll convention** (KSP leaves roll to wherever SAS happened to settle, so we pick one and keep
  it): **down** is the component of *minus the pursuer's orbit normal* (-(r x v)/|r x v|)
  perpendicular to forward. For equatorial counter-clockwise orbits (all the pe1 cases) "down" is
  therefore "south", "up" is north, and for a target ahead along the track "right" points away
  from Kerbin (radially outward).
* **right** = down x forward completes the set.
* Degenerate cases: if forward is within 1e-6 rad of the orbit normal, the roll reference becomes
  nadir (-r/|r|); if the two vessels coincide (distance < 1 micrometre), forward falls back to the
  pursuer's velocity direction (prograde); a zero velocity falls back to +x. The axes are thus
  always an orthonormal, right-handed triad.

NTW frame (KSPDG ``ref_frame`` 2), rows N / T / W: T along the velocity, W along the orbit normal
(r x v), N = T x W (radially outward on a circular orbit), as in Vallado section 3.3.3.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim._jit import njit

__all__ = ["body_axes", "ntw_axes", "to_body", "from_body"]

_COINCIDENT = 1e-6  # [m] below this separation forward is undefined
_PARALLEL = 1e-6  # sine of the angle below which a roll reference counts as parallel to forward


@njit
def axes_scalar(
    rx: float, ry: float, rz: float, vx: float, vy: float, vz: float, fx: float, fy: float, fz: float
) -> tuple[float, float, float, float, float, float, float, float, float]:
    """Body axes of a vessel at (r, v) whose nose points along (fx, fy, fz) (any length).

    Returns forward, right, down as 9 floats. Shared by the pursuer (nose at the evader) and the
    evader policies (nose prograde or orbit-normal), so every vessel uses the same roll convention.
    (Written with few divisions and roots: it runs at every integrator stage.)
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
    # roll reference: minus the orbit normal h = r x v, made perpendicular to forward
    hx = ry * vz - rz * vy
    hy = rz * vx - rx * vz
    hz = rx * vy - ry * vx
    p = hx * fx + hy * fy + hz * fz
    dx, dy, dz = p * fx - hx, p * fy - hy, p * fz - hz
    d2 = dx * dx + dy * dy + dz * dz
    if not d2 > _PARALLEL * _PARALLEL * (hx * hx + hy * hy + hz * hz):
        # forward (nearly) along the orbit normal, or no orbit normal: nadir
        p = -(rx * fx + ry * fy + rz * fz)
        dx, dy, dz = -rx - p * fx, -ry - p * fy, -rz - p * fz
        d2 = dx * dx + dy * dy + dz * dz
        if not d2 > _PARALLEL * _PARALLEL * (rx * rx + ry * ry + rz * rz):
            # any perpendicular: the coordinate axis least aligned with forward
            ax, ay, az = abs(fx), abs(fy), abs(fz)
            if ax <= ay and ax <= az:
                ux, uy, uz = 1.0, 0.0, 0.0
            elif ay <= az:
                ux, uy, uz = 0.0, 1.0, 0.0
            else:
                ux, uy, uz = 0.0, 0.0, 1.0
            p = ux * fx + uy * fy + uz * fz
            dx, dy, dz = ux - p * fx, uy - p * fy, uz - p * fz
            d2 = dx * dx + dy * dy + dz * dz
    k = 1.0 / math.sqrt(d2)
    dx *= k
    dy *= k
    dz *= k
    # right = down x forward
    return (
        fx,
        fy,
        fz,
        dy * fz - dz * fy,
        dz * fx - dx * fz,
        dx * fy - dy * fx,
        dx,
        dy,
        dz,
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
def _body_axes_flat(rp: NDArray, vp: NDArray, re: NDArray, out: NDArray):
    for i in range(rp.shape[0]):
        a = axes_scalar(
            rp[i, 0], rp[i, 1], rp[i, 2], vp[i, 0], vp[i, 1], vp[i, 2],
            re[i, 0] - rp[i, 0], re[i, 1] - rp[i, 1], re[i, 2] - rp[i, 2],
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


def body_axes(r_p: ArrayLike, v_p: ArrayLike, r_e: ArrayLike) -> NDArray[np.float64]:
    """Pursuer body axes: a ``(..., 3, 3)`` array whose rows are forward, right, down (inertial).

    ``r_p``, ``v_p`` are the pursuer's position and velocity, ``r_e`` the evader's position (the SAS
    target). See the module docstring for the roll convention and the degenerate cases.
    """
    lead, (rp, vp, re) = flat3(r_p, v_p, r_e)
    out = np.empty((rp.shape[0], 3, 3))
    _body_axes_flat(rp, vp, re, out)
    return out.reshape(lead + (3, 3))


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
