"""A toy game's operator half (`agent.games.register`): features, words, a baseline, its table."""
from __future__ import annotations

import time
from typing import Any

import numpy as np

from agent.decision import INERTIAL, Command, OperatorDecision
from agent.fewshot import FewShotSchedule
from agent.games.base import POLICIES, Game, metric, unit


class Features:
    def __init__(self, o: np.ndarray) -> None:
        self.position, self.velocity = np.asarray(o[3:6], float), np.asarray(o[6:9], float)
        self.distance = float(np.linalg.norm(self.position))


def observe(observation: Any, horizon: float = 300.0, roll_deg: float = 0.0) -> Features:
    return Features(np.asarray(observation, dtype=float))


class NaiveToward:
    """Full throttle toward the beacon, braking when close."""

    name = "naive"

    def reset(self) -> None:
        """Stateless."""

    def describe(self) -> dict[str, Any]:
        return {"policy": self.name}

    def decide(self, observation: Any) -> OperatorDecision:
        start = time.perf_counter()
        f = observe(observation)
        throttle = -unit(f.position) if f.distance > 12.0 else -np.clip(f.velocity, -1.0, 1.0)
        values = [float(x) for x in throttle]
        return OperatorDecision(command=Command(tuple(values), INERTIAL), source="policy",
                                latency_s=time.perf_counter() - start, action={"throttle": values})


def make_policy(name: str, **options: Any) -> Any:
    if name == "naive":
        return NaiveToward()
    raise ValueError(f"unknown policy {name!r}; choose from naive (of {', '.join(POLICIES)})")


GAME = Game(
    name="toy1", observe=observe,
    system_prompt=lambda strategy, instructions: "Fly to the beacon at the origin.",
    user_message=lambda strategy, f, first: f"position {f.position.round(1).tolist()} m, velocity {f.velocity.round(2).tolist()} m/s",
    fewshot=lambda: FewShotSchedule([]), make_policy=make_policy, styles=("raw", "verbose", "compact"),
    status=lambda o: f"distance {float(np.linalg.norm(o[3:6])):8.1f} m",
    table=(("closest [m]", lambda r: f"{metric(r, 'closest_approach'):.1f}"),),
    report_columns=(("closest", "closest approach to the beacon [m]"),),
    summarise=lambda results: {"closest": float(np.mean([metric(r, "closest_approach") for r in results]))},
    primary=("closest", "closest approach to the beacon [m]"),
    target=lambda steps: (np.zeros((len(steps), 3)), np.zeros((len(steps), 3))),  # the beacon, at rest at the origin
)
