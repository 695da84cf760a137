"""Fidelity to real KSP: the simulator against a logged KSPDG run, interval by interval and end to end.

    python -m sim.fidelity                    # the committed PE1_E1_I3 keyboard run, the measured roll
    python -m sim.fidelity --roll-deg -90     # the same with another roll (-90: down = minus the orbit normal)

The log (``sim/data/``, see its README) holds KSPDG's observation at every agent step in which a
key was held, with the body-frame throttle of that step. Two facts of the log shape the method:

* **KSPDG's runner pipeline**: an action is flown in the step *after* the observation it answers,
  so the burn of a row's throttle starts about one step (0.54 s) after the row; the propellant
  record shows where each burn happened (0.2124 units per 0.5 s on a 4,000 N axis).
* **One-tick skews**: a logged state is sometimes one KSP physics tick (0.02 s) off the logged time,
  and a vessel's velocity sometimes one tick off its position. A tick moves a vessel 43 m along its
  orbit and changes its velocity by 0.126 m/s (gravity), against 0.30 m/s for a 0.5 s burn. So each
  interval's elapsed time is taken from the pursuer's own positions (the tick shift that best fits a
  coast; thrust moves the vessel < 0.2 m in an interval), and a velocity reading off by one tick is
  recognised by the size of the impulse (the correction that brings it closest to what the spent
  propellant bought), which does not depend on the roll under test.

The method is written for keyboard logs like the committed one (each step one axis at +-1, or none).
Per interval, the simulator starts from the logged state at the row, burns the logged throttle for
as long as the propellant drop says, coasts to the next row, and its velocity is compared with
KSP's. The replay starts from the first row and flies every burn open loop, and the relative
position is compared with KSP's at every row.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from sim import constants as C
from sim import frames
from sim.kepler import propagate
import sim

__all__ = ["TELEMETRY", "Telemetry", "IntervalResidual", "Replay", "load_telemetry", "interval_residuals",
           "replay", "summary", "main"]

TELEMETRY = Path(__file__).resolve().parent / "data" / "pe1_e1_i3_keyboard_20231016.csv"
TICK = C.PHYSICS_TICK  # 0.02 s
STEP = 0.54  # [s] one KSPDG step of a 0.5 s action in the log (0.5 s held + the kRPC round trip)
CONSECUTIVE = 0.6  # [s] two rows closer than this are consecutive steps
LATERAL_FLOW_UNITS = C.THRUST_RIGHT / C.EXHAUST_VELOCITY / C.KG_PER_UNIT  # 0.4249 units/s on a 4,000 N axis
MIN_BURN = 0.25  # [s] less than this in an interval is a tick or two of a neighbour's burn, not a burn
THRUST_TICK = C.THRUST_RIGHT / C.WET_MASS * TICK  # 0.012 m/s: one tick of a 4,000 N burn
#: Per-interval velocity tolerance [m/s]: what is left after the one-tick corrections is the burn's
#: quantisation to whole ticks at its start and end, one tick of thrust (12 mm/s), plus margin.
RESIDUAL_TOLERANCE = 0.015


@dataclass(frozen=True)
class Telemetry:
    """A logged KSPDG run: mission time, body-frame throttle and the 15-float observation per row."""

    time: NDArray[np.float64]
    throttle: NDArray[np.float64]
    obs: NDArray[np.float64]

    @property
    def propellant(self) -> NDArray[np.float64]:
        return self.obs[:, 2]


def load_telemetry(path: str | Path = TELEMETRY) -> Telemetry:
    """Read a keyboard-agent CSV (columns ``throttles`` then KSPDG's 15 observation fields)."""
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"telemetry file {p} not found; pass --csv PATH (the repository has "
                                f"sim/data/pe1_e1_i3_keyboard_20231016.csv)")
    thr, obs = [], []
    with open(p, newline="") as f:
        for row in csv.DictReader(f):
            thr.append(json.loads(row["throttles"]))
            obs.append([float(row[k]) for k in list(row)[1:]])
    o = np.array(obs, dtype=np.float64)
    if o.ndim != 2 or o.shape[1] != 15:
        raise ValueError(f"{p}: expected a throttles column and 15 observation columns")
    return Telemetry(time=o[:, 0].copy(), throttle=np.array(thr, dtype=np.float64), obs=o)


