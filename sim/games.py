"""KSPDG's game groups in this simulator, and which module builds each group's scenarios.

``pe1`` pursuit-evasion (``sim.pursuit_evasion``), ``lbg1`` lady-bandit-guard
(``sim.lady_bandit_guard``) and ``sb1`` sun-blocking (``sim.sun_blocking``). Each game module has a
``SCENARIOS`` dict, a ``lookup(name)`` and its single and batched environment classes; ``sim.make``
and ``sim.make_vec`` find the module from the name's group prefix.
"""

from __future__ import annotations

import importlib
from types import ModuleType

from sim.scenarios import normalise

__all__ = ["GROUPS", "normalise", "group_of", "module_of"]

#: group prefix -> (module, single env class, vector env class)
GROUPS: dict[str, tuple[str, str, str]] = {
    "pe1": ("sim.pursuit_evasion", "PursuitEvasionEnv", "PursuitEvasionVectorEnv"),
    "lbg1": ("sim.lady_bandit_guard", "LadyBanditGuardEnv", "LadyBanditGuardVectorEnv"),
    "sb1": ("sim.sun_blocking", "SunBlockingEnv", "SunBlockingVectorEnv"),
}


def group_of(name: str) -> str:
    """The game group of a scenario name (``pe1``, ``lbg1`` or ``sb1``); pe1 for anything unknown,
    so that pe1's lookup gives its usual error listing the valid names."""
    if not isinstance(name, str):
        return "pe1"
    prefix = normalise(name).split("_", 1)[0]
    return prefix if prefix in GROUPS else "pe1"


def module_of(name: str) -> ModuleType:
    """The module that builds scenario ``name``."""
    return importlib.import_module(GROUPS[group_of(name)][0])
