"""Where each scenario's body-frame roll comes from: measured in I3, modelled for I1, I2 and I4.

The roll g (``sim.frames``) is whatever KSP's starting attitude and SAS's slew to the target made
it. It was measured once, in real KSP on PE1 I3: 37.0 degrees (docs/kspdg.md, and
``python -m sim.fidelity`` on the committed telemetry). For the other initial orbits nobody has
measured it, so this module derives it from a model, calibrated on I3:

1. every pe1 save loads the pursuer with the rotation ``rot = (0, 0.9397, 0, -0.342)`` (a Unity
   quaternion x, y, z, w, relative to Kerbin's rotating frame, y along Kerbin's axis): nose north,
   turned 220 degrees about the axis;
2. at the saves' epoch (UT 0) Kerbin's rotating frame is turned by its initial rotation, 90 degrees,
   from the inertial frame (KSP's value for Kerbin; assumed, since the saves' clocks start at 0);
3. SAS slews the nose to the evader; modelled as the smallest rotation from the loaded attitude to
   the initial line of sight. In I3 this gives 19.9 degrees, not the 37.0 measured: SAS's own slew
   adds the rest;
4. calibration: that difference (17.1 degrees) is added to every scenario.

The model reproduces I3 by construction and is checked nowhere else: the uncertainties in
``ROLL_UNCERTAINTY`` are judgements (what a different SAS path would give), not measurements.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from sim import frames
from sim.kepler import elements_to_state
from sim.scenarios import INITIAL_ORBITS, Elements

__all__ = ["MEASURED_ROLL_DEG", "SAVED_ROTATION", "slew_roll_deg", "sas_offset_deg", "modelled_roll_deg", "modelled_roll_for"]

MEASURED_ROLL_DEG = 37.0  # PE1 I3, real KSP (35 steady burn intervals of the keyboard run)
SAVED_ROTATION = (0.0, 0.9397, 0.0, -0.342)  # pursuer ``rot`` in every pe1 save (Unity x, y, z, w)
KERBIN_ROTATION_AT_EPOCH_DEG = 90.0  # Kerbin's initial rotation in KSP (UT 0)


def _loaded_axes() -> NDArray[np.float64]:
    """Rows forward, right, down of the pursuer as loaded, in the inertial frame (rhcbci)."""
    x, y, z, w = SAVED_ROTATION
    n = math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    q = np.array([  # rotation matrix of the quaternion (same algebra in a left-handed frame)
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])
    swap = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])  # Unity (x, y, z) -> rhcbci (x, z, y)
    a = math.radians(KERBIN_ROTATION_AT_EPOCH_DEG)
    spin = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])
    m = spin @ swap @ q  # columns: the vessel's Unity axes right (x), nose (y), bottom (z) in rhcbci
    return np.stack([m[:, 1], m[:, 0], m[:, 2]])


def _rotate_smallest(v: NDArray, a: NDArray, b: NDArray) -> NDArray:
    """v turned by the smallest rotation that takes unit vector a to unit vector b (Rodrigues)."""
    axis = np.cross(a, b)
    s = float(np.linalg.norm(axis))
    c = float(np.dot(a, b))
    if s < 1e-15:
        return v.copy()
    k = axis / s
    ang = math.atan2(s, c)
    return v * math.cos(ang) + np.cross(k, v) * math.sin(ang) + k * np.dot(k, v) * (1.0 - math.cos(ang))


def slew_roll_deg(pursuer: Elements, evader: Elements) -> float:
    """Roll [deg] after the smallest rotation from the loaded attitude to the initial line of sight."""
    r_p, _ = elements_to_state(*pursuer)
    r_e, _ = elements_to_state(*evader)
    f = (r_e - r_p) / np.linalg.norm(r_e - r_p)
    loaded = _loaded_axes()
    axes = np.stack([f, _rotate_smallest(loaded[1], loaded[0], f), _rotate_smallest(loaded[2], loaded[0], f)])
    return float(frames.roll_angle(axes, r_p))


def sas_offset_deg() -> float:
    """What SAS's slew adds to the smallest rotation, calibrated so that I3 gives the measurement."""
    p, e, _ = INITIAL_ORBITS[3]
    return MEASURED_ROLL_DEG - slew_roll_deg(p, e)


def modelled_roll_deg(initial_orbits: int) -> float:
    """The model's roll [deg] for initial orbits I1..I4 (I3: the measurement, by construction)."""
    p, e, _ = INITIAL_ORBITS[initial_orbits]
    return modelled_roll_for(p, e)


def modelled_roll_for(pursuer: Elements, evader: Elements) -> float:
    """The model's roll [deg] for any pair of starting orbits (e.g. sb1's I5), in (-180, 180]."""
    g = slew_roll_deg(pursuer, evader) + sas_offset_deg()
    return (g + 180.0) % 360.0 - 180.0
