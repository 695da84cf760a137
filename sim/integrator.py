"""The integrator every game's kernel shares: Dormand-Prince 5(4), its workspace, and the events on
a step's quintic Hermite interpolant (the smallest distance and threshold crossings).

A kernel owns its state layout and its equations of motion; what it takes from here, by these public
names, is the tableau (``A21`` ... ``E7_``), the scratch workspace (``new_workspace`` and its row
indices ``W_*``: stages, stage state, step ends, interior minimum, the relative interpolant) and the
event finders on row ``W_C``: ``hermite`` (fit the quintic to relative p, v, a at both ends, row
``W_R``), ``dist2`` / ``radial`` (|p|^2 and p.p' at tau), ``root`` (Illinois), ``minimum`` (the
step's smallest distance) and ``crossing`` (the first crossing of a distance level). pe1's kernel
(``sim.pe1.kernel``) and lbg1's (``sim.lbg1.kernel``) are both built on them; sb1 runs on pe1's.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from sim._jit import njit

__all__ = [
    "A21", "A31", "A32", "A41", "A42", "A43", "A51", "A52", "A53", "A54", "A61", "A62", "A63", "A64", "A65",
    "B1", "B3", "B4", "B5", "B6", "C2", "C3", "C4", "C5", "E1_", "E3_", "E4_", "E5_", "E6_", "E7_",
    "W_K", "W_YT", "W_Y0", "W_Y1", "W_YE", "W_C", "W_R", "W_X", "W_ROWS", "W_COLS", "new_workspace",
    "hermite", "dist2", "radial", "root", "minimum", "crossing",
]

# Dormand-Prince 5(4) tableau
C2, C3, C4, C5 = 1.0 / 5.0, 3.0 / 10.0, 4.0 / 5.0, 8.0 / 9.0
A21 = 1.0 / 5.0
A31, A32 = 3.0 / 40.0, 9.0 / 40.0
A41, A42, A43 = 44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0
A51, A52, A53, A54 = 19372.0 / 6561.0, -25360.0 / 2187.0, 64448.0 / 6561.0, -212.0 / 729.0
A61, A62, A63, A64, A65 = 9017.0 / 3168.0, -355.0 / 33.0, 46732.0 / 5247.0, 49.0 / 176.0, -5103.0 / 18656.0
B1, B3, B4, B5, B6 = 35.0 / 384.0, 500.0 / 1113.0, 125.0 / 192.0, -2187.0 / 6784.0, 11.0 / 84.0
E1_, E3_, E4_, E5_, E6_, E7_ = (
    71.0 / 57600.0,
    -71.0 / 16695.0,
    71.0 / 1920.0,
    -17253.0 / 339200.0,
    22.0 / 525.0,
    -1.0 / 40.0,
)


# ---------------------------------------------------------------------------------------------
# Scratch workspace: one (14, 18) array per batch, so compiled calls pass few arrays (numba
# reference-counts every array argument of a call; with many arrays that costs more than the maths)
# ---------------------------------------------------------------------------------------------

W_K = 0  # rows 0-6: Dormand-Prince stages
W_YT = 7  # stage state
W_Y0 = 8  # state at the start of the current step
W_Y1 = 9  # state at its end
W_YE = 10  # state at an interior minimum
W_C = 11  # quintic coefficients of the relative position: c[k, j] at column 6 k + j
W_R = 12  # relative p0, v0, a0, p1, v1, a1 at columns 0, 3, ..., 15
W_X = 13  # arc context (X_* indices)
W_ROWS = 14
W_COLS = 18


@njit
def new_workspace() -> NDArray:
    """Scratch space for one batch's integration (pe1's ``step_rows`` / ``step_env``, lbg1's kernel)."""
    return np.zeros((W_ROWS, W_COLS))


# ---------------------------------------------------------------------------------------------
# Relative motion over one step: quintic Hermite interpolant, minima and threshold crossings


