"""Predictions the agent's prompts are built from: relative state now, closest approach if nobody thrusts.

``closest_approach`` samples both Kepler orbits every 5 s over the horizon, brackets every local
minimum of the distance (a sign change of r_rel . v_rel from - to +) and refines each with a
safeguarded Newton iteration on exact Kepler states, so the answer is the continuous-time minimum,
not a grid point. All functions take one state or a batch (a leading axis).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim import observation as O
from sim._jit import njit
from sim.constants import MU_KERBIN
from sim.frames import flat3
from sim.kepler import kepler_scalar

__all__ = ["ClosestApproach", "RelativeState", "closest_approach", "relative_state"]

_NODE_SPACING = 5.0  # [s] sampling of the horizon; far below the relative-motion time scales


@dataclass(frozen=True)
class ClosestApproach:
    """Where and when pursuer and evader pass closest if neither thrusts (scalars or batch arrays).

    ``time`` is seconds from now; ``relative_position`` = r_E - r_P and ``relative_velocity`` =
    v_E - v_P at that time; ``direction`` is the unit vector of ``relative_position``; ``speed`` is
    the relative speed there.
    """

    time: float | NDArray[np.float64]
    distance: float | NDArray[np.float64]
    pursuer_position: NDArray[np.float64]
    pursuer_velocity: NDArray[np.float64]
    evader_position: NDArray[np.float64]
    evader_velocity: NDArray[np.float64]
    relative_position: NDArray[np.float64]
    relative_velocity: NDArray[np.float64]
    direction: NDArray[np.float64]
    speed: float | NDArray[np.float64]


@dataclass(frozen=True)
class RelativeState:
    """The paper's relative quantities: position = r_E - r_P, velocity = v_E - v_P, their norms and u."""

    position: NDArray[np.float64]
    velocity: NDArray[np.float64]
    distance: float | NDArray[np.float64]
    direction: NDArray[np.float64]
    speed: float | NDArray[np.float64]


@njit
def _rel_at(s: NDArray, i: int, t: float, mu: float, out: NDArray) -> float:
    """Coast both vessels of row i by t; out = [r_p, v_p, r_e, v_e]; returns r_rel . v_rel."""
    a = kepler_scalar(s[i, 0], s[i, 1], s[i, 2], s[i, 3], s[i, 4], s[i, 5], t, mu)
    b = kepler_scalar(s[i, 6], s[i, 7], s[i, 8], s[i, 9], s[i, 10], s[i, 11], t, mu)
    for k in range(6):
        out[k] = a[k]
        out[6 + k] = b[k]
    return (b[0] - a[0]) * (b[3] - a[3]) + (b[1] - a[1]) * (b[4] - a[4]) + (b[2] - a[2]) * (b[5] - a[5])


@njit
def _d2(y: NDArray) -> float:
    dx, dy, dz = y[6] - y[0], y[7] - y[1], y[8] - y[2]
    return dx * dx + dy * dy + dz * dz


@njit
def _ds(y: NDArray, mu: float) -> float:
    """d/dt (r_rel . v_rel) = |v_rel|^2 + r_rel . a_rel (gravity only)."""
    rp2 = y[0] * y[0] + y[1] * y[1] + y[2] * y[2]
    re2 = y[6] * y[6] + y[7] * y[7] + y[8] * y[8]
    kp = -mu / (rp2 * math.sqrt(rp2))
    ke = -mu / (re2 * math.sqrt(re2))
    out = 0.0
    for k in range(3):
        dr = y[6 + k] - y[k]
        dv = y[9 + k] - y[3 + k]
        da = ke * y[6 + k] - kp * y[k]
        out += dv * dv + dr * da
    return out


