"""Pursuit-evasion (pe1), the paper's game: ``pe1_e{1..4}_i{1..4}``.

The game's face, what ``sim.games`` reads of every game: ``SCENARIOS`` and ``lookup(name)``,
``Env`` and ``VectorEnv`` (the single and the batched env), ``OBS_LEN`` (KSPDG's observation
length) and ``roll_of(name)`` (the body-frame roll a scenario flies when ``roll_deg=None``).
Its pieces: ``env`` (the Gymnasium env and KSPDG's action forms), ``vector`` (the batched env),
``kernel`` (the state row and the compiled step, on ``sim.integrator``), ``evaders`` (E1-E4);
the scenario table is ``sim.scenarios``, which sb1 shares as KSPDG's sb1 subclasses pe1.
"""
from __future__ import annotations

from sim import observation
from sim.pe1.env import PursuitEvasionEnv
from sim.pe1.vector import PursuitEvasionVectorEnv
from sim.scenarios import SCENARIOS, lookup

__all__ = ["SCENARIOS", "lookup", "Env", "VectorEnv", "OBS_LEN", "roll_of"]

Env = PursuitEvasionEnv
VectorEnv = PursuitEvasionVectorEnv
OBS_LEN = observation.LEN


def roll_of(name: str) -> float:
    """The scenario's body-frame roll [deg] (``sim.scenarios.ROLL_DEG``)."""
    return lookup(name).roll_deg
