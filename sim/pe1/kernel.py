"""The array core shared by the single and the batched environment.

One episode's complete state is a float64 row (layout below). :func:`step_rows` advances rows by
one KSPDG action each; the single env calls it with a one-row batch and the batched env with
slices of many rows, so the two run the very same compiled code and agree bit for bit.
Everything here is scalar loops compiled by numba (cached on disk after the first run).

How a step is simulated
-----------------------
The action's throttle is converted once, at the start of the step, into the pursuer's body frame
(as KSPDG does) and then held. The step is cut into *arcs* at every instant where the forces change
by schedule: the end of the step, a vessel running dry, the end of an E2 burst. Inside an arc:

* If nobody thrusts, both vessels coast on exact Kepler orbits (``sim.kepler``).
* Otherwise the joint 12-dimensional state is integrated with the adaptive Dormand-Prince 5(4)
  method (absolute tolerances 1e-6 m and 1e-9 m/s per step); the pursuer's thrust direction is
  re-evaluated at every stage since SAS keeps its nose on the evader. A vessel that coasts during
  such an arc has its end state replaced by the exact Kepler solution.

Over every integration or coast step the relative position is a quintic Hermite polynomial in
time (position, velocity and acceleration at both ends; error ~1e-8 m over a 10 s coast). On it the
simulator finds, between step boundaries too, (a) local minima of the distance, refined with an
exact re-evaluation, which feed the closest-approach metric, and (b) the instants the distance
crosses the capture distance, E3's evade distance or E2's control range. At such a crossing the
step is cut, the state re-evaluated exactly there, and the episode ends or the evader switches
(E3 then holds its new mode for one 0.02 s physics tick before it may switch back).

Two closest approaches are kept: the continuous minimum above, and KSPDG's, which looks at the
distance only at reset and at the end of each step (:func:`sample_metrics`, KSPDG's ``get_info``).

E2's random bursts are drawn in Python from the episode's numpy Generator into a per-row buffer
(:func:`ensure_e2_coverage`) before each step, so the compiled code never touches randomness.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from sim import constants as C
from sim._jit import njit
from sim.pe1.evaders import E2, E3, E4, SEGMENT_FIELDS, draw_e2_segments, evader_flow, evader_force
from sim.frames import DEFAULT_ROLL_DEG, axes_scalar, ntw_scalar, roll_pair
from sim.integrator import (
    A21, A31, A32, A41, A42, A43, A51, A52, A53, A54, A61, A62, A63, A64, A65,
    B1, B3, B4, B5, B6, C2, C3, C4, C5, E1_, E3_, E4_, E5_, E6_, E7_,
    W_C, W_COLS, W_K, W_R, W_X, W_Y0, W_Y1, W_YE, W_YT, crossing, dist2, hermite, minimum, new_workspace, radial, root,
)
from sim.kepler import kepler_scalar

# ---- state row layout ---------------------------------------------------------------------------
T = 0  # mission elapsed time [s]
RP = 1  # pursuer position [1:4], velocity [4:7]; evader position [7:10], velocity [10:13]
VP = 4
RE = 7
VE = 10
PROP_P = 13  # pursuer propellant [kg]
PROP_E = 14  # evader propellant [kg]
CA_D = 15  # closest approach so far: distance [m], time [s], relative speed [m/s], pursuer fuel [kg]
CA_T = 16
CA_V = 17
CA_F = 18
DONE = 19  # 0 running, 1 captured, 2 timed out
E3_ON = 20  # E3 currently evading
E2_ACTIVE = 21  # E2 burst running (1) or waiting for the pursuer to come in range (0)
E2_REM = 22  # time left in the current burst [s]
E2_TF = 23  # current burst throttle: forward, right, up
E2_TR = 24
E2_TU = 25
E2_PTR = 26  # next unread row of the burst buffer
E2_N = 27  # rows filled in the burst buffer
E2_COVER = 28  # seconds of bursts drawn but not started
H_PREV = 29  # last step size proposed by the integrator [s]
PROP0_P = 30  # propellant at reset [kg], for fuel usage
PROP0_E = 31
E3_HOLD = 32  # E3 may not switch again before this mission time (one KSP physics tick after a switch)
SA_D = 33  # closest approach as KSPDG samples it (at reset and at the end of every step): distance,
SA_T = 34  # time, relative speed, pursuer fuel
SA_V = 35
SA_F = 36
NSTATE = 37

# ---- parameter vector layout --------------------------------------------------------------------
P_MU = 0
P_CAPTURE = 1  # <= 0 disables capture
P_TIMEOUT = 2
P_EVADE = 3
P_RANGE = 4
P_ETHR = 5  # E3 / E4 throttle
P_POLICY = 6
P_DRY = 7
P_FF = 8  # max thrust forward, reverse, right, left, down, up [N]
P_FB = 9
P_FR = 10
P_FL = 11
P_FD = 12
P_FU = 13
P_VEX = 14  # exhaust velocity g0 * Isp [m/s]
P_ATOL_R = 15
P_ATOL_V = 16
P_HMAX = 17
P_KG_UNIT = 18
P_DWELL = 19  # E3's shortest time between switches [s]
P_COSG = 20  # body-frame roll g of every vessel with body-frame thrust (sim.frames): cos g, sin g
P_SING = 21
NPARAM = 22

# ---- command vector: burn_vec x, y, z, duration, ref_frame, vec_type -----------------------------
NCMD = 6
# ---- info vector ---------------------------------------------------------------------------------
# KSPDG's keys carry KSPDG's figures: the closest approach sampled when its get_info runs (once at
# reset and at the end of every step). The minimum over the continuous trajectory (between step
# boundaries too) has the same names with "_continuous" after "closest_approach".
INFO_KEYS = (
    "closest_approach",
    "closest_approach_time",
    "closest_approach_speed",
    "closest_approach_pursuer_fuel_usage",
    "pursuer_fuel_usage",
    "evader_fuel_usage",
    "weighted_score",
    "closest_approach_continuous",
    "closest_approach_continuous_time",
    "closest_approach_continuous_speed",
    "closest_approach_continuous_pursuer_fuel_usage",
    "weighted_score_continuous",
)
NINFO = 12
NOBS = 15

EV_NONE = 0
EV_CAPTURE = 1
EV_E3 = 2
EV_E2 = 3

# ---- arc context ---------------------------------------------------------------------------------
X_FF = 0  # pursuer body-axis forces [N]: forward, right, down
X_FR = 1
X_FD = 2
X_MP0 = 3  # pursuer mass at the arc start [kg]
X_MDP = 4  # its mass flow [kg/s]
X_PON = 5
X_EON = 6
X_POL = 7
X_ETF = 8
X_ETR = 9
X_ETU = 10
X_ETHR = 11
X_ME0 = 12
X_MDE = 13
NCTX = 14

def make_params(
    policy: int,
    *,
    capture_dist: float | None = C.CAPTURE_DIST,
    episode_timeout: float = C.EPISODE_TIMEOUT,
    evade_dist: float = C.EVADE_DIST,
    control_range: float = C.CONTROL_RANGE,
    evader_throttle: float = 0.0,
    atol_pos: float = 1e-6,
    atol_vel: float = 1e-9,
    max_step: float = C.MAX_STEP_DURATION,
    evader_dwell: float = C.PHYSICS_TICK,
    roll_deg: float = DEFAULT_ROLL_DEG,
) -> NDArray[np.float64]:
    """The parameter vector of an episode (vehicle, scenario options, roll, integrator tolerances)."""
    p = np.zeros(NPARAM)
    p[P_MU] = C.MU_KERBIN
    p[P_CAPTURE] = -1.0 if capture_dist is None else capture_dist
    p[P_TIMEOUT] = episode_timeout
    p[P_EVADE] = evade_dist
    p[P_RANGE] = control_range
    p[P_ETHR] = evader_throttle
    p[P_POLICY] = policy
    p[P_DRY] = C.DRY_MASS
    p[P_FF], p[P_FB] = C.THRUST_FORWARD, C.THRUST_REVERSE
    p[P_FR], p[P_FL] = C.THRUST_RIGHT, C.THRUST_LEFT
    p[P_FD], p[P_FU] = C.THRUST_DOWN, C.THRUST_UP
    p[P_VEX] = C.EXHAUST_VELOCITY
    p[P_ATOL_R] = atol_pos
    p[P_ATOL_V] = atol_vel
    p[P_HMAX] = max_step
    p[P_KG_UNIT] = C.KG_PER_UNIT
    p[P_DWELL] = evader_dwell
    p[P_COSG], p[P_SING] = roll_pair(roll_deg)
    return p


# ---------------------------------------------------------------------------------------------
# Equations of motion and one Dormand-Prince step
# ---------------------------------------------------------------------------------------------


@njit(inline="always")
def _rhs(tau: float, WS: NDArray, src: int, dst: int, P: NDArray) -> None:
    """d/dt of [r_p, v_p, r_e, v_e] (row ``src``) into row ``dst`` at arc-local time ``tau``:
    gravity plus RCS thrust / mass."""
    mu = P[P_MU]
    rpx, rpy, rpz = WS[src, 0], WS[src, 1], WS[src, 2]
    vpx, vpy, vpz = WS[src, 3], WS[src, 4], WS[src, 5]
    rex, rey, rez = WS[src, 6], WS[src, 7], WS[src, 8]
    vex, vey, vez = WS[src, 9], WS[src, 10], WS[src, 11]
    r2 = rpx * rpx + rpy * rpy + rpz * rpz
    k = -mu / (r2 * math.sqrt(r2))
    apx, apy, apz = k * rpx, k * rpy, k * rpz
    r2 = rex * rex + rey * rey + rez * rez
    k = -mu / (r2 * math.sqrt(r2))
    aex, aey, aez = k * rex, k * rey, k * rez
    if WS[W_X, X_PON] != 0.0:
        im = 1.0 / (WS[W_X, X_MP0] - WS[W_X, X_MDP] * tau)
        ff, fr, fd = WS[W_X, X_FF] * im, WS[W_X, X_FR] * im, WS[W_X, X_FD] * im
        dx, dy, dz = rex - rpx, rey - rpy, rez - rpz
        d2 = dx * dx + dy * dy + dz * dz
        if fr == 0.0 and fd == 0.0 and d2 > 1e-12:
            # nose-only thrust (the common case): just the unit line of sight, no roll needed
            k = ff / math.sqrt(d2)
            apx += k * dx
            apy += k * dy
            apz += k * dz
        else:
            a = axes_scalar(rpx, rpy, rpz, vpx, vpy, vpz, dx, dy, dz, P[P_COSG], P[P_SING])
            apx += ff * a[0] + fr * a[3] + fd * a[6]
            apy += ff * a[1] + fr * a[4] + fd * a[7]
            apz += ff * a[2] + fr * a[5] + fd * a[8]
    if WS[W_X, X_EON] != 0.0:
        f = evader_force(
            int(WS[W_X, X_POL]), rex, rey, rez, vex, vey, vez,
            WS[W_X, X_ETF], WS[W_X, X_ETR], WS[W_X, X_ETU], WS[W_X, X_ETHR],
            P[P_FF], P[P_FB], P[P_FR], P[P_FL], P[P_FU], P[P_FD], P[P_COSG], P[P_SING],
        )
        im = 1.0 / (WS[W_X, X_ME0] - WS[W_X, X_MDE] * tau)
        aex += f[0] * im
        aey += f[1] * im
        aez += f[2] * im
    WS[dst, 0], WS[dst, 1], WS[dst, 2] = vpx, vpy, vpz
    WS[dst, 3], WS[dst, 4], WS[dst, 5] = apx, apy, apz
    WS[dst, 6], WS[dst, 7], WS[dst, 8] = vex, vey, vez
    WS[dst, 9], WS[dst, 10], WS[dst, 11] = aex, aey, aez


@njit
def _dopri(WS: NDArray, P: NDArray, tau: float, h: float, dst: int) -> float:
    """One Dormand-Prince 5(4) step of size h from row Y0 into row ``dst``; returns the scaled
    error (<= 1 accepted). Afterwards K0 holds f(y0) and K6 f(y1) (end accelerations)."""
    y0, yt = W_Y0, W_YT
    _rhs(tau, WS, y0, 0, P)
    for i in range(12):
        WS[yt, i] = WS[y0, i] + h * A21 * WS[0, i]
    _rhs(tau + C2 * h, WS, yt, 1, P)
    for i in range(12):
        WS[yt, i] = WS[y0, i] + h * (A31 * WS[0, i] + A32 * WS[1, i])
    _rhs(tau + C3 * h, WS, yt, 2, P)
    for i in range(12):
        WS[yt, i] = WS[y0, i] + h * (A41 * WS[0, i] + A42 * WS[1, i] + A43 * WS[2, i])
    _rhs(tau + C4 * h, WS, yt, 3, P)
    for i in range(12):
        WS[yt, i] = WS[y0, i] + h * (A51 * WS[0, i] + A52 * WS[1, i] + A53 * WS[2, i] + A54 * WS[3, i])
    _rhs(tau + C5 * h, WS, yt, 4, P)
    for i in range(12):
        WS[yt, i] = WS[y0, i] + h * (
            A61 * WS[0, i] + A62 * WS[1, i] + A63 * WS[2, i] + A64 * WS[3, i] + A65 * WS[4, i]
        )
    _rhs(tau + h, WS, yt, 5, P)
    for i in range(12):
        WS[dst, i] = WS[y0, i] + h * (B1 * WS[0, i] + B3 * WS[2, i] + B4 * WS[3, i] + B5 * WS[4, i] + B6 * WS[5, i])
    _rhs(tau + h, WS, dst, 6, P)
    err = 0.0
    ar, av = P[P_ATOL_R], P[P_ATOL_V]
    for i in range(12):
        e = h * (
            E1_ * WS[0, i] + E3_ * WS[2, i] + E4_ * WS[3, i] + E5_ * WS[4, i] + E6_ * WS[5, i] + E7_ * WS[6, i]
        )
        # positions are components 0-2 and 6-8, velocities 3-5 and 9-11
        e = abs(e) / (ar if (i % 6) < 3 else av)
        if e > err:
            err = e
    return err


@njit(inline="always")
def _kepler_row(WS: NDArray, src: int, dst: int, off: int, h: float, mu: float) -> None:
    s = kepler_scalar(WS[src, off], WS[src, off + 1], WS[src, off + 2], WS[src, off + 3], WS[src, off + 4],
                      WS[src, off + 5], h, mu)
    for i in range(6):
        WS[dst, off + i] = s[i]


@njit(inline="always")
def _gravity(WS: NDArray, row: int, off: int, mu: float) -> tuple[float, float, float]:
    x, y, z = WS[row, off], WS[row, off + 1], WS[row, off + 2]
    r2 = x * x + y * y + z * z
    k = -mu / (r2 * math.sqrt(r2))
    return k * x, k * y, k * z


@njit
def _exact(WS: NDArray, P: NDArray, tau: float, h: float, coast: bool, dst: int) -> None:
    """State ``h`` after row Y0 into row ``dst`` (a cut inside the current step): Kepler when
    coasting, else one Dormand-Prince step (with the coasting vessel on its exact Kepler arc)."""
    if h <= 0.0:
        for i in range(12):
            WS[dst, i] = WS[W_Y0, i]
        return
    mu = P[P_MU]
    if coast:
        _kepler_row(WS, W_Y0, dst, 0, h, mu)
        _kepler_row(WS, W_Y0, dst, 6, h, mu)
        return
    _dopri(WS, P, tau, h, dst)
    if WS[W_X, X_PON] == 0.0:
        _kepler_row(WS, W_Y0, dst, 0, h, mu)
    if WS[W_X, X_EON] == 0.0:
        _kepler_row(WS, W_Y0, dst, 6, h, mu)


# ---------------------------------------------------------------------------------------------


# ---------------------------------------------------------------------------------------------
# Arcs, events, steps
# ---------------------------------------------------------------------------------------------


@njit(inline="always")
def _record(S: NDArray, WS: NDArray, row: int, t: float, fuel: float) -> None:
    """Update the closest approach with the state in ``row`` at time t if it is closer."""
    dx, dy, dz = WS[row, 6] - WS[row, 0], WS[row, 7] - WS[row, 1], WS[row, 8] - WS[row, 2]
    d = math.sqrt(dx * dx + dy * dy + dz * dz)
    if d < S[CA_D]:
        ux, uy, uz = WS[row, 9] - WS[row, 3], WS[row, 10] - WS[row, 4], WS[row, 11] - WS[row, 5]
        S[CA_D] = d
        S[CA_T] = t
        S[CA_V] = math.sqrt(ux * ux + uy * uy + uz * uz)
        S[CA_F] = fuel


@njit
def _arc(S: NDArray, P: NDArray, WS: NDArray, t_stop: float, w_cap: float, w_e3: float, e3_in: bool,
         w_e2: float) -> int:
    """Advance S to ``t_stop`` with the forces in the context row fixed, stopping early at the
    first distance event. ``w_*`` are the watched squared distances (negative: not watched).
    Returns the event code."""
    mu = P[P_MU]
    coast = WS[W_X, X_PON] == 0.0 and WS[W_X, X_EON] == 0.0
    y0, y1 = W_Y0, W_Y1
    for i in range(12):
        WS[y0, i] = S[1 + i]
    tau = 0.0
    t = S[T]
    prop0 = S[PROP_P]
    mdot = WS[W_X, X_MDP]
    hmax = P[P_HMAX]
    while True:
        rem = t_stop - t
        if rem <= 0.0:
            return EV_NONE
        if coast:
            h = rem
            _kepler_row(WS, y0, y1, 0, h, mu)
            _kepler_row(WS, y0, y1, 6, h, mu)
            g = _gravity(WS, y0, 0, mu)
            ge = _gravity(WS, y0, 6, mu)
            for k in range(3):
                WS[W_R, 6 + k] = ge[k] - g[k]
            g = _gravity(WS, y1, 0, mu)
            ge = _gravity(WS, y1, 6, mu)
            for k in range(3):
                WS[W_R, 15 + k] = ge[k] - g[k]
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
            if WS[W_X, X_PON] == 0.0:
                _kepler_row(WS, y0, y1, 0, h, mu)
            if WS[W_X, X_EON] == 0.0:
                _kepler_row(WS, y0, y1, 6, h, mu)
            for k in range(3):
                WS[W_R, 6 + k] = WS[0, 9 + k] - WS[0, 3 + k]
                WS[W_R, 15 + k] = WS[6, 9 + k] - WS[6, 3 + k]
        d0sq = d1sq = s0 = s1 = 0.0
        for k in range(3):
            p0 = WS[y0, 6 + k] - WS[y0, k]
            v0 = WS[y0, 9 + k] - WS[y0, 3 + k]
            p1 = WS[y1, 6 + k] - WS[y1, k]
            v1 = WS[y1, 9 + k] - WS[y1, 3 + k]
            WS[W_R, k], WS[W_R, 3 + k], WS[W_R, 9 + k], WS[W_R, 12 + k] = p0, v0, p1, v1
            d0sq += p0 * p0
            d1sq += p1 * p1
            s0 += p0 * v0
            s1 += p1 * v1
        hermite(WS, h)
        tmin, dminsq = minimum(WS, h, d0sq, d1sq, s0, s1)
        # earliest watched crossing
        ev = EV_NONE
        tev = h + 1.0
        if w_cap > 0.0:
            tc = crossing(WS, h, d0sq, d1sq, tmin, dminsq, w_cap, True)
            if tc >= 0.0 and tc < tev:
                ev, tev = EV_CAPTURE, tc
        if w_e3 > 0.0:
            tc = crossing(WS, h, d0sq, d1sq, tmin, dminsq, w_e3, not e3_in)
            if tc >= 0.0 and tc < tev:
                ev, tev = EV_E3, tc
        if w_e2 > 0.0:
            tc = crossing(WS, h, d0sq, d1sq, tmin, dminsq, w_e2, True)
            if tc >= 0.0 and tc < tev:
                ev, tev = EV_E2, tc
        tcut = tev if ev != EV_NONE else h
        # an interior minimum before the cut that beats the record: re-evaluate it exactly
        if tmin > 0.0 and tmin < tcut and dminsq < S[CA_D] * S[CA_D]:
            _exact(WS, P, tau, tmin, coast, W_YE)
            _record(S, WS, W_YE, t + tmin, S[PROP0_P] - (prop0 - mdot * (tau + tmin)))
        if ev != EV_NONE:
            _exact(WS, P, tau, tev, coast, y1)
            t = t + tev
        else:
            t = t_stop if h == rem else t + h
        tau += tcut
        for i in range(12):
            S[1 + i] = WS[y1, i]
            WS[y0, i] = WS[y1, i]
        S[T] = t
        _record(S, WS, y1, t, S[PROP0_P] - (prop0 - mdot * tau))
        if ev != EV_NONE:
            return ev


@njit(inline="always")
def _dist(S: NDArray) -> float:
    dx, dy, dz = S[RE] - S[RP], S[RE + 1] - S[RP + 1], S[RE + 2] - S[RP + 2]
    return math.sqrt(dx * dx + dy * dy + dz * dz)


@njit(inline="always")
def _e2_start(S: NDArray, buf: NDArray) -> None:
    """Start the next E2 burst from the buffer (the Python side keeps the buffer topped up)."""
    k = int(S[E2_PTR])
    if k >= int(S[E2_N]):
        S[E2_ACTIVE] = 0.0
        return
    S[E2_ACTIVE] = 1.0
    S[E2_REM] = buf[k, 0]
    S[E2_TF] = buf[k, 2]
    S[E2_TR] = buf[k, 3]
    S[E2_TU] = buf[k, 4]
    S[E2_PTR] = k + 1
    S[E2_COVER] -= buf[k, 0]


@njit
def _advance(S: NDArray, P: NDArray, WS: NDArray, ff: float, fr: float, fd: float, mdot_cmd: float,
             t_end: float, buf: NDArray) -> None:
    """Run the world from S[T] to t_end holding the pursuer's body-frame forces (ff, fr, fd)."""
    pol = int(P[P_POLICY])
    vex = P[P_VEX]
    x = W_X
    for i in range(W_COLS):
        WS[x, i] = 0.0
    guard = 0
    while S[T] < t_end and S[DONE] == 0.0 and guard < 100_000:  # the guard is never reached
        guard += 1
        t0 = S[T]
        p_on = mdot_cmd > 0.0 and S[PROP_P] > 0.0
        e_on = False
        etf = etr = etu = 0.0
        mdot_e = 0.0
        if S[PROP_E] > 0.0:
            if pol == E2 and S[E2_ACTIVE] == 1.0:
                etf, etr, etu = S[E2_TF], S[E2_TR], S[E2_TU]
                mdot_e = evader_flow(pol, etf, etr, etu, 0.0, P[P_FF], P[P_FB], P[P_FR], P[P_FL], P[P_FU], P[P_FD], vex)
            elif (pol == E3 and S[E3_ON] == 1.0) or pol == E4:
                mdot_e = evader_flow(pol, 0.0, 0.0, 0.0, P[P_ETHR], P[P_FF], P[P_FB], P[P_FR], P[P_FL], P[P_FU], P[P_FD], vex)
            e_on = mdot_e > 0.0
        t_dry_p = t0 + S[PROP_P] / mdot_cmd if p_on else np.inf
        t_dry_e = t0 + S[PROP_E] / mdot_e if e_on else np.inf
        e2_run = pol == E2 and S[E2_ACTIVE] == 1.0
        t_burst = t0 + S[E2_REM] if e2_run else np.inf
        e3_hold = pol == E3 and S[E3_HOLD] > t0
        t_stop = min(t_end, t_dry_p, t_dry_e, t_burst, S[E3_HOLD] if e3_hold else np.inf)
        WS[x, X_FF], WS[x, X_FR], WS[x, X_FD] = ff, fr, fd
        WS[x, X_MP0] = P[P_DRY] + S[PROP_P]
        WS[x, X_MDP] = mdot_cmd if p_on else 0.0
        WS[x, X_PON] = 1.0 if p_on else 0.0
        WS[x, X_EON] = 1.0 if e_on else 0.0
        WS[x, X_POL] = pol
        WS[x, X_ETF], WS[x, X_ETR], WS[x, X_ETU] = etf, etr, etu
        WS[x, X_ETHR] = P[P_ETHR]
        WS[x, X_ME0] = P[P_DRY] + S[PROP_E]
        WS[x, X_MDE] = mdot_e
        w_cap = P[P_CAPTURE] * P[P_CAPTURE] if P[P_CAPTURE] > 0.0 else -1.0
        w_e3 = -1.0
        d3 = min(P[P_EVADE], P[P_RANGE])
        if pol == E3 and P[P_ETHR] > 0.0 and not e3_hold:
            w_e3 = d3 * d3
        w_e2 = -1.0
        if pol == E2 and S[E2_ACTIVE] == 0.0 and S[E2_PTR] < S[E2_N]:
            w_e2 = P[P_RANGE] * P[P_RANGE]
        ev = _arc(S, P, WS, t_stop, w_cap, w_e3, S[E3_ON] == 1.0, w_e2)
        t1 = S[T]
        el = t1 - t0
        if p_on:
            S[PROP_P] = 0.0 if t1 >= t_dry_p else max(0.0, S[PROP_P] - mdot_cmd * el)
        if e_on:
            S[PROP_E] = 0.0 if t1 >= t_dry_e else max(0.0, S[PROP_E] - mdot_e * el)
        if e2_run:
            if t1 >= t_burst:
                S[E2_REM] = 0.0
                if _dist(S) < P[P_RANGE]:
                    _e2_start(S, buf)
                else:
                    S[E2_ACTIVE] = 0.0
            else:
                S[E2_REM] = t_burst - t1
        if ev == EV_CAPTURE:
            S[DONE] = 1.0
        elif ev == EV_E3:
            S[E3_ON] = 1.0 - S[E3_ON]
            S[E3_HOLD] = t1 + P[P_DWELL]
        elif e3_hold and t1 >= S[E3_HOLD]:
            # the hold is over: switch now if the distance went to the other side meanwhile
            if (_dist(S) < d3) != (S[E3_ON] == 1.0):
                S[E3_ON] = 1.0 - S[E3_ON]
                S[E3_HOLD] = t1 + P[P_DWELL]
        elif ev == EV_E2:
            _e2_start(S, buf)


