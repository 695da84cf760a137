"""Sun-blocking (sb1): ``sb1_e1_i{1..5}``; the env in ``env`` (pe1's envs subclassed, as KSPDG
subclasses pe1), the Sun in ``sun``. The face ``sim.games`` reads is pe1's (``sim.pe1``):
``SCENARIOS``, ``lookup``, ``Env``, ``VectorEnv``, ``OBS_LEN``, ``roll_of``.
"""
from __future__ import annotations

from sim.sb1.env import OBS_LEN, SCENARIOS, SunBlockingEnv, SunBlockingVectorEnv, lookup

__all__ = ["SCENARIOS", "lookup", "Env", "VectorEnv", "OBS_LEN", "roll_of"]

Env = SunBlockingEnv
VectorEnv = SunBlockingVectorEnv


def roll_of(name: str) -> float:
    """The scenario's body-frame roll [deg] (pe1's per initial orbits, I5 modelled)."""
    return lookup(name).roll_deg
