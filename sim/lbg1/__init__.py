"""Lady-bandit-guard (lbg1): ``lbg1_lg{0,1,2}_i{1,2}``; the env in ``env``, its physics in ``kernel``
(one 18-component state row per episode, on ``sim.integrator``). The face ``sim.games`` reads is
pe1's (``sim.pe1``): ``SCENARIOS``, ``lookup``, ``Env``, ``VectorEnv``, ``OBS_LEN``, ``roll_of``.
"""
from __future__ import annotations

from sim.frames import DEFAULT_ROLL_DEG
from sim.lbg1 import kernel
from sim.lbg1.env import OBS, SCENARIOS, LadyBanditGuardEnv, LadyBanditGuardVectorEnv, lookup

__all__ = ["SCENARIOS", "lookup", "Env", "VectorEnv", "OBS_LEN", "roll_of", "OBS"]

Env = LadyBanditGuardEnv
VectorEnv = LadyBanditGuardVectorEnv
OBS_LEN = kernel.NOBS


def roll_of(name: str) -> float:
    """Unmeasured for lbg1: pe1 I3's measurement (``sim.frames.DEFAULT_ROLL_DEG``) for every scenario."""
    lookup(name)
    return DEFAULT_ROLL_DEG