@njit(inline="always")
def _axis_throttle_force(t: float, f_pos: float, f_neg: float) -> float:
    return t * (f_pos if t >= 0.0 else f_neg)


@njit(inline="always")
def _score(d: float, v: float, f: float, t: float) -> float:
    """weighted_score (0.1 d)^2 + (0.5 v)^1.5 + (0.1 f)^1.25 + (0.01 t), powers via sqrt (cheaper than pow)."""
    d = 0.1 * d
    v = 0.5 * v
    f = 0.1 * max(f, 0.0)
    return d * d + v * math.sqrt(v) + f * math.sqrt(math.sqrt(f)) + 0.01 * t


@njit(inline="always")
def sample_metrics(S: NDArray) -> None:
    """KSPDG's get_info: record the current distance if it beats the sampled closest approach."""
    d = _dist(S)
    if d < S[SA_D]:
        S[SA_D] = d
        S[SA_T] = S[T]
        S[SA_V] = math.sqrt((S[VE] - S[VP]) ** 2 + (S[VE + 1] - S[VP + 1]) ** 2 + (S[VE + 2] - S[VP + 2]) ** 2)
        S[SA_F] = S[PROP0_P] - S[PROP_P]


@njit(inline="always")
def write_outputs(S: NDArray, P: NDArray, obs: NDArray, info: NDArray) -> None:
    """Fill the 15-float observation and the info metrics (INFO_KEYS order) from a state row."""
    obs[0] = S[T]
    obs[1] = P[P_DRY] + S[PROP_P]
    obs[2] = S[PROP_P] / P[P_KG_UNIT]
    for i in range(12):
        obs[3 + i] = S[1 + i]
    info[0] = S[SA_D]
    info[1] = S[SA_T]
    info[2] = S[SA_V]
    info[3] = S[SA_F]
    info[4] = S[PROP0_P] - S[PROP_P]
    info[5] = S[PROP0_E] - S[PROP_E]
    info[6] = _score(S[SA_D], S[SA_V], S[SA_F], S[SA_T])
    info[7] = S[CA_D]
    info[8] = S[CA_T]
    info[9] = S[CA_V]
    info[10] = S[CA_F]
    info[11] = _score(S[CA_D], S[CA_V], S[CA_F], S[CA_T])


