"""The four scripted evaders of KSPDG's pe1 group, E1..E4, as the reference describes them.

* **E1** passive: never manoeuvres.
* **E2** random evasion: only while the pursuer is within ``control_range`` (2,200 m), with SAS
  prograde, it loops: draw a duration uniform in [0, 2) s; with probability 0.5 fire a throttle
  drawn uniformly from [-1, 1]^3 along (forward, right, up), otherwise give a random attitude
  command; hold it for the duration. A burst that starts inside the range runs to its end; a
  new one starts only inside the range.
* **E3** heuristic evasion: within ``control_range`` it points its nose along its orbit normal (SAS
  normal) and fires forward at ``evade_throttle`` (1.0) whenever the pursuer is closer than
  ``evade_dist`` (200 m); otherwise it coasts. Switching happens the instant the distance crosses
  the threshold (the simulator locates the crossing on the continuous trajectory); after a switch
  the evader holds for at least one KSP physics tick (0.02 s), as the game applies controls once
  per tick. Without that, a pursuer sliding along the 200 m sphere (thrust pushes the evader out,
  coasting lets the pursuer back in) would make the switching infinitely fast.
* **E4** low-thrust orbit raise: from t = 0, nose prograde, constant forward throttle 0.2, whatever
  the pursuer does.

Modelling choices: attitude is ideal (SAS holds the commanded direction exactly, no rotation
dynamics), so E2's random attitude commands change nothing translational; they are still drawn so
that the random stream matches the policy's structure. E2's body frame follows the simulator's one
roll rule (``sim.frames``) with its nose prograde and the scenario's roll angle (the pursuer's):
nobody has measured the evader's roll in KSP, so it gets the rule every other body-frame thrust in
the scenario uses (docs/kspdg.md). With the nose prograde on a circular orbit, R is radially
outward and N the orbit normal. E2's throttles are uniform over [-1, 1] on each axis and its right
and up thrusts are equal, so the roll changes which way a given seed's bursts push, not how hard. All E2 randomness comes from the numpy ``Generator``
seeded by ``reset(seed=...)``, five uniforms per burst, so one seed gives one episode, bit for bit.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from sim._jit import njit
from sim.frames import axes_scalar

__all__ = ["E1", "E2", "E3", "E4", "NAMES", "SEGMENT_FIELDS", "draw_e2_segments", "evader_force", "evader_flow"]

E1, E2, E3, E4 = 1, 2, 3, 4
NAMES = {E1: "passive", E2: "random", E3: "heuristic", E4: "orbit-raise"}

#: columns of an E2 burst: duration [s], fired (0/1), throttle forward, right, up (0 when not fired)
SEGMENT_FIELDS = 5


def draw_e2_segments(rng: np.random.Generator, n: int) -> NDArray[np.float64]:
    """Draw ``n`` E2 bursts from ``rng``: five uniforms each (duration, fire?, three values).

    Drawing in blocks gives the same sequence as drawing one burst at a time, so how far ahead the
    simulator pre-draws never changes an episode.
    """
    u = rng.random((n, 5))
    out = np.empty((n, SEGMENT_FIELDS))
    out[:, 0] = 2.0 * u[:, 0]
    fire = u[:, 1] < 0.5
    out[:, 1] = fire
    out[:, 2:5] = np.where(fire[:, None], 2.0 * u[:, 2:5] - 1.0, 0.0)  # else: an attitude command
    return out


@njit
def _axis_force(t: float, f_pos: float, f_neg: float) -> float:
    return t * (f_pos if t >= 0.0 else f_neg)


@njit
def evader_flow(
    policy: int, tf: float, tr: float, tu: float, throttle: float,
    f_fwd: float, f_rev: float, f_right: float, f_left: float, f_up: float, f_down: float, v_ex: float,
) -> float:
    """Propellant mass flow [kg/s] of the evader for its current command (zero for E1)."""
    if policy == E2:
        return (
            abs(_axis_force(tf, f_fwd, f_rev)) + abs(_axis_force(tr, f_right, f_left)) + abs(_axis_force(tu, f_up, f_down))
        ) / v_ex
    if policy == E3 or policy == E4:
        return throttle * f_fwd / v_ex
    return 0.0


@njit
def evader_force(
    policy: int,
    rx: float, ry: float, rz: float, vx: float, vy: float, vz: float,
    tf: float, tr: float, tu: float, throttle: float,
    f_fwd: float, f_rev: float, f_right: float, f_left: float, f_up: float, f_down: float,
    cos_roll: float, sin_roll: float,
) -> tuple[float, float, float]:
    """Inertial thrust force [N] of a thrusting evader at (r, v).

    E2: throttle (tf, tr, tu) along its prograde-pointing body axes, rolled by the scenario's roll
    (cos_roll, sin_roll); E3: ``throttle`` along the orbit normal; E4: ``throttle`` prograde.
    Callers only ask while the evader is thrusting.
    """
    if policy == E2:
        a = axes_scalar(rx, ry, rz, vx, vy, vz, vx, vy, vz, cos_roll, sin_roll)
        ff = _axis_force(tf, f_fwd, f_rev)
        fr = _axis_force(tr, f_right, f_left)
        fu = _axis_force(tu, f_up, f_down)
        return (
            ff * a[0] + fr * a[3] - fu * a[6],
            ff * a[1] + fr * a[4] - fu * a[7],
            ff * a[2] + fr * a[5] - fu * a[8],
        )
    if policy == E3:
        hx = ry * vz - rz * vy
        hy = rz * vx - rx * vz
        hz = rx * vy - ry * vx
        k = throttle * f_fwd / math.sqrt(hx * hx + hy * hy + hz * hz)
        return k * hx, k * hy, k * hz
    if policy == E4:
        k = throttle * f_fwd / math.sqrt(vx * vx + vy * vy + vz * vz)
        return k * vx, k * vy, k * vz
    return 0.0, 0.0, 0.0
