"""Where the Sun is, seen from Kerbin, at a given universal time (for the sun-blocking game).

KSPDG reads the Sun's position from kRPC; the game computes it from Kerbin's heliocentric orbit.
The stock KSP figures (not in KSPDG): semi-major axis 13,599,840,256 m, circular, inclination,
node and argument of periapsis 0, mean anomaly 3.14 rad at epoch 0, Sun GM 1.1723328e18 m^3/s^2,
all in the same inertial axes as KSPDG's vessels. Kerbin's position about the Sun is then
a (cos th, sin th, 0) with th = 3.14 + n UT, so the Sun, seen from Kerbin's centre, is at
-a (cos th, sin th, 0): nearly along +x, turning 0.0094 degrees in 240 s.

Check: with this model the SB1 I5 start gives reward 0.999999; KSPDG's in-game test asserts
1.0 +/- 1e-3 there (the opposite side would give -1).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim._jit import njit

__all__ = ["KERBIN_SMA", "KERBIN_MNA", "GM_SUN", "MEAN_MOTION", "sun_position", "sun_direction"]

KERBIN_SMA: float = 13_599_840_256.0  # [m], KSP stock
KERBIN_MNA: float = 3.14  # [rad] mean anomaly at epoch 0, KSP stock
GM_SUN: float = 1.1723328e18  # [m^3/s^2], KSP stock
MEAN_MOTION: float = math.sqrt(GM_SUN / KERBIN_SMA**3)  # 6.8269e-7 rad/s


@njit(inline="always")
def sun_scalar(ut: float) -> tuple[float, float, float]:
    """The Sun's position relative to Kerbin's centre [m] at universal time ``ut`` (rhcbci)."""
    th = KERBIN_MNA + MEAN_MOTION * ut
    return -KERBIN_SMA * math.cos(th), -KERBIN_SMA * math.sin(th), 0.0


def sun_position(ut: ArrayLike) -> NDArray[np.float64]:
    """The Sun's position relative to Kerbin's centre [m], shape ``(..., 3)`` for times ``(...)``."""
    th = KERBIN_MNA + MEAN_MOTION * np.asarray(ut, dtype=np.float64)
    return np.stack([-KERBIN_SMA * np.cos(th), -KERBIN_SMA * np.sin(th), np.zeros_like(th)], -1)


def sun_direction(ut: ArrayLike) -> NDArray[np.float64]:
    """Unit vector from Kerbin's centre to the Sun (SB1 observation ``[15:18]``) at ``ut``."""
    p = sun_position(ut)
    return p / np.linalg.norm(p, axis=-1, keepdims=True)