def _flow_units(throttle: NDArray) -> float:
    """Propellant flow [units/s] of a body-frame throttle."""
    f = abs(throttle[0]) * C.THRUST_FORWARD + (abs(throttle[1]) + abs(throttle[2])) * C.THRUST_RIGHT
    return f / C.EXHAUST_VELOCITY / C.KG_PER_UNIT


def _force(throttle: NDArray) -> float:
    """Thrust [N] of a body-frame throttle (the axes are perpendicular, so their forces add in quadrature)."""
    f = np.array([throttle[0] * (C.THRUST_FORWARD if throttle[0] >= 0 else C.THRUST_REVERSE),
                  throttle[1] * C.THRUST_RIGHT, throttle[2] * C.THRUST_DOWN])
    return float(np.linalg.norm(f))


def _gravity(r: NDArray) -> NDArray:
    return -C.MU_KERBIN * r / np.linalg.norm(r) ** 3


def _tick_shift(r0: NDArray, v0: NDArray, dt: float, r1: NDArray, span: int = 2) -> int:
    """The whole number of ticks to add to dt so that a coast from (r0, v0) lands closest to r1."""
    shifts = np.arange(-span, span + 1)
    r, _ = propagate(np.broadcast_to(r0, (len(shifts), 3)), np.broadcast_to(v0, (len(shifts), 3)), dt + TICK * shifts)
    return int(shifts[np.argmin(np.linalg.norm(r - r1, axis=1))])


def _env(tel: Telemetry, k: int, roll_deg: float):
    env = sim.make("pe1_e1_i3", roll_deg=roll_deg, capture_dist=None, episode_timeout=1e6,
                   pursuer_propellant=float(tel.propellant[k]))
    o, _ = env.reset(options={"pursuer_state": tel.obs[k, 3:9], "evader_state": tel.obs[k, 9:15]})
    return env, o


@dataclass(frozen=True)
class IntervalResidual:
    """One interval between consecutive rows. Velocities in m/s; ``used`` if one throttle was held."""

    index: int
    time: float
    dt: float  # elapsed time used: the logged difference plus ``shift_ticks`` ticks
    shift_ticks: int
    throttle: tuple[float, float, float] | None  # None: two different throttles may have burnt here
    burn_s: float  # burn time bought by the propellant drop
    impulse_ksp: float  # |KSP's velocity change minus a coast|, after the velocity-tick correction
    roll_ksp: float  # roll [deg] KSP's impulse implies (nan when not used)
    velocity_ticks: int  # the velocity-tick correction applied to KSP's reading (-1, 0, 1)
    residual: float  # |simulated - KSP| velocity at the next row, after that correction
    residual_raw: float  # the same without the correction
    used: bool
    note: str