@njit(inline="always")
def body_throttle(S: NDArray, P: NDArray, cmd: NDArray) -> tuple[float, float, float]:
    """The action's vector as pursuer body-frame throttle (converted at the step start, clipped)."""
    x, y, z = cmd[0], cmd[1], cmd[2]
    ref = int(cmd[4])
    if ref != 0:
        if ref == 2:
            n = ntw_scalar(S[RP], S[RP + 1], S[RP + 2], S[VP], S[VP + 1], S[VP + 2])
            x, y, z = (
                x * n[0] + y * n[3] + z * n[6],
                x * n[1] + y * n[4] + z * n[7],
                x * n[2] + y * n[5] + z * n[8],
            )
        a = axes_scalar(
            S[RP], S[RP + 1], S[RP + 2], S[VP], S[VP + 1], S[VP + 2],
            S[RE] - S[RP], S[RE + 1] - S[RP + 1], S[RE + 2] - S[RP + 2], P[P_COSG], P[P_SING],
        )
        x, y, z = (
            a[0] * x + a[1] * y + a[2] * z,
            a[3] * x + a[4] * y + a[5] * z,
            a[6] * x + a[7] * y + a[8] * z,
        )
    if int(cmd[5]) == 1:  # thrust in newtons: divide by the max thrust of the axis direction used
        x = x / (P[P_FF] if x >= 0.0 else P[P_FB])
        y = y / (P[P_FR] if y >= 0.0 else P[P_FL])
        z = z / (P[P_FD] if z >= 0.0 else P[P_FU])
    return min(1.0, max(-1.0, x)), min(1.0, max(-1.0, y)), min(1.0, max(-1.0, z))