@njit(inline="always")
def hermite(WS: NDArray, h: float) -> None:
    """Coefficients (row C) of the quintic matching relative p, v, a (row R) at tau = 0 and h."""
    h2 = h * h
    h3 = h2 * h
    for k in range(3):
        p0, v0, a0 = WS[W_R, k], WS[W_R, 3 + k], WS[W_R, 6 + k]
        p1, v1, a1 = WS[W_R, 9 + k], WS[W_R, 12 + k], WS[W_R, 15 + k]
        dp = p1 - p0 - v0 * h - 0.5 * a0 * h2
        dv = (v1 - v0 - a0 * h) * h
        da = (a1 - a0) * h2
        b = 6 * k
        WS[W_C, b] = p0
        WS[W_C, b + 1] = v0
        WS[W_C, b + 2] = 0.5 * a0
        WS[W_C, b + 3] = (10.0 * dp - 4.0 * dv + 0.5 * da) / h3
        WS[W_C, b + 4] = (-15.0 * dp + 7.0 * dv - da) / (h3 * h)
        WS[W_C, b + 5] = (6.0 * dp - 3.0 * dv + 0.5 * da) / (h3 * h2)


@njit(inline="always")
def dist2(WS: NDArray, t: float) -> float:
    s = 0.0
    for k in range(3):
        b = 6 * k
        p = ((((WS[W_C, b + 5] * t + WS[W_C, b + 4]) * t + WS[W_C, b + 3]) * t + WS[W_C, b + 2]) * t
             + WS[W_C, b + 1]) * t + WS[W_C, b]
        s += p * p
    return s


@njit(inline="always")
def radial(WS: NDArray, t: float) -> float:
    """p . p' (half the derivative of the squared distance)."""
    s = 0.0
    for k in range(3):
        b = 6 * k
        p = ((((WS[W_C, b + 5] * t + WS[W_C, b + 4]) * t + WS[W_C, b + 3]) * t + WS[W_C, b + 2]) * t
             + WS[W_C, b + 1]) * t + WS[W_C, b]
        dp = (((5.0 * WS[W_C, b + 5] * t + 4.0 * WS[W_C, b + 4]) * t + 3.0 * WS[W_C, b + 3]) * t
              + 2.0 * WS[W_C, b + 2]) * t + WS[W_C, b + 1]
        s += p * dp
    return s


@njit
def root(WS: NDArray, a: float, b: float, fa: float, fb: float, mode: int, level: float) -> float:
    """Illinois (modified regula falsi) root in [a, b] of p.p' (mode 0) or |p|^2 - level (mode 1)."""
    if fa == 0.0:
        return a
    if fb == 0.0:
        return b
    tol = 1e-12 * abs(b - a) + 1e-13
    for _ in range(80):
        m = b - fb * (b - a) / (fb - fa)
        if not (m > min(a, b) and m < max(a, b)):
            m = 0.5 * (a + b)
        fm = radial(WS, m) if mode == 0 else dist2(WS, m) - level
        if fm == 0.0:
            return m
        if (fm > 0.0) == (fb > 0.0):
            fa *= 0.5
        else:
            a, fa = b, fb
        b, fb = m, fm
        if abs(b - a) <= tol:
            break
    return b


@njit(inline="always")
def minimum(WS: NDArray, h: float, d0sq: float, d1sq: float, s0: float, s1: float) -> tuple[float, float]:
    """(tau, distance^2) of the smallest distance over [0, h], endpoints included.

    Local minima are where p.p' changes sign from - to +; p.p' is sampled at quarter steps so a
    minimum-maximum pair inside one step is not missed.
    """
    if d0sq <= d1sq:
        best_t, best = 0.0, d0sq
    else:
        best_t, best = h, d1sq
    ta, sa = 0.0, s0
    for j in range(1, 5):
        tb = h * j / 4.0
        sb = s1 if j == 4 else radial(WS, tb)
        if sa < 0.0 and sb >= 0.0:
            tm = root(WS, ta, tb, sa, sb, 0, 0.0)
            dm = dist2(WS, tm)
            if dm < best:
                best_t, best = tm, dm
        ta, sa = tb, sb
    return best_t, best


@njit(inline="always")
def crossing(WS: NDArray, h: float, d0sq: float, d1sq: float, tmin: float, dminsq: float, level: float,
              inward: bool) -> float:
    """First tau in [0, h] where the distance crosses sqrt(level) inward (or outward); -1 if none.

    A state already on the far side at tau = 0 counts as crossing at 0, which makes the switching
    robust to the rounding of the previous cut.
    """
    if inward:
        if d0sq < level:
            return 0.0
        if dminsq < level:
            return root(WS, 0.0, tmin, d0sq - level, dminsq - level, 1, level)
        return -1.0
    if d0sq > level:
        return 0.0
    if d1sq > level:
        return root(WS, tmin, h, dminsq - level, d1sq - level, 1, level)
    return -1.0
