"""Pursuit-evasion (pe1): the paper's game, from the modules the operator was first built from."""
from __future__ import annotations

from typing import Any

import numpy as np

from agent.features import observe
from agent.fewshot import FewShotSchedule
from agent.games import Game
from agent.strategies import STYLES
from sim import observation as ob


def _status(o: np.ndarray) -> str:
    d = float(np.linalg.norm(o[ob.EVADER_POS] - o[ob.PURSUER_POS]))
    v = float(np.linalg.norm(o[ob.EVADER_VEL] - o[ob.PURSUER_VEL]))
    return f"distance {d:8.1f} m | rel speed {v:6.2f} m/s"


def _make_policy(name: str, **options: Any) -> Any:
    from agent.policies import make_policy

    return make_policy(name, **options)


GAME = Game(
    name="pe1",
    observe=observe,
    system_prompt=lambda strategy, instructions: strategy.system_prompt(instructions),
    user_message=lambda strategy, features, first: strategy.user_message(features, first),
    fewshot=FewShotSchedule,
    make_policy=_make_policy,
    styles=STYLES,
    status=_status,
)