@njit(inline="always")
def _step(S: NDArray, P: NDArray, cmd: NDArray, buf: NDArray, obs: NDArray, info: NDArray, WS: NDArray) -> None:
    if S[DONE] == 0.0 and cmd[3] > 0.0:
        tf, tr, td = body_throttle(S, P, cmd)
        ff = _axis_throttle_force(tf, P[P_FF], P[P_FB])
        fr = _axis_throttle_force(tr, P[P_FR], P[P_FL])
        fd = _axis_throttle_force(td, P[P_FD], P[P_FU])
        mdot = (abs(ff) + abs(fr) + abs(fd)) / P[P_VEX]
        timeout = P[P_TIMEOUT]
        t_end = S[T] + cmd[3]
        if t_end >= timeout - 1e-9:
            t_end = timeout
        _advance(S, P, WS, ff, fr, fd, mdot, t_end, buf)
        if S[DONE] == 0.0 and S[T] >= timeout - 1e-9:
            S[DONE] = 2.0
        sample_metrics(S)
    write_outputs(S, P, obs, info)


@njit
def step_rows(S: NDArray, P: NDArray, cmd: NDArray, buf: NDArray, live: NDArray, obs: NDArray, info: NDArray) -> None:
    """Apply the (validated) command cmd[i] to every state row S[i] with live[i], in place, and
    write every row's observation and info (INFO_KEYS order).

    The single env calls it with one row, the batched env with slices of rows on a few Python
    threads (compiled without the GIL). numba's own ``parallel=True`` was tried: on a loaded
    2-core machine its OpenMP barrier made a step ten times slower than one thread did.
    """
    WS = new_workspace()
    for i in range(S.shape[0]):
        if live[i]:
            _step(S[i], P, cmd[i], buf[i], obs[i], info[i], WS)
        else:
            write_outputs(S[i], P, obs[i], info[i])