@njit
def _closest_kernel(s: NDArray, horizon: float, mu: float, out_t: NDArray, out_y: NDArray) -> None:
    n = s.shape[0]
    nodes = max(2, int(math.ceil(horizon / _NODE_SPACING)) + 1)
    dt = horizon / (nodes - 1)
    ya = np.empty(12)
    yb = np.empty(12)
    ym = np.empty(12)
    for i in range(n):
        for k in range(12):
            ya[k] = s[i, k]
        sa = _rel_at(s, i, 0.0, mu, ya)
        best_t = 0.0
        best = _d2(ya)
        for k in range(12):
            out_y[i, k] = ya[k]
        ta = 0.0
        for j in range(1, nodes):
            tb = horizon if j == nodes - 1 else j * dt
            sb = _rel_at(s, i, tb, mu, yb)
            db = _d2(yb)
            if db < best:
                best, best_t = db, tb
                for k in range(12):
                    out_y[i, k] = yb[k]
            if sa < 0.0 and sb >= 0.0:
                # safeguarded Newton on s(t) = r_rel . v_rel inside [lo, hi]
                lo, hi, slo, shi = ta, tb, sa, sb
                t = ta - sa * (tb - ta) / (sb - sa)
                for _ in range(40):
                    sm = _rel_at(s, i, t, mu, ym)
                    if sm < 0.0:
                        lo, slo = t, sm
                    else:
                        hi, shi = t, sm
                    d = _ds(ym, mu)
                    tn = t - sm / d if d > 0.0 else 0.5 * (lo + hi)
                    if not (tn > lo and tn < hi):
                        tn = 0.5 * (lo + hi)
                    if abs(tn - t) < 1e-10 or hi - lo < 1e-10:
                        t = tn
                        break
                    t = tn
                _rel_at(s, i, t, mu, ym)
                dm = _d2(ym)
                if dm < best:
                    best, best_t = dm, t
                    for k in range(12):
                        out_y[i, k] = ym[k]
            ta, sa = tb, sb
            for k in range(12):
                ya[k] = yb[k]
        out_t[i] = best_t


def closest_approach(
    r_p: ArrayLike, v_p: ArrayLike, r_e: ArrayLike, v_e: ArrayLike, horizon: float = 300.0, mu: float = MU_KERBIN
) -> ClosestApproach:
    """Closest approach within ``horizon`` seconds if neither vessel thrusts (exact Kepler coasts).

    Inputs are rhcbci positions [m] and velocities [m/s] of shape ``(3,)`` or ``(..., 3)``. The
    minimum may be "now" (time 0) when the vessels are separating, or the horizon's end when they
    are still closing.
    """
    horizon = float(horizon)
    if not math.isfinite(horizon) or horizon <= 0.0:
        raise ValueError(f"horizon must be a finite number of seconds > 0, got {horizon}")
    lead, (rp, vp, re, ve) = flat3(r_p, v_p, r_e, v_e)
    s = np.ascontiguousarray(np.concatenate([rp, vp, re, ve], axis=1))
    if not np.all(np.isfinite(s)):
        raise ValueError("closest_approach needs finite positions and velocities")
    out_t = np.empty(s.shape[0])
    out_y = np.empty((s.shape[0], 12))
    _closest_kernel(s, horizon, float(mu), out_t, out_y)
    y = out_y.reshape(lead + (12,))
    rel = y[..., 6:9] - y[..., 0:3]
    relv = y[..., 9:12] - y[..., 3:6]
    dist = np.linalg.norm(rel, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        direction = np.where(dist[..., None] > 0.0, rel / dist[..., None], 0.0)
    speed = np.linalg.norm(relv, axis=-1)
    t = out_t.reshape(lead)
    scalar = lead == ()
    return ClosestApproach(
        time=float(t) if scalar else t,
        distance=float(dist) if scalar else dist,
        pursuer_position=y[..., 0:3],
        pursuer_velocity=y[..., 3:6],
        evader_position=y[..., 6:9],
        evader_velocity=y[..., 9:12],
        relative_position=rel,
        relative_velocity=relv,
        direction=direction,
        speed=float(speed) if scalar else speed,
    )


def relative_state(obs: ArrayLike) -> RelativeState:
    """Relative position/velocity (evader minus pursuer), distance, unit direction, speed from obs.

    ``obs`` is one 15-float observation or a batch ``(..., 15)``.
    """
    o = np.asarray(obs, dtype=np.float64)
    if o.shape[-1:] != (O.LEN,):
        raise ValueError(f"observation must have a last axis of length {O.LEN}, got shape {o.shape}")
    rel = o[..., O.EVADER_POS] - o[..., O.PURSUER_POS]
    relv = o[..., O.EVADER_VEL] - o[..., O.PURSUER_VEL]
    dist = np.linalg.norm(rel, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        direction = np.where(dist[..., None] > 0.0, rel / dist[..., None], 0.0)
    speed = np.linalg.norm(relv, axis=-1)
    scalar = o.ndim == 1
    return RelativeState(
        position=rel,
        velocity=relv,
        distance=float(dist) if scalar else dist,
        direction=direction,
        speed=float(speed) if scalar else speed,
    )