def interval_residuals(tel: Telemetry, roll_deg: float = frames.DEFAULT_ROLL_DEG) -> list[IntervalResidual]:
    """Simulated against logged velocity change for every interval between rows (see the module doc)."""
    out = []
    for k in range(len(tel.time) - 1):
        r0, v0 = tel.obs[k, 3:6], tel.obs[k, 6:9]
        r1, v1 = tel.obs[k + 1, 3:6], tel.obs[k + 1, 6:9]
        shift = _tick_shift(r0, v0, tel.time[k + 1] - tel.time[k], r1)
        dt = tel.time[k + 1] - tel.time[k] + shift * TICK
        cands = {tuple(tel.throttle[k])}
        if k > 0 and tel.time[k] - tel.time[k - 1] < CONSECUTIVE:
            cands.add(tuple(tel.throttle[k - 1]))
        drop = float(tel.propellant[k] - tel.propellant[k + 1])
        thr = next(iter(cands)) if len(cands) == 1 else None
        burn = drop / _flow_units(np.array(thr)) if thr is not None and any(thr) else drop / LATERAL_FLOW_UNITS
        _, vc = propagate(r0, v0, dt)
        impulse = v1 - vc
        if thr is None:
            note = "two throttles"
        elif burn < MIN_BURN:
            note = "coast" if drop == 0.0 else "tail of a burn"
        else:
            note = ""
        used = not note
        # velocity read one tick off: the correction whose impulse best matches the propellant's
        expected = burn * _force(np.array(thr)) / float(tel.obs[k, 1]) if used else 0.0
        g = _gravity(r1) * TICK
        jv = min((-1, 0, 1), key=lambda j: abs(float(np.linalg.norm(impulse + j * g)) - expected)) if used else 0
        impulse = impulse + jv * g
        if used and abs(float(np.linalg.norm(impulse)) - expected) > 2 * THRUST_TICK:
            # KSP's velocity change and its propellant disagree by more than two ticks of thrust,
            # whatever the direction: a reading the log itself contradicts (independent of the roll)
            used, note = False, (f"log inconsistent: impulse {np.linalg.norm(impulse):.3f} m/s, "
                                 f"propellant bought {expected:.3f}")
        if used:
            env, _ = _env(tel, k, roll_deg)
            held = min(burn, dt)  # a burn can fill the whole interval (it began before the row)
            env.step([thr[0], thr[1], thr[2], held])
            o, *_ = env.step([0.0, 0.0, 0.0, dt - held])
            res_raw = float(np.linalg.norm(o[6:9] - v1))
            res = float(np.linalg.norm(o[6:9] - (v1 + jv * g)))
            roll = _roll_from_impulse(impulse, np.array(thr), r0, tel.obs[k, 9:12] - r0)
        else:
            res_raw = res = roll = float("nan")
        out.append(IntervalResidual(k, float(tel.time[k]), float(dt), shift, thr, float(burn),
                                    float(np.linalg.norm(impulse)), roll, jv, res, res_raw, used, note))
    return out


def _roll_from_impulse(impulse: NDArray, thr: NDArray, r: NDArray, los: NDArray) -> float:
    """The roll g [deg] that points a single-axis lateral body throttle along a measured impulse."""
    if thr[0] != 0.0 or (thr[1] != 0.0) == (thr[2] != 0.0):
        return float("nan")
    R, N = frames.roll_reference(r, los)
    i_r, i_n = float(impulse @ R), float(impulse @ N)
    if thr[2] != 0.0:  # down = cos g R + sin g N
        return math.degrees(math.atan2(i_n * thr[2], i_r * thr[2]))
    return math.degrees(math.atan2(-i_r * thr[1], i_n * thr[1]))  # right = -sin g R + cos g N


@dataclass(frozen=True)
class Replay:
    """Open-loop replay: relative-position error [m] against KSP at every row."""

    time: NDArray[np.float64]
    error: NDArray[np.float64]  # after matching each vessel's reading to its tick
    error_raw: NDArray[np.float64]  # without that matching
    burns: int

    @property
    def final(self) -> float:
        return float(self.error[-1])


def burn_schedule(tel: Telemetry) -> list[tuple[float, float, NDArray]]:
    """(start [s], duration [s], throttle) of every burn in the log, from the propellant record and
    the runner's one-step pipeline (a row's throttle burns in the step after the row)."""
    burns: list[tuple[float, float, NDArray]] = []
    for k in range(len(tel.time) - 1):
        drop = float(tel.propellant[k] - tel.propellant[k + 1])
        if drop <= 0.0:
            continue
        consecutive = k > 0 and tel.time[k] - tel.time[k - 1] < CONSECUTIVE
        seconds = drop / LATERAL_FLOW_UNITS  # every throttle in this log is one lateral axis at +-1
        if seconds < MIN_BURN and burns:  # a burn running over the row: lengthen the previous one
            s, d, thr = burns[-1]
            burns[-1] = (s, d + seconds, thr)
            continue
        count = max(1, int(round(seconds / 0.5)))
        starts = ([tel.time[k]] if consecutive else []) + [tel.time[k] + STEP]
        thrs = ([tel.throttle[k - 1]] if consecutive else []) + [tel.throttle[k]]
        if count == 1:
            starts, thrs = starts[:1], thrs[:1]
        for s, thr in zip(starts[:count], thrs[:count]):
            burns.append((float(s), seconds / count, thr))
    # a burn measured a tick longer than its step would overlap the next one: end it there
    return [(s, min(d, burns[i + 1][0] - s) if i + 1 < len(burns) else d, thr) for i, (s, d, thr) in enumerate(burns)]


