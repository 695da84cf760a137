"""Pursuit-evasion (pe1): the paper's game. Its pieces: `features` (what the operator derives from
an observation), `prompts` (the paper's texts and how each strategy words pe1), `fewshot.toml` (the
paper's hand-written replies), `policies` (`naive`, `predictive`, and `make_policy`), `lambert`
(Lambert-MPC) and `mpc` (the sampling expert the demonstrations copy)."""
from __future__ import annotations

import numpy as np

from agent.fewshot import FewShotSchedule
from agent.games.base import Game
from agent.games.pe1 import prompts
from agent.games.pe1.features import observe
from agent.games.pe1.policies import make_policy
from agent.strategies import STYLES
from sim import observation as ob


def _status(o: np.ndarray) -> str:
    d = float(np.linalg.norm(o[ob.EVADER_POS] - o[ob.PURSUER_POS]))
    v = float(np.linalg.norm(o[ob.EVADER_VEL] - o[ob.PURSUER_VEL]))
    return f"distance {d:8.1f} m | rel speed {v:6.2f} m/s"


GAME = Game(
    name="pe1",
    observe=observe,
    system_prompt=prompts.system_prompt,
    user_message=prompts.user_message,
    fewshot=FewShotSchedule,
    make_policy=make_policy,
    styles=STYLES,
    status=_status,
)