def step_env(S: NDArray, P: NDArray, cmd: NDArray, buf: NDArray, obs: NDArray, info: NDArray) -> None:
    """One row's step (views of 1-row batches, so the single env runs the batched kernel)."""
    step_rows(S[None], P, cmd[None], buf[None], _LIVE1, obs[None], info[None])


_LIVE1 = np.ones(1, dtype=np.bool_)


@njit
def reset_env(S: NDArray, P: NDArray, y: NDArray, prop_p: float, prop_e: float, buf: NDArray, obs: NDArray, info: NDArray) -> None:
    """Initialise the state row S from the 12 numbers [r_p, v_p, r_e, v_e] and the propellants [kg]."""
    for i in range(NSTATE):
        S[i] = 0.0
    for i in range(12):
        S[1 + i] = y[i]
    S[PROP_P] = prop_p
    S[PROP_E] = prop_e
    S[PROP0_P] = prop_p
    S[PROP0_E] = prop_e
    S[H_PREV] = P[P_HMAX]
    S[CA_D] = np.inf
    S[CA_D] = _dist(S)
    S[CA_T] = 0.0
    S[CA_V] = math.sqrt((S[VE] - S[VP]) ** 2 + (S[VE + 1] - S[VP + 1]) ** 2 + (S[VE + 2] - S[VP + 2]) ** 2)
    S[CA_F] = 0.0
    S[SA_D] = np.inf
    sample_metrics(S)
    d = _dist(S)
    pol = int(P[P_POLICY])
    if P[P_CAPTURE] > 0.0 and d < P[P_CAPTURE]:
        S[DONE] = 1.0
    if pol == E3 and d < min(P[P_EVADE], P[P_RANGE]):
        S[E3_ON] = 1.0
        S[E3_HOLD] = P[P_DWELL]
    write_outputs(S, P, obs, info)


