"""Headless, batched simulator of KSPDG's pe1 pursuit-evasion scenarios (no KSP needed).

>>> import sim
>>> env = sim.make("pe1_e3_i3")
>>> obs, info = env.reset(seed=0)
>>> obs, reward, terminated, truncated, info = env.step([1.0, 0.0, 0.0, 1.0])

``sim.make_vec(name, num_envs=N)`` gives a Gymnasium ``VectorEnv`` of N lockstep episodes; the same
16 environments are registered with Gymnasium as ``kspdg-sim/PE1_E{e}_I{i}-v0``.
"""

from __future__ import annotations

from typing import Any

import gymnasium

# submodules as attributes (``sim.frames.body_axes``...); nothing here compiles until first use
from sim import attitude, constants, evaders, frames, kepler, observation, predict, scenarios  # noqa: F401
from sim.scenarios import SCENARIOS, Scenario, gym_id, lookup

#: Bumped whenever the simulator's physics or metrics change, so results can say which made them.
#: 2: the body frame rolled as measured in KSP, KSPDG's sampled closest approach (issue 8).
SIMULATOR_REVISION = 2

__all__ = [
    "make", "make_vec", "SIMULATOR_REVISION", "SCENARIOS", "Scenario", "GYM_IDS",
    "attitude", "constants", "evaders", "frames", "kepler", "observation", "predict", "scenarios",
]


def make(name: str, **options: Any) -> gymnasium.Env:
    """The pe1 environment ``name`` (``pe1_e{1..4}_i{1..4}``) with KSPDG's defaults for ``options``.

    Options: ``capture_dist`` (5.0 m, None disables), ``episode_timeout`` (240 s), ``evade_dist``
    (200 m), ``control_range`` (2,200 m), ``evader_throttle`` (None: E3 1.0, E4 0.2),
    ``pursuer_propellant`` / ``evader_propellant`` (1,200 units), ``epoch_offset`` (0 s),
    ``roll_deg`` (None: the scenario's body-frame roll, ``sim.scenarios.ROLL_DEG``; measured 37.0
    deg in I3, modelled elsewhere). Unknown names raise ValueError listing the valid ones.
    """
    from sim.pursuit_evasion import PursuitEvasionEnv

    return PursuitEvasionEnv(lookup(name), **options)


def make_vec(name: str, num_envs: int, **options: Any) -> gymnasium.vector.VectorEnv:
    """``num_envs`` copies of scenario ``name`` stepped in lockstep (Gymnasium ``VectorEnv``).

    Takes the options of :func:`make` plus ``autoreset_mode`` ("next_step" or "disabled").
    """
    from sim.vector import PursuitEvasionVectorEnv

    return PursuitEvasionVectorEnv(lookup(name), num_envs, **options)


GYM_IDS: tuple[str, ...] = tuple(gym_id(n) for n in SCENARIOS)


def _register() -> None:
    for name in SCENARIOS:
        gid = gym_id(name)
        if gid in gymnasium.registry:
            continue
        gymnasium.register(
            id=gid,
            entry_point="sim.pursuit_evasion:PursuitEvasionEnv",
            vector_entry_point="sim.vector:PursuitEvasionVectorEnv",
            kwargs={"scenario": name},
        )


_register()
