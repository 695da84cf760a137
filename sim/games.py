"""The games of this simulator: one static registry that ``sim.make``, the agent and the KSPDG adapter read.

``GAMES`` maps a game's name, the prefix of its scenario names, to the package that builds it:
``pe1`` pursuit-evasion (``sim.pe1``), ``lbg1`` lady-bandit-guard (``sim.lbg1``) and ``sb1``
sun-blocking (``sim.sb1``). Every game package has the same face: ``SCENARIOS`` (name -> scenario),
``lookup(name)``, ``Env`` and ``VectorEnv`` (single and batched, built as ``Env(lookup(name),
**options)`` and ``VectorEnv(lookup(name), num_envs, **options)``), ``OBS_LEN`` (KSPDG's observation
length) and ``roll_of(name)`` (the body-frame roll the scenario flies by default). A table of module
names, so the layering test reads it as the imports it is; ``register`` adds a game at run time (a
user's, or a test's toy game) with nothing else edited.
"""

from __future__ import annotations

import importlib
from types import ModuleType

import gymnasium

from sim.scenarios import gym_id, normalise

__all__ = ["GAMES", "register", "normalise", "group_of", "module", "module_of", "obs_length", "roll_of",
           "scenarios", "register_gym", "added"]

#: game name (its scenario names' prefix) -> the package that builds it
GAMES: dict[str, str] = {
    "pe1": "sim.pe1",
    "lbg1": "sim.lbg1",
    "sb1": "sim.sb1",
}


_SHIPPED = dict(GAMES)


def added() -> dict[str, str]:
    """The games registered at run time (name -> package), beyond the shipped table: what a study
    hands its worker processes, which register them again before flying."""
    return {k: v for k, v in GAMES.items() if _SHIPPED.get(k) != v}


def register(name: str, package: str) -> None:
    """Make ``<name>_*`` scenarios the ones ``package`` (importable, with the face above) builds, and
    register them with Gymnasium as ``kspdg-sim/<NAME>-v0``."""
    GAMES[str(name).lower()] = package
    register_gym(str(name).lower())


def group_of(name: str) -> str:
    """The game of a scenario name (``pe1``, ``lbg1``, ``sb1`` or a registered one); pe1 for anything
    unknown, so that pe1's lookup gives its usual error listing the valid names."""
    if not isinstance(name, str):
        return "pe1"
    prefix = normalise(name).split("_", 1)[0]
    return prefix if prefix in GAMES else "pe1"


def module(game: str) -> ModuleType:
    """The package of game ``game``."""
    return importlib.import_module(GAMES[game])


def module_of(name: str) -> ModuleType:
    """The package that builds scenario ``name``."""
    return module(group_of(name))


def obs_length(game: str) -> int:
    """KSPDG's observation length for ``game`` (pe1 15, lbg1 21, sb1 18)."""
    return int(module(game).OBS_LEN)


def roll_of(name: str) -> float:
    """The default body-frame roll [deg] of scenario ``name`` (what ``roll_deg=None`` flies)."""
    return float(module_of(name).roll_of(name))


def scenarios(game: str | None = None) -> tuple[str, ...]:
    """Every scenario name of ``game``, or of every registered game in registry order."""
    names = [game] if game else list(GAMES)
    return tuple(n for g in names for n in module(g).SCENARIOS)


def register_gym(game: str) -> None:
    """Register ``game``'s scenarios with Gymnasium (``kspdg-sim/PE1_E3_I3-v0``), once each."""
    pkg = module(game)
    entry = f"{pkg.Env.__module__}:{pkg.Env.__name__}"
    vector = f"{pkg.VectorEnv.__module__}:{pkg.VectorEnv.__name__}"
    for name in pkg.SCENARIOS:
        gid = gym_id(name)
        if gid not in gymnasium.registry:
            gymnasium.register(id=gid, entry_point=entry, vector_entry_point=vector, kwargs={"scenario": name})
