"""Headless, batched simulator of KSPDG's games (no KSP needed): pe1, lbg1 and sb1.

>>> import sim
>>> env = sim.make("pe1_e3_i3")
>>> obs, info = env.reset(seed=0)
>>> obs, reward, terminated, truncated, info = env.step([1.0, 0.0, 0.0, 1.0])

``sim.make_vec(name, num_envs=N)`` gives a Gymnasium ``VectorEnv`` of N lockstep episodes. The games:
pursuit-evasion ``pe1_e{1..4}_i{1..4}`` (``sim.pe1``), lady-bandit-guard
``lbg1_lg{0,1,2}_i{1,2}`` (``sim.lbg1``) and sun-blocking ``sb1_e1_i{1..5}``
(``sim.sb1``), one package each, named in ``sim.games.GAMES``; every one is registered with Gymnasium as ``kspdg-sim/<NAME>-v0``
(``kspdg-sim/PE1_E3_I3-v0``, ``kspdg-sim/LBG1_LG1_I2-v0``, ``kspdg-sim/SB1_E1_I5-v0``).
"""

from __future__ import annotations

from typing import Any

import gymnasium

# submodules as attributes (``sim.frames.body_axes``...); nothing here compiles until first use
from sim import attitude, constants, frames, games, integrator, kepler, observation, predict, scenarios  # noqa: F401
from sim.scenarios import SCENARIOS, Scenario, gym_id, lookup

#: Bumped whenever the simulator's physics or metrics change, so results can say which made them.
#: 2: the body frame rolled as measured in KSP, KSPDG's sampled closest approach (issue 8).
SIMULATOR_REVISION = 2

__all__ = [
    "make", "make_vec", "SIMULATOR_REVISION", "SCENARIOS", "ALL_SCENARIOS", "Scenario", "GYM_IDS", "ALL_GYM_IDS",
    "game_of", "roll_of", "attitude", "constants", "frames", "games", "integrator", "kepler", "observation",
    "predict", "scenarios", "pe1", "lbg1", "sb1",
]

#: every scenario name of every game in ``sim.games.GAMES`` (pe1's 16, lbg1's 6, sb1's 5); loading
#: them makes ``sim.pe1``, ``sim.lbg1`` and ``sim.sb1`` attributes
ALL_SCENARIOS: tuple[str, ...] = games.scenarios()


def game_of(name: str) -> str:
    """The KSPDG game group of a scenario name: ``pe1``, ``lbg1`` or ``sb1``."""
    return games.group_of(name)


def roll_of(name: str) -> float:
    """The default body-frame roll [deg] of any game's scenario (what ``roll_deg=None`` flies)."""
    return games.roll_of(name)


def make(name: str, **options: Any) -> gymnasium.Env:
    """The environment ``name`` (``pe1_e{1..4}_i{1..4}``, ``lbg1_*``, ``sb1_*``) with KSPDG's defaults for ``options``.

    Options: ``capture_dist`` (5.0 m, None disables), ``episode_timeout`` (240 s), ``evade_dist``
    (200 m), ``control_range`` (2,200 m), ``evader_throttle`` (None: E3 1.0, E4 0.2),
    ``pursuer_propellant`` / ``evader_propellant`` (1,200 units), ``epoch_offset`` (0 s),
    ``roll_deg`` (None: the scenario's body-frame roll, ``sim.scenarios.ROLL_DEG``; measured 37.0
    deg in I3, modelled elsewhere). Unknown names raise ValueError listing the valid ones.
    ``lbg1_*`` and ``sb1_*`` names build the other games (options in ``sim.lbg1.env`` and
    ``sim.sb1.env``); the game is the one ``sim.games`` registers for the name's prefix.
    """
    game = games.module_of(name)
    return game.Env(game.lookup(name), **options)


def make_vec(name: str, num_envs: int, **options: Any) -> gymnasium.vector.VectorEnv:
    """``num_envs`` copies of scenario ``name`` stepped in lockstep (Gymnasium ``VectorEnv``).

    Takes the options of :func:`make` plus ``autoreset_mode`` ("next_step" or "disabled").
    """
    game = games.module_of(name)
    return game.VectorEnv(game.lookup(name), num_envs, **options)


GYM_IDS: tuple[str, ...] = tuple(gym_id(n) for n in SCENARIOS)  # pe1's
ALL_GYM_IDS: tuple[str, ...] = tuple(gym_id(n) for n in ALL_SCENARIOS)

for _game in games.GAMES:
    games.register_gym(_game)