def replay(tel: Telemetry, roll_deg: float = frames.DEFAULT_ROLL_DEG) -> Replay:
    """Fly the whole log open loop from its first row and compare with KSP at every row."""
    env, o = _env(tel, 0, roll_deg)
    t0 = float(tel.time[0])
    burns = burn_schedule(tel)
    events: list[tuple[float, NDArray]] = []  # (time, throttle from then on)
    for s, d, thr in burns:
        events.append((s, thr))
        events.append((s + d, np.zeros(3)))
    events.sort(key=lambda e: e[0])
    err, raw = [], []
    thr_now = np.zeros(3)
    ei = 0
    now = t0
    for k in range(len(tel.time)):
        target = float(tel.time[k])
        while now < target - 1e-12:
            nxt = events[ei][0] if ei < len(events) else math.inf
            stop = min(target, nxt)
            if stop > now:
                o, *_ = env.step([*thr_now, stop - now])
                now = stop
            while ei < len(events) and events[ei][0] <= now + 1e-12:
                thr_now = events[ei][1]
                ei += 1
        err.append(_tick_matched_error(o, tel.obs[k]))
        raw.append(float(np.linalg.norm((o[9:12] - o[3:6]) - (tel.obs[k, 9:12] - tel.obs[k, 3:6]))))
    return Replay(tel.time.copy(), np.array(err), np.array(raw), len(burns))


def _tick_matched_error(sim_obs: NDArray, log_obs: NDArray, span: int = 2) -> float:
    """Relative-position error with each logged vessel read at the tick (within +-span) it matches."""
    shifts = TICK * np.arange(-span, span + 1)
    pos = []
    for p, v, logged in ((3, 6, log_obs[3:6]), (9, 12, log_obs[9:12])):
        r, _ = propagate(np.broadcast_to(sim_obs[p:p + 3], (len(shifts), 3)),
                         np.broadcast_to(sim_obs[v:v + 3], (len(shifts), 3)), shifts)
        pos.append(r[np.argmin(np.linalg.norm(r - logged, axis=1))])
    return float(np.linalg.norm((pos[1] - pos[0]) - (log_obs[9:12] - log_obs[3:6])))


def transported_roll(tel: Telemetry, roll_deg: float = frames.DEFAULT_ROLL_DEG) -> NDArray[np.float64]:
    """The roll [deg] against (R, N) at every row of a frame that starts at ``roll_deg`` on the first
    row and then follows the line of sight by the smallest rotation (KSP's SAS, which never re-rolls),
    instead of holding the angle as the simulator does."""
    los = tel.obs[:, 9:12] - tel.obs[:, 3:6]
    ax = frames.body_axes(tel.obs[0, 3:6], tel.obs[0, 6:9], tel.obs[0, 9:12], roll_deg)
    down = ax[2]
    out = [roll_deg]
    f0 = ax[0]
    for k in range(1, len(tel.time)):
        f1 = los[k] / np.linalg.norm(los[k])
        axis = np.cross(f0, f1)
        s, c = float(np.linalg.norm(axis)), float(f0 @ f1)
        if s > 0.0:
            k_ = axis / s
            a = math.atan2(s, c)
            down = down * math.cos(a) + np.cross(k_, down) * math.sin(a) + k_ * (k_ @ down) * (1 - math.cos(a))
        down = down - (down @ f1) * f1
        down /= np.linalg.norm(down)
        R, N = frames.roll_reference(tel.obs[k, 3:6], f1)
        out.append(math.degrees(math.atan2(down @ N, down @ R)))
        f0 = f1
    return np.array(out)