@njit
def start_e2_if_in_range(S: NDArray, P: NDArray, buf: NDArray) -> None:
    """At reset, E2 begins its loop at once when the pursuer is already inside the control range."""
    if int(P[P_POLICY]) == E2 and S[E2_ACTIVE] == 0.0 and _dist(S) < P[P_RANGE]:
        _e2_start(S, buf)


# ---------------------------------------------------------------------------------------------
# Python side: the E2 burst buffer
# ---------------------------------------------------------------------------------------------

E2_BUFFER_ROWS = 128
E2_CHUNK = 32


def new_e2_buffer(rows: int = E2_BUFFER_ROWS) -> NDArray[np.float64]:
    """An empty burst buffer (rows of duration, fired, throttle forward/right/up)."""
    return np.zeros((rows, SEGMENT_FIELDS))


def ensure_e2_coverage(S: NDArray, buf: NDArray, rng: np.random.Generator, seconds: float) -> NDArray:
    """Draw bursts until those not yet started cover ``seconds`` + 2 s (one more burst of margin).

    Returns the buffer, reallocated (larger) only if the unread bursts could not fit. Bursts are
    drawn in fixed blocks so the random stream is consumed the same way by every environment.
    """
    while S[E2_COVER] < seconds + 2.0:
        ptr, n = int(S[E2_PTR]), int(S[E2_N])
        if n + E2_CHUNK > buf.shape[0]:
            keep = n - ptr
            if keep + E2_CHUNK > buf.shape[0]:
                grown = np.zeros((2 * buf.shape[0] + E2_CHUNK, SEGMENT_FIELDS))
                grown[:keep] = buf[ptr:n]
                buf = grown
            else:
                buf[:keep] = buf[ptr:n].copy()
            S[E2_PTR], S[E2_N] = 0.0, float(keep)
            ptr, n = 0, keep
        new = draw_e2_segments(rng, E2_CHUNK)
        buf[n : n + E2_CHUNK] = new
        S[E2_N] = float(n + E2_CHUNK)
        S[E2_COVER] += float(new[:, 0].sum())
    return buf
