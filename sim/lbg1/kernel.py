"""The compiled core of the lady-bandit-guard game: three vessels in one float64 state row.

Built from ``sim.pe1.kernel``' pieces: its Dormand-Prince 5(4) tableau and step-size rule, its
workspace layout and its quintic-Hermite interpolant with the minimum and threshold-crossing
finders, and ``sim.kepler``'s exact coasts. What is new is the 18-dimensional state (Bandit, Lady,
Guard), the Guard's three-phase pursuit and the Lady's single evasive burn.

How a step is simulated
-----------------------
The agent's action is converted once, at the start of the step, into the Bandit's body-frame
throttle (nose on the Lady, SAS target) and held. The step is cut into *arcs* wherever a force
changes: a vessel running dry, the Lady's burn starting or ending, the Guard changing phase.
Inside an arc every thrust direction is a smooth function of the state (the Bandit's nose tracks
the Lady, the Guard points along the relative velocity or at the Bandit, the Lady along her orbit
normal), so the integrator takes long steps; nobody thrusting means exact Kepler coasts.

Over every integration step the Lady-Bandit and Bandit-Guard separations are quintic Hermite
polynomials. On them the kernel finds, between step boundaries too: the distance minima (the
``_continuous`` metrics), the instants either distance crosses 5 m (capture, checked continuously
as KSPDG's termination thread does), and the controllers' decisions:

* the Guard's state machine (KSPDG's ``LBG1_LG1_ParentEnv.lady_guard_policy``) is evaluated on
  the physics-tick grid (0.02 s from the episode start), where KSPDG's thread polls kRPC in a
  tight loop; a phase change cuts the arc at that tick. Its sleeps (1 s after engaging the
  autopilot, 1 s to turn toward the Bandit) end at the first tick after them. The scan skips only
  ticks where the exit provably cannot hold yet (from bounds on how fast |v| and the angle between
  -v and the line of sight can change), so it decides exactly what a tick-by-tick check decides.
* the LG2 Lady checks min(Lady-Bandit, Bandit-Guard distance) < 500 m every 0.1 s.

KSPDG's sampled metrics (``closest_lady_bandit_approach`` and the rest) are updated once at reset
and at the end of every step, from the state there, as KSPDG's ``get_info`` samples them.

Attitude is ideal: every vessel points where its controller asks at once (KSPDG's pointing-error
gate in the zero-out phase therefore never holds the thrust back).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from sim._jit import njit
from sim.integrator import (
    A21, A31, A32, A41, A42, A43, A51, A52, A53, A54, A61, A62, A63, A64, A65,
    B1, B3, B4, B5, B6, C2, C3, C4, C5, E1_, E3_, E4_, E5_, E6_, E7_,
    W_C, W_R, W_X, W_Y0, W_Y1, W_YE, W_YT,
    crossing, dist2, hermite, minimum, new_workspace,
)
from sim.frames import axes_scalar, ntw_scalar
from sim.kepler import kepler_scalar

# ---- state row ----------------------------------------------------------------------------------
T = 0  # mission elapsed time [s]
RB, VB = 1, 4  # Bandit position, velocity (the 18-vector y = S[1:19] is Bandit, Lady, Guard)
RL, VL = 7, 10  # Lady
RG, VG = 13, 16  # Guard
NY = 18
PROP_B, PROP_L, PROP_G = 19, 20, 21  # propellant [kg]
PROP0_B, PROP0_L, PROP0_G = 22, 23, 24  # at reset
S_LB, S_LBT, S_BG, S_DS = 25, 26, 27, 28  # KSPDG's sampled metrics (min over samples)
C_LB, C_LBT, C_BG, C_BGT = 29, 30, 31, 32  # the same minima over the continuous trajectory
DONE = 33  # 0 running, 1 Lady captured, 2 Bandit captured, 3 timed out
G_MODE = 34  # Guard phase (G_*)
G_START = 35  # when it began [s]
L_MODE = 36  # Lady phase (L_*)
L_DIR = 37  # +1: burn along the orbit normal (heading 90), -1: anti-normal (heading 270)
L_TRIG = 38  # when the Lady detected the Bandit [s]
T0 = 39  # episode start: origin of the controllers' clocks
H_PREV = 40  # last step size proposed by the integrator [s]
GX, GY, GZ = 41, 42, 43  # a plug-in Guard policy's inertial throttle
NSTATE = 44

DONE_LADY, DONE_BANDIT, DONE_TIMEOUT = 1.0, 2.0, 3.0

# Guard phases. WAIT: autopilot engaged, sleeping; ZERO: zero-out the relative velocity; TURN:
# pointing at the Bandit, sleeping; BURN: direct pursuit; COAST: until velocity and position
# misalign; EXT: a user's policy (the command in GX..GZ)
G_OFF, G_WAIT, G_ZERO, G_TURN, G_BURN, G_COAST, G_EXT = 0, 1, 2, 3, 4, 5, 6
# Lady phases (LG2): WATCH for the Bandit, ARMED (burn scheduled), BURN, SPENT; IDLE is passive
L_IDLE, L_WATCH, L_ARMED, L_BURN, L_SPENT = 0, 1, 2, 3, 4

# Guard and Lady policies (parameter P_GUARD / P_LADY)
GUARD_PASSIVE, GUARD_HEURISTIC, GUARD_EXTERNAL = 0, 1, 2
LADY_PASSIVE, LADY_EVASIVE = 0, 1

# ---- parameters -----------------------------------------------------------------------------------
P_MU = 0
P_CAP_L = 1  # Lady capture distance [m]
P_CAP_B = 2  # Bandit capture distance [m]
P_TIMEOUT = 3
P_DRY = 4  # Bandit and Guard dry mass [kg]
P_FF, P_FB, P_FR, P_FL, P_FD, P_FU = 5, 6, 7, 8, 9, 10  # RCS max thrust per body direction [N]
P_VEX = 11  # RCS exhaust velocity [m/s]
P_DRY_L = 12  # Lady dry mass [kg]
P_LF = 13  # Lady engine thrust [N]
P_LVEX = 14  # Lady engine exhaust velocity [m/s]
P_GUARD = 15
P_LADY = 16
P_GTHR = 17  # pursuit_throttle
P_VMIN = 18  # min_speed_thresh [m/s]
P_VMAX = 19  # max_speed_thresh [m/s]
P_COSANG = 20  # cos(ang_vel_pos_thresh)
P_LOOP = 21  # loop_timeout [s]
P_REORIENT = 22  # reorient_time [s]
P_MINBURN = 23  # min_burn_time [s]
P_TICK = 24  # the Guard's polling period [s]
P_EDIST = 25  # LG2 detection distance [m]
P_ECHECK = 26  # LG2 check period [s]
P_EDELAY = 27  # LG2 burn delay after detection [s]
P_EDUR = 28  # LG2 burn duration [s]
P_ETHR = 29  # LG2 burn throttle
P_ATOL_R = 30
P_ATOL_V = 31
P_HMAX = 32
P_KG_UNIT = 33  # monopropellant kg per unit
P_COSG = 34  # Bandit body-frame roll g (sim.frames): cos g, sin g (see bandit_axes)
P_SING = 35
NPARAM = 36

NCMD = 6  # burn_vec x, y, z, duration, ref_frame, vec_type; a 7th column, if 1, samples at the end
CMD_SAMPLE = 6
NOBS = 21
INFO_KEYS = (
    "closest_lady_bandit_approach",
    "closest_lady_bandit_approach_time",
    "closest_bandit_guard_approach",
    "minimum_lady_bandit_distance_speed_product",
    "bandit_fuel_usage",
    "lady_fuel_usage",
    "guard_fuel_usage",
    "weighted_score",
    "closest_lady_bandit_approach_continuous",
    "closest_lady_bandit_approach_continuous_time",
    "closest_bandit_guard_approach_continuous",
    "closest_bandit_guard_approach_continuous_time",
    "weighted_score_continuous",
)
NINFO = len(INFO_KEYS)
SCORE_BG_SCALE = 1e6  # KSPDG's V_SCORE_BG_DIST_SCALE
SCORE_BG_OFFSET = 0.1  # KSPDG's V_SCORE_BG_DIST_OFFSET

EV_NONE, EV_LADY, EV_BANDIT, EV_GUARD, EV_WATCH = 0, 1, 2, 3, 4

# ---- arc context (workspace row W_X) ---------------------------------------------------------------
X_BON, X_BFF, X_BFR, X_BFD, X_BM0, X_BMD = 0, 1, 2, 3, 4, 5
X_LON, X_LF, X_LM0, X_LMD = 6, 7, 8, 9
X_GMODE, X_GF, X_GM0, X_GMD, X_GX, X_GY, X_GZ = 10, 11, 12, 13, 14, 15, 16
GF_NONE, GF_ALONG_V, GF_AT_BANDIT, GF_INERTIAL = 0, 1, 2, 3


@njit(inline="always")
def bandit_axes(rx: float, ry: float, rz: float, vx: float, vy: float, vz: float,
                fx: float, fy: float, fz: float, cg: float, sg: float) -> tuple:
    """The Bandit's body axes (forward, right, down as 9 floats), nose along (fx, fy, fz).

    The one place this game decides the body frame's roll: ``sim.frames``' rule (the one every pe1
    vessel uses), rolled by the angle g given as (cos g, sin g), the env's ``roll_deg``.
    """
    return axes_scalar(rx, ry, rz, vx, vy, vz, fx, fy, fz, cg, sg)


# ---------------------------------------------------------------------------------------------
# Equations of motion and one Dormand-Prince step (18 components)
# ---------------------------------------------------------------------------------------------


@njit(inline="always")
def _grav(WS: NDArray, row: int, off: int, mu: float) -> tuple[float, float, float]:
    x, y, z = WS[row, off], WS[row, off + 1], WS[row, off + 2]
    r2 = x * x + y * y + z * z
    k = -mu / (r2 * math.sqrt(r2))
    return k * x, k * y, k * z


@njit(inline="always")
def _rhs(tau: float, WS: NDArray, src: int, dst: int, P: NDArray) -> None:
    """d/dt of [Bandit, Lady, Guard] (row ``src``) into row ``dst``: gravity plus each vessel's thrust.
    (Indexes the workspace directly: an array view per call would cost more than the maths.)"""
    mu = P[P_MU]
    abx, aby, abz = _grav(WS, src, 0, mu)
    alx, aly, alz = _grav(WS, src, 6, mu)
    agx, agy, agz = _grav(WS, src, 12, mu)
    if WS[W_X, X_BON] != 0.0:
        im = 1.0 / (WS[W_X, X_BM0] - WS[W_X, X_BMD] * tau)
        ff, fr, fd = WS[W_X, X_BFF] * im, WS[W_X, X_BFR] * im, WS[W_X, X_BFD] * im
        dx, dy, dz = WS[src, 6] - WS[src, 0], WS[src, 7] - WS[src, 1], WS[src, 8] - WS[src, 2]
        d2 = dx * dx + dy * dy + dz * dz
        if fr == 0.0 and fd == 0.0 and d2 > 1e-12:
            k = ff / math.sqrt(d2)
            abx += k * dx
            aby += k * dy
            abz += k * dz
        else:
            a = bandit_axes(WS[src, 0], WS[src, 1], WS[src, 2], WS[src, 3], WS[src, 4], WS[src, 5],
                            dx, dy, dz, P[P_COSG], P[P_SING])
            abx += ff * a[0] + fr * a[3] + fd * a[6]
            aby += ff * a[1] + fr * a[4] + fd * a[7]
            abz += ff * a[2] + fr * a[5] + fd * a[8]
    if WS[W_X, X_LON] != 0.0:
        rx, ry, rz = WS[src, 6], WS[src, 7], WS[src, 8]
        vx, vy, vz = WS[src, 9], WS[src, 10], WS[src, 11]
        hx, hy, hz = ry * vz - rz * vy, rz * vx - rx * vz, rx * vy - ry * vx
        k = WS[W_X, X_LF] / ((WS[W_X, X_LM0] - WS[W_X, X_LMD] * tau) * math.sqrt(hx * hx + hy * hy + hz * hz))
        alx += k * hx
        aly += k * hy
        alz += k * hz
    gm = WS[W_X, X_GMODE]
    if gm != GF_NONE:
        im = WS[W_X, X_GF] / (WS[W_X, X_GM0] - WS[W_X, X_GMD] * tau)
        if gm == GF_ALONG_V:  # nose along -v, reverse RCS: pushes the Guard along v = v_B - v_G
            wx, wy, wz = WS[src, 3] - WS[src, 15], WS[src, 4] - WS[src, 16], WS[src, 5] - WS[src, 17]
        elif gm == GF_AT_BANDIT:
            wx, wy, wz = WS[src, 0] - WS[src, 12], WS[src, 1] - WS[src, 13], WS[src, 2] - WS[src, 14]
        else:
            wx, wy, wz = WS[W_X, X_GX], WS[W_X, X_GY], WS[W_X, X_GZ]
        if gm != GF_INERTIAL:
            n = math.sqrt(wx * wx + wy * wy + wz * wz)
            im = im / n if n > 0.0 else 0.0
        agx += im * wx
        agy += im * wy
        agz += im * wz
    for k3 in range(3):
        WS[dst, k3] = WS[src, 3 + k3]
        WS[dst, 6 + k3] = WS[src, 9 + k3]
        WS[dst, 12 + k3] = WS[src, 15 + k3]
    WS[dst, 3], WS[dst, 4], WS[dst, 5] = abx, aby, abz
    WS[dst, 9], WS[dst, 10], WS[dst, 11] = alx, aly, alz
    WS[dst, 15], WS[dst, 16], WS[dst, 17] = agx, agy, agz


@njit
def _dopri(WS: NDArray, P: NDArray, tau: float, h: float, dst: int) -> float:
    """One Dormand-Prince 5(4) step of size h from row Y0 into row ``dst``; returns the scaled error.
    Afterwards row 0 holds f(y0) and row 6 f(y1) (the end accelerations)."""
    y0, yt = W_Y0, W_YT
    _rhs(tau, WS, y0, 0, P)
    for i in range(NY):
        WS[yt, i] = WS[y0, i] + h * A21 * WS[0, i]
    _rhs(tau + C2 * h, WS, yt, 1, P)
    for i in range(NY):
        WS[yt, i] = WS[y0, i] + h * (A31 * WS[0, i] + A32 * WS[1, i])
    _rhs(tau + C3 * h, WS, yt, 2, P)
    for i in range(NY):
        WS[yt, i] = WS[y0, i] + h * (A41 * WS[0, i] + A42 * WS[1, i] + A43 * WS[2, i])
    _rhs(tau + C4 * h, WS, yt, 3, P)
    for i in range(NY):
        WS[yt, i] = WS[y0, i] + h * (A51 * WS[0, i] + A52 * WS[1, i] + A53 * WS[2, i] + A54 * WS[3, i])
    _rhs(tau + C5 * h, WS, yt, 4, P)
    for i in range(NY):
        WS[yt, i] = WS[y0, i] + h * (
            A61 * WS[0, i] + A62 * WS[1, i] + A63 * WS[2, i] + A64 * WS[3, i] + A65 * WS[4, i]
        )
    _rhs(tau + h, WS, yt, 5, P)
    for i in range(NY):
        WS[dst, i] = WS[y0, i] + h * (B1 * WS[0, i] + B3 * WS[2, i] + B4 * WS[3, i] + B5 * WS[4, i] + B6 * WS[5, i])
    _rhs(tau + h, WS, dst, 6, P)
    err = 0.0
    ar, av = P[P_ATOL_R], P[P_ATOL_V]
    for i in range(NY):
        e = h * (
            E1_ * WS[0, i] + E3_ * WS[2, i] + E4_ * WS[3, i] + E5_ * WS[4, i] + E6_ * WS[5, i] + E7_ * WS[6, i]
        )
        e = abs(e) / (ar if (i % 6) < 3 else av)
        if e > err:
            err = e
    return err


@njit(inline="always")
def _kepler_vessel(WS: NDArray, src: int, dst: int, off: int, h: float, mu: float) -> None:
    s = kepler_scalar(WS[src, off], WS[src, off + 1], WS[src, off + 2], WS[src, off + 3], WS[src, off + 4],
                      WS[src, off + 5], h, mu)
    for i in range(6):
        WS[dst, off + i] = s[i]


@njit(inline="always")
def _coasters(WS: NDArray, src: int, dst: int, h: float, mu: float) -> None:
    """Replace the end state of every vessel that does not thrust in this arc by its Kepler arc."""
    if WS[W_X, X_BON] == 0.0:
        _kepler_vessel(WS, src, dst, 0, h, mu)
    if WS[W_X, X_LON] == 0.0:
        _kepler_vessel(WS, src, dst, 6, h, mu)
    if WS[W_X, X_GMODE] == GF_NONE:
        _kepler_vessel(WS, src, dst, 12, h, mu)


@njit
def _exact(WS: NDArray, P: NDArray, tau: float, h: float, coast: bool, dst: int) -> None:
    """The state h after row Y0 into row ``dst`` (a cut inside the current step)."""
    if h <= 0.0:
        for i in range(NY):
            WS[dst, i] = WS[W_Y0, i]
        return
    if not coast:
        _dopri(WS, P, tau, h, dst)
    _coasters(WS, W_Y0, dst, h, P[P_MU])


# ---------------------------------------------------------------------------------------------
# Relative motion on the quintic: positions and velocities at the controllers' ticks
# ---------------------------------------------------------------------------------------------


@njit(inline="always")
def _pair(WS: NDArray, a: int, b: int) -> tuple[float, float, float, float]:
    """Fill row W_R with p = r_b - r_a (vessel offsets a, b) and its rates at both ends of the step
    (from rows Y0, Y1 and the accelerations in rows 0 and 6); return |p0|^2, |p1|^2, p0.v0, p1.v1."""
    d0 = d1 = s0 = s1 = 0.0
    for k in range(3):
        p0 = WS[W_Y0, b + k] - WS[W_Y0, a + k]
        v0 = WS[W_Y0, b + 3 + k] - WS[W_Y0, a + 3 + k]
        p1 = WS[W_Y1, b + k] - WS[W_Y1, a + k]
        v1 = WS[W_Y1, b + 3 + k] - WS[W_Y1, a + 3 + k]
        WS[W_R, k], WS[W_R, 3 + k], WS[W_R, 9 + k], WS[W_R, 12 + k] = p0, v0, p1, v1
        WS[W_R, 6 + k] = WS[0, b + 3 + k] - WS[0, a + 3 + k]
        WS[W_R, 15 + k] = WS[6, b + 3 + k] - WS[6, a + 3 + k]
        d0 += p0 * p0
        d1 += p1 * p1
        s0 += p0 * v0
        s1 += p1 * v1
    return d0, d1, s0, s1


@njit(inline="always")
def _poly(WS: NDArray, b: int, t: float) -> tuple[float, float]:
    """Value and derivative at t of the quintic with coefficients WS[W_C, b:b+6]."""
    c0, c1, c2 = WS[W_C, b], WS[W_C, b + 1], WS[W_C, b + 2]
    c3, c4, c5 = WS[W_C, b + 3], WS[W_C, b + 4], WS[W_C, b + 5]
    p = ((((c5 * t + c4) * t + c3) * t + c2) * t + c1) * t + c0
    dp = (((5.0 * c5 * t + 4.0 * c4) * t + 3.0 * c3) * t + 2.0 * c2) * t + c1
    return p, dp


@njit(inline="always")
def _pv(WS: NDArray, t: float) -> tuple[float, float, float, float, float, float]:
    """Relative position and velocity of the current quintic (row W_C) at step-local time t."""
    px, vx = _poly(WS, 0, t)
    py, vy = _poly(WS, 6, t)
    pz, vz = _poly(WS, 12, t)
    return px, py, pz, vx, vy, vz


@njit(inline="always")
def _guard_exit(mode: float, since: float, px: float, py: float, pz: float, vx: float, vy: float,
                vz: float, P: NDArray) -> bool:
    """Whether the Guard leaves its current phase at a tick, ``since`` seconds into the phase, with
    p = r_B - r_G and v = v_B - v_G (KSPDG's breakout conditions, checked before each command)."""
    v2 = vx * vx + vy * vy + vz * vz
    if mode == G_ZERO:
        return v2 < P[P_VMIN] * P[P_VMIN] or since > P[P_LOOP]
    misaligned = False
    p2 = px * px + py * py + pz * pz
    if v2 > 0.0 and p2 > 0.0:  # angle between -v and p above the threshold
        misaligned = -(vx * px + vy * py + vz * pz) < P[P_COSANG] * math.sqrt(v2 * p2)
    if mode == G_BURN:
        return v2 > P[P_VMAX] * P[P_VMAX] or since > P[P_LOOP] or (misaligned and since > P[P_MINBURN])
    if mode == G_COAST:
        return misaligned
    return False


@njit(inline="always")
def _guard_margin(mode: float, since: float, px: float, py: float, pz: float, vx: float, vy: float,
                  vz: float, P: NDArray, amax: float) -> float:
    """Seconds during which the Guard's exit condition cannot become true, from the state at a tick
    (so the scan may skip those ticks): a lower bound from |d|v|/dt| <= amax and, for the angle
    between -v and p, its rate <= |a| / |v| + |v| / |p| bounded over the interval."""
    v = math.sqrt(vx * vx + vy * vy + vz * vz)
    p = math.sqrt(px * px + py * py + pz * pz)
    if mode == G_ZERO:
        return min((v - P[P_VMIN]) / amax, P[P_LOOP] - since)
    margin = P[P_LOOP] - since if mode == G_BURN else 10.0
    if mode == G_BURN:
        margin = min(margin, (P[P_VMAX] - v) / amax)
    if mode == G_BURN and since <= P[P_MINBURN]:
        return min(margin, P[P_MINBURN] - since)  # the angle is not checked yet
    if v <= 0.0 or p <= 0.0:
        return 0.0
    c = -(vx * px + vy * py + vz * pz) / (v * p)
    ang = math.acos(min(1.0, max(-1.0, c)))
    limit = math.acos(min(1.0, max(-1.0, P[P_COSANG])))
    # over an interval short enough that |v| >= v/2 and |p| >= p/2 the angle turns at most this fast
    span = min(v / (2.0 * amax), p / (3.0 * v))
    rate = 2.0 * amax / v + 3.0 * v / p
    return min(margin, span, (limit - ang) / rate)


TICK_EPS = 1e-7  # [periods] a tick this close after an arc's end belongs to that arc


@njit(inline="always")
def _next_tick(t: float, t0: float, period: float) -> int:
    """Index k of the first tick t0 + k period after t (ticks within TICK_EPS of t are t's own)."""
    return int(math.floor((t - t0) / period + TICK_EPS)) + 1


@njit(inline="always")
def _tick_at_or_after(t: float, t0: float, period: float) -> float:
    """The first tick t0 + k period at or after t."""
    return t0 + math.ceil((t - t0) / period - TICK_EPS) * period


@njit(inline="always")
def _on_tick(t: float, t0: float, period: float) -> bool:
    x = (t - t0) / period
    return abs(x - round(x)) < 1e-6


@njit(inline="always")
def _watch_tick(WS: NDArray, t: float, h: float, before: float, t0: float, period: float, level: float) -> float:
    """Step-local time of the first LG2 check (every ``period`` from t0) in (t, t + h], before
    ``before``, at which the current pair's squared distance is under ``level``; -1 if none."""
    k = _next_tick(t, t0, period)
    while True:
        s = t0 + k * period - t
        if s > h + TICK_EPS * period or s >= before:
            return -1.0
        if dist2(WS, s) < level:
            return s
        k += 1


# ---------------------------------------------------------------------------------------------
# Arcs
# ---------------------------------------------------------------------------------------------


@njit(inline="always")
def _record_continuous(S: NDArray, WS: NDArray, row: int, t: float, which: int) -> None:
    """Update the continuous minimum of pair ``which`` (0 Lady-Bandit, 1 Bandit-Guard) from ``row``."""
    s = 0.0
    if which == 0:
        for k in range(3):
            d = WS[row, 6 + k] - WS[row, k]
            s += d * d
        d = math.sqrt(s)
        if d < S[C_LB]:
            S[C_LB] = d
            S[C_LBT] = t
    else:
        for k in range(3):
            d = WS[row, k] - WS[row, 12 + k]
            s += d * d
        d = math.sqrt(s)
        if d < S[C_BG]:
            S[C_BG] = d
            S[C_BGT] = t


@njit
def _arc(S: NDArray, P: NDArray, WS: NDArray, t_stop: float, scan_guard: bool, watch: bool) -> int:
    """Advance S to ``t_stop`` with the forces of the context row fixed, stopping early at the first
    event (a capture, a Guard phase change at a tick, the LG2 Lady's detection). Returns its code."""
    mu = P[P_MU]
    x = WS[W_X]
    coast = x[X_BON] == 0.0 and x[X_LON] == 0.0 and x[X_GMODE] == GF_NONE
    y0, y1 = W_Y0, W_Y1
    for i in range(NY):
        WS[y0, i] = S[1 + i]
    tau = 0.0
    t = S[T]
    hmax = P[P_HMAX]
    wl = P[P_CAP_L] * P[P_CAP_L] if P[P_CAP_L] > 0.0 else -1.0  # <= 0: capture disabled
    wb = P[P_CAP_B] * P[P_CAP_B] if P[P_CAP_B] > 0.0 else -1.0
    we = P[P_EDIST] * P[P_EDIST]
    t0, tick, echeck = S[T0], P[P_TICK], P[P_ECHECK]
    gmode, gstart = S[G_MODE], S[G_START]
    # the thrusts' largest accelerations in this arc (masses at least what is left after hmax)
    athrust = 0.0
    if x[X_BON] != 0.0:
        fb = math.sqrt(x[X_BFF] ** 2 + x[X_BFR] ** 2 + x[X_BFD] ** 2)
        athrust += fb / max(x[X_BM0] - x[X_BMD] * (t_stop - t), P[P_DRY])
    if x[X_GMODE] != GF_NONE:
        athrust += x[X_GF] / max(x[X_GM0] - x[X_GMD] * (t_stop - t), P[P_DRY])
    athrust *= 1.0 + 1e-9
    while True:
        rem = t_stop - t
        if rem <= 0.0:
            return EV_NONE
        if coast:
            h = rem
            for off in (0, 6, 12):
                _kepler_vessel(WS, y0, y1, off, h, mu)
            for off in (0, 6, 12):
                a = _grav(WS, y0, off, mu)
                b = _grav(WS, y1, off, mu)
                for k in range(3):
                    WS[0, off + 3 + k] = a[k]
                    WS[6, off + 3 + k] = b[k]
        else:
            h_old = S[H_PREV]
            h = min(h_old, rem)
            clipped = h == rem
            if rem - h < 1e-3 * h:
                h = rem
                clipped = True
            while True:
                err = _dopri(WS, P, tau, h, y1)
                if err <= 1.0 or h < 1e-7:
                    break
                h *= max(0.2, 0.9 * err ** -0.2)
                clipped = False
            fac = 5.0 if err < 1e-10 else min(5.0, max(0.2, 0.9 * err ** -0.2))
            prop = min(h * fac, hmax)
            if clipped and prop >= h:
                prop = max(prop, h_old)
            S[H_PREV] = min(prop, hmax)
            _coasters(WS, y0, y1, h, mu)
        ev = EV_NONE
        tev = h + 1.0
        # Lady-Bandit: minimum, capture, LG2 watch
        d0, d1, s0, s1 = _pair(WS, 0, 6)
        hermite(WS, h)
        tml, dml = minimum(WS, h, d0, d1, s0, s1)
        if wl > 0.0:
            tc = crossing(WS, h, d0, d1, tml, dml, wl, True)
            if tc >= 0.0:
                ev, tev = EV_LADY, tc
        if watch and dml < we:
            s = _watch_tick(WS, t, h, tev, t0, echeck, we)
            if s >= 0.0:
                ev, tev = EV_WATCH, s
        # Bandit-Guard: minimum, capture, the Guard's ticks, LG2 watch
        d0, d1, s0, s1 = _pair(WS, 12, 0)
        hermite(WS, h)
        tmg, dmg = minimum(WS, h, d0, d1, s0, s1)
        if wb > 0.0:
            tc = crossing(WS, h, d0, d1, tmg, dmg, wb, True)
            if tc >= 0.0 and tc < tev:
                ev, tev = EV_BANDIT, tc
        if watch and dmg < we:
            s = _watch_tick(WS, t, h, tev, t0, echeck, we)
            if s >= 0.0:
                ev, tev = EV_WATCH, s
        if scan_guard:
            # bound on the relative acceleration: both thrusts at end-of-step mass, and gravity's gradient
            rb = math.sqrt(WS[y0, 0] ** 2 + WS[y0, 1] ** 2 + WS[y0, 2] ** 2)
            tidal = 3.0 * mu / (0.95 * rb) ** 3
            k = _next_tick(t, t0, tick)
            while True:
                tk = t0 + k * tick
                s = tk - t
                if s > h + TICK_EPS * tick or s >= tev:
                    break
                px, py, pz, vx, vy, vz = _pv(WS, s)
                since = tk - gstart
                if _guard_exit(gmode, since, px, py, pz, vx, vy, vz, P):
                    ev, tev = EV_GUARD, s
                    break
                reach = math.sqrt(px * px + py * py + pz * pz) + 10.0 * math.sqrt(vx * vx + vy * vy + vz * vz) + 500.0
                safe = _guard_margin(gmode, since, px, py, pz, vx, vy, vz, P, athrust + tidal * reach)
                k += max(1, int(min(safe, 10.0) / tick))  # never past a tick where it could hold
        tcut = tev if ev != EV_NONE else h
        # interior minima before the cut that beat the records: re-evaluate them exactly
        if tml > 0.0 and tml < tcut and dml < S[C_LB] * S[C_LB]:
            _exact(WS, P, tau, tml, coast, W_YE)
            _record_continuous(S, WS, W_YE, t + tml, 0)
        if tmg > 0.0 and tmg < tcut and dmg < S[C_BG] * S[C_BG]:
            _exact(WS, P, tau, tmg, coast, W_YE)
            _record_continuous(S, WS, W_YE, t + tmg, 1)
        if ev != EV_NONE:
            _exact(WS, P, tau, tev, coast, y1)
            t = t + tev
            if ev == EV_GUARD or ev == EV_WATCH:  # land exactly on the tick
                period = tick if ev == EV_GUARD else echeck
                t = t0 + round((t - t0) / period) * period
        else:
            t = t_stop if h == rem else t + h
        tau += tcut
        for i in range(NY):
            S[1 + i] = WS[y1, i]
            WS[y0, i] = WS[y1, i]
        S[T] = t
        _record_continuous(S, WS, y1, t, 0)
        _record_continuous(S, WS, y1, t, 1)
        if ev != EV_NONE:
            return ev


# ---------------------------------------------------------------------------------------------
# The controllers and a step
# ---------------------------------------------------------------------------------------------


@njit(inline="always")
def _dist(S: NDArray, a: int, b: int) -> float:
    dx, dy, dz = S[b] - S[a], S[b + 1] - S[a + 1], S[b + 2] - S[a + 2]
    return math.sqrt(dx * dx + dy * dy + dz * dz)


@njit(inline="always")
def _wake(S: NDArray, P: NDArray) -> float:
    """The tick at which the Guard's current sleep (WAIT or TURN) ends."""
    return _tick_at_or_after(S[G_START] + P[P_REORIENT], S[T0], P[P_TICK])


@njit
def _guard_tick(S: NDArray, P: NDArray) -> None:
    """Run the Guard's state machine at the tick S[T] on the exact state (several phases may end
    at one tick, as KSPDG's loops check their breakout conditions before commanding)."""
    t = S[T]
    px, py, pz = S[RB] - S[RG], S[RB + 1] - S[RG + 1], S[RB + 2] - S[RG + 2]
    vx, vy, vz = S[VB] - S[VG], S[VB + 1] - S[VG + 1], S[VB + 2] - S[VG + 2]
    for _ in range(8):
        mode = S[G_MODE]
        since = t - S[G_START]
        if mode == G_WAIT or mode == G_TURN:
            if t < _wake(S, P) - 1e-9:
                return
            S[G_MODE] = G_ZERO if mode == G_WAIT else G_BURN
        elif mode == G_ZERO or mode == G_BURN or mode == G_COAST:
            if not _guard_exit(mode, since, px, py, pz, vx, vy, vz, P):
                return
            S[G_MODE] = G_TURN if mode == G_ZERO else (G_COAST if mode == G_BURN else G_ZERO)
        else:
            return
        S[G_START] = t


@njit(inline="always")
def _watch_hit(S: NDArray, P: NDArray) -> bool:
    return min(_dist(S, RL, RB), _dist(S, RB, RG)) < P[P_EDIST]


@njit
def _advance(S: NDArray, P: NDArray, WS: NDArray, ff: float, fr: float, fd: float, mdot_b: float,
             t_end: float) -> None:
    """Run the world from S[T] to t_end holding the Bandit's body-frame forces (ff, fr, fd)."""
    x = WS[W_X]
    for i in range(WS.shape[1]):
        x[i] = 0.0
    vex, lvex = P[P_VEX], P[P_LVEX]
    t0, tick = S[T0], P[P_TICK]
    guard = 0
    while S[T] < t_end and S[DONE] == 0.0 and guard < 1_000_000:  # the guard is never reached
        guard += 1
        t = S[T]
        b_on = mdot_b > 0.0 and S[PROP_B] > 0.0
        l_on = S[L_MODE] == L_BURN and S[PROP_L] > 0.0
        gmode = S[G_MODE]
        gf = GF_NONE
        gforce = mdot_g = 0.0
        if S[PROP_G] > 0.0:
            if gmode == G_ZERO:
                gf, gforce = GF_ALONG_V, P[P_GTHR] * P[P_FB]
            elif gmode == G_BURN:
                gf, gforce = GF_AT_BANDIT, P[P_GTHR] * P[P_FF]
            elif gmode == G_EXT:  # the nose along the command, |command| <= 1 of the forward thrust
                n = math.sqrt(S[GX] * S[GX] + S[GY] * S[GY] + S[GZ] * S[GZ])
                if n > 0.0:
                    k = 1.0 / max(n, 1.0)
                    x[X_GX], x[X_GY], x[X_GZ] = S[GX] * k, S[GY] * k, S[GZ] * k
                    gf, gforce = GF_INERTIAL, P[P_FF]
            mdot_g = gforce / vex
            if gf == GF_INERTIAL:
                mdot_g *= math.sqrt(x[X_GX] * x[X_GX] + x[X_GY] * x[X_GY] + x[X_GZ] * x[X_GZ])
        mdot_l = P[P_ETHR] * P[P_LF] / lvex if l_on else 0.0
        t_stop = t_end
        if b_on:
            t_stop = min(t_stop, t + S[PROP_B] / mdot_b)
        if l_on:
            t_stop = min(t_stop, t + S[PROP_L] / mdot_l)
        if gf != GF_NONE:
            t_stop = min(t_stop, t + S[PROP_G] / mdot_g)
        lmode = S[L_MODE]
        if lmode == L_ARMED:
            t_stop = min(t_stop, S[L_TRIG] + P[P_EDELAY])
        elif lmode == L_BURN:
            t_stop = min(t_stop, S[L_TRIG] + P[P_EDELAY] + P[P_EDUR])
        if gmode == G_WAIT or gmode == G_TURN:
            t_stop = min(t_stop, _wake(S, P))
        x[X_BON] = 1.0 if b_on else 0.0
        x[X_BFF], x[X_BFR], x[X_BFD] = ff, fr, fd
        x[X_BM0] = P[P_DRY] + S[PROP_B]
        x[X_BMD] = mdot_b if b_on else 0.0
        x[X_LON] = 1.0 if l_on else 0.0
        x[X_LF] = S[L_DIR] * P[P_ETHR] * P[P_LF]
        x[X_LM0] = P[P_DRY_L] + S[PROP_L]
        x[X_LMD] = mdot_l
        x[X_GMODE] = gf
        x[X_GF] = gforce
        x[X_GM0] = P[P_DRY] + S[PROP_G]
        x[X_GMD] = mdot_g if gf != GF_NONE else 0.0
        scan = gmode == G_ZERO or gmode == G_BURN or gmode == G_COAST
        ev = _arc(S, P, WS, t_stop, scan, lmode == L_WATCH)
        el = S[T] - t
        if b_on:
            S[PROP_B] = max(0.0, S[PROP_B] - mdot_b * el)
        if l_on:
            S[PROP_L] = max(0.0, S[PROP_L] - mdot_l * el)
        if gf != GF_NONE:
            S[PROP_G] = max(0.0, S[PROP_G] - mdot_g * el)
        if ev == EV_LADY:
            S[DONE] = DONE_LADY
            return
        if ev == EV_BANDIT:
            S[DONE] = DONE_BANDIT
            return
        now = S[T]
        if ev == EV_WATCH:
            S[L_MODE] = L_ARMED
            S[L_TRIG] = now
        elif lmode == L_ARMED and now >= S[L_TRIG] + P[P_EDELAY] - 1e-9:
            S[L_MODE] = L_BURN
        elif lmode == L_BURN and now >= S[L_TRIG] + P[P_EDELAY] + P[P_EDUR] - 1e-9:
            S[L_MODE] = L_SPENT
            if P[P_GUARD] == GUARD_HEURISTIC:  # only now does KSPDG start the LG1 Guard loop
                S[G_MODE] = G_WAIT
                S[G_START] = now
        if _on_tick(now, t0, tick) and S[G_MODE] != G_OFF and S[G_MODE] != G_EXT:
            _guard_tick(S, P)


@njit(inline="always")
def bandit_throttle(S: NDArray, P: NDArray, cmd: NDArray) -> tuple[float, float, float]:
    """The action's vector as Bandit body-frame throttle (converted at the step start, clipped)."""
    x, y, z = cmd[0], cmd[1], cmd[2]
    ref = int(cmd[4])
    if ref != 0:
        if ref == 2:
            n = ntw_scalar(S[RB], S[RB + 1], S[RB + 2], S[VB], S[VB + 1], S[VB + 2])
            x, y, z = (
                x * n[0] + y * n[3] + z * n[6],
                x * n[1] + y * n[4] + z * n[7],
                x * n[2] + y * n[5] + z * n[8],
            )
        a = bandit_axes(S[RB], S[RB + 1], S[RB + 2], S[VB], S[VB + 1], S[VB + 2],
                        S[RL] - S[RB], S[RL + 1] - S[RB + 1], S[RL + 2] - S[RB + 2], P[P_COSG], P[P_SING])
        x, y, z = (
            a[0] * x + a[1] * y + a[2] * z,
            a[3] * x + a[4] * y + a[5] * z,
            a[6] * x + a[7] * y + a[8] * z,
        )
    if int(cmd[5]) == 1:  # newtons: divide by the max thrust of the axis direction used
        x = x / (P[P_FF] if x >= 0.0 else P[P_FB])
        y = y / (P[P_FR] if y >= 0.0 else P[P_FL])
        z = z / (P[P_FD] if z >= 0.0 else P[P_FU])
    return min(1.0, max(-1.0, x)), min(1.0, max(-1.0, y)), min(1.0, max(-1.0, z))


@njit(inline="always")
def _sample(S: NDArray) -> None:
    """KSPDG's get_info: update the sampled minima from the state now."""
    d_lb = _dist(S, RB, RL)
    d_bg = _dist(S, RG, RB)
    if d_lb < S[S_LB]:
        S[S_LB] = d_lb
        S[S_LBT] = S[T]
    if d_bg < S[S_BG]:
        S[S_BG] = d_bg
    ux, uy, uz = S[VB] - S[VL], S[VB + 1] - S[VL + 1], S[VB + 2] - S[VL + 2]
    ds = d_lb * math.sqrt(ux * ux + uy * uy + uz * uz)
    if ds < S[S_DS]:
        S[S_DS] = ds


@njit(inline="always")
def write_outputs(S: NDArray, P: NDArray, obs: NDArray, info: NDArray) -> None:
    """The 21-float observation and the INFO_KEYS metrics from a state row."""
    obs[0] = S[T]
    obs[1] = P[P_DRY] + S[PROP_B]
    obs[2] = S[PROP_B] / P[P_KG_UNIT]
    for i in range(NY):
        obs[3 + i] = S[1 + i]
    info[0] = S[S_LB]
    info[1] = S[S_LBT]
    info[2] = S[S_BG]
    info[3] = S[S_DS]
    info[4] = S[PROP0_B] - S[PROP_B]
    info[5] = S[PROP0_L] - S[PROP_L]
    info[6] = S[PROP0_G] - S[PROP_G]
    info[7] = S[S_LB] * S[S_LB] + SCORE_BG_SCALE / (S[S_BG] + SCORE_BG_OFFSET)
    info[8] = S[C_LB]
    info[9] = S[C_LBT]
    info[10] = S[C_BG]
    info[11] = S[C_BGT]
    info[12] = S[C_LB] * S[C_LB] + SCORE_BG_SCALE / (S[C_BG] + SCORE_BG_OFFSET)


@njit(inline="always")
def _axis_force(t: float, f_pos: float, f_neg: float) -> float:
    return t * (f_pos if t >= 0.0 else f_neg)


@njit(inline="always")
def _step(S: NDArray, P: NDArray, cmd: NDArray, obs: NDArray, info: NDArray, WS: NDArray) -> None:
    if S[DONE] == 0.0:
        if cmd[3] > 0.0:
            tf, tr, td = bandit_throttle(S, P, cmd)
            ff = _axis_force(tf, P[P_FF], P[P_FB])
            fr = _axis_force(tr, P[P_FR], P[P_FL])
            fd = _axis_force(td, P[P_FD], P[P_FU])
            mdot = (abs(ff) + abs(fr) + abs(fd)) / P[P_VEX]
            timeout = P[P_TIMEOUT]
            t_end = S[T] + cmd[3]
            if t_end >= timeout - 1e-9:
                t_end = timeout
            _advance(S, P, WS, ff, fr, fd, mdot, t_end)
            if S[DONE] == 0.0 and S[T] >= timeout - 1e-9:
                S[DONE] = DONE_TIMEOUT
        if cmd.shape[0] <= CMD_SAMPLE or cmd[CMD_SAMPLE] != 0.0 or S[DONE] != 0.0:
            _sample(S)  # KSPDG's get_info at the end of the agent's step (cut short if it ended)
    write_outputs(S, P, obs, info)


@njit
def step_rows(S: NDArray, P: NDArray, cmd: NDArray, live: NDArray, obs: NDArray, info: NDArray) -> None:
    """Apply the (validated) command cmd[i] to every state row S[i] with live[i], in place, and
    write every row's observation and info (INFO_KEYS order). Single and batched envs share it."""
    WS = new_workspace()
    for i in range(S.shape[0]):
        if live[i]:
            _step(S[i], P, cmd[i], obs[i], info[i], WS)
        else:
            write_outputs(S[i], P, obs[i], info[i])


@njit
def to_body_rows(S: NDArray, P: NDArray, cmd: NDArray, live: NDArray) -> None:
    """Rewrite each live row's command as the Bandit body-frame throttle it means now (ref_frame 0,
    vec_type 0), so that a step cut into pieces holds the throttle converted at its start."""
    for i in range(S.shape[0]):
        if live[i]:
            tf, tr, td = bandit_throttle(S[i], P, cmd[i])
            cmd[i, 0], cmd[i, 1], cmd[i, 2], cmd[i, 4], cmd[i, 5] = tf, tr, td, 0.0, 0.0


@njit
def reset_row(S: NDArray, P: NDArray, y: NDArray, prop: NDArray, t0: float, lady_dir: float,
              obs: NDArray, info: NDArray) -> None:
    """Initialise a state row from the 18 numbers [Bandit, Lady, Guard] at mission time t0, the
    three propellants [kg] and the LG2 Lady's burn direction (+1 normal, -1 anti-normal)."""
    for i in range(NSTATE):
        S[i] = 0.0
    for i in range(NY):
        S[1 + i] = y[i]
    S[T] = t0
    S[T0] = t0
    S[PROP_B], S[PROP_L], S[PROP_G] = prop[0], prop[1], prop[2]
    S[PROP0_B], S[PROP0_L], S[PROP0_G] = prop[0], prop[1], prop[2]
    S[H_PREV] = P[P_HMAX]
    S[S_LB] = S[S_BG] = S[S_DS] = np.inf
    S[C_LB] = _dist(S, RB, RL)
    S[C_BG] = _dist(S, RG, RB)
    S[C_LBT] = S[C_BGT] = t0
    S[L_DIR] = lady_dir
    guard = P[P_GUARD]
    if guard == GUARD_EXTERNAL:
        S[G_MODE] = G_EXT
    elif guard == GUARD_HEURISTIC and P[P_LADY] != LADY_EVASIVE:
        S[G_MODE] = G_WAIT
        S[G_START] = t0
    if P[P_LADY] == LADY_EVASIVE:
        S[L_MODE] = L_WATCH
        if _watch_hit(S, P):  # KSPDG checks at once, then every 0.1 s
            S[L_MODE] = L_ARMED
            S[L_TRIG] = t0
    if P[P_CAP_L] > 0.0 and S[C_LB] < P[P_CAP_L]:
        S[DONE] = DONE_LADY
    elif P[P_CAP_B] > 0.0 and S[C_BG] < P[P_CAP_B]:
        S[DONE] = DONE_BANDIT
    _sample(S)
    write_outputs(S, P, obs, info)