def summary(rows: list[IntervalResidual], rep: Replay) -> dict[str, float]:
    """The figures the README quotes: residual median / worst, roll, replay errors."""
    used = [r for r in rows if r.used]
    res = np.array([r.residual for r in used])
    rel = np.array([r.residual / r.impulse_ksp for r in used])
    roll = np.array([r.roll_ksp for r in used])
    return {"intervals": len(rows), "used": len(used), "residual_median": float(np.median(res)),
            "residual_worst": float(res.max()), "relative_median": float(np.median(rel)),
            "relative_worst": float(rel.max()), "roll_median": float(np.median(roll)),
            "roll_min": float(roll.min()), "roll_max": float(roll.max()),
            "corrected_velocity_ticks": sum(r.velocity_ticks != 0 for r in used),
            "replay_final": rep.final, "replay_max": float(rep.error.max()), "replay_burns": rep.burns}


def format_table(rows: list[IntervalResidual]) -> str:
    """The per-interval residuals as a Markdown table."""
    lines = ["| # | t [s] | dt [s] | throttle (f, r, d) | burn [s] | KSP impulse [m/s] | roll KSP implies [deg] "
             "| velocity tick | residual [m/s] | used |", "|" + "---|" * 10]
    for r in rows:
        thr = "mixed" if r.throttle is None else "(" + ", ".join(f"{x:g}" for x in r.throttle) + ")"
        used = "yes" if r.used else f"no: {r.note}"
        roll = f"{r.roll_ksp:.2f}" if r.used else "-"
        res = f"{r.residual:.4f}" if r.used else "-"
        tick = f"{r.velocity_ticks:+d}" if r.velocity_ticks else "0"
        lines.append(f"| {r.index} | {r.time:.2f} | {r.dt:.2f} | {thr} | {r.burn_s:.2f} | {r.impulse_ksp:.3f} | "
                     f"{roll} | {tick} | {res} | {used} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sim.fidelity", description=__doc__.split("\n")[0])
    ap.add_argument("--csv", default=str(TELEMETRY), help="KSPDG keyboard-agent log (default: %(default)s)")
    ap.add_argument("--roll-deg", type=float, default=frames.DEFAULT_ROLL_DEG,
                    help="body-frame roll to simulate (default %(default)s, measured on PE1 I3)")
    args = ap.parse_args(argv)
    try:
        tel = load_telemetry(args.csv)
    except (FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    rows = interval_residuals(tel, args.roll_deg)
    rep = replay(tel, args.roll_deg)
    s = summary(rows, rep)
    print(f"PE1_E1_I3 keyboard run in real KSP against the simulator at roll {args.roll_deg:g} deg\n")
    print(format_table(rows))
    print(f"\n{s['used']} of {s['intervals']} intervals used (one throttle held, a burn, a consistent log). "
          f"Velocity residual per interval: median {s['residual_median'] * 1000:.1f} mm/s, worst "
          f"{s['residual_worst'] * 1000:.1f} mm/s ({s['relative_median']:.1%} / {s['relative_worst']:.1%} of the "
          f"burn's impulse); tolerance {RESIDUAL_TOLERANCE * 1000:.0f} mm/s. {s['corrected_velocity_ticks']} of "
          f"KSP's velocity readings were taken one tick off and corrected by one tick of gravity.")
    print(f"Roll KSP's impulses imply: median {s['roll_median']:.2f} deg (range {s['roll_min']:.2f} to "
          f"{s['roll_max']:.2f}).")
    kept = transported_roll(tel, args.roll_deg)
    print(f"A frame kept by the smallest rotation instead (SAS never re-rolls) would read {kept[0]:.2f} to "
          f"{kept.max():.2f} deg against (R, N) over the run: within {np.abs(kept - args.roll_deg).max():.2f} deg of "
          f"the simulator's constant angle.")
    print(f"Open-loop replay of all {s['replay_burns']} burns over {tel.time[-1] - tel.time[0]:.1f} s: relative "
          f"position off KSP's by {s['replay_final']:.2f} m at the end, {s['replay_max']:.2f} m at worst.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
