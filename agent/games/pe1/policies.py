"""Non-language baselines behind the operator interface, so they share loop, transcripts and tables.

- `naive`: full forward throttle; the pursuer's forward axis tracks the evader, so this is full
  throttle toward the evader (SpaceGym's naive agent).
- `predictive`: the paper's few-shot rules applied at every decision with no model: what the LLM
  is told to do, flown perfectly. Its gap to a model is the model's own contribution.
- `lambert`: see `agent.games.pe1.lambert`.
- `mpc`: see `agent.games.pe1.mpc` (sampling MPC over the batched simulator; the expert demonstrations copy).

These are pe1's; `agent.games.make_policy(name, game=...)` gives another game's baselines of the
same names (lbg1 and sb1 build theirs on these classes).
"""
from __future__ import annotations

import time
from typing import Any

import numpy as np

from agent.games.pe1.features import observe
from agent.fewshot import FewShotSchedule
from agent.games.base import POLICIES
from agent.games.pe1.lambert import LambertPolicy
from agent.games.pe1.mpc import MPCPolicy
from agent.decision import BODY, INERTIAL, Command, OperatorDecision
from sim.frames import DEFAULT_ROLL_DEG


class NaivePolicy:
    """Full throttle toward the evader at every decision."""

    name = "naive"

    def reset(self) -> None:
        """Stateless."""

    def describe(self) -> dict[str, Any]:
        return {"policy": self.name}

    def decide(self, observation: np.ndarray) -> OperatorDecision:
        return OperatorDecision(command=Command((1.0, 0.0, 0.0), BODY), source="policy", latency_s=0.0,
                                action={"throttle": [1.0, 0.0, 0.0], "frame": "body"})


class PredictivePolicy:
    """The few-shot schedule's latest rule, recomputed from the current state at every decision."""

    name = "predictive"

    def __init__(self, schedule: FewShotSchedule | None = None, horizon: float = 300.0,
                 observe: Any = observe) -> None:
        self.schedule = schedule or FewShotSchedule()
        self.horizon = horizon
        self.observe = observe  # the game's features (pe1's by default)
        self.roll_deg = DEFAULT_ROLL_DEG  # the scenario's, set by the control loop (the rules do not use it)

    def reset(self) -> None:
        self.schedule.reset()

    def describe(self) -> dict[str, Any]:
        return {"policy": self.name, "rules": [r.name for r in self.schedule.responses]}

    def decide(self, observation: np.ndarray) -> OperatorDecision:
        start = time.perf_counter()
        features = self.observe(observation, self.horizon, self.roll_deg)
        self.schedule.check(features)
        rule = self.schedule.latest
        throttle = rule.throttle(features) if rule is not None else np.zeros(3)
        return OperatorDecision(
            command=Command(tuple(float(x) for x in throttle), INERTIAL), source="policy",
            latency_s=time.perf_counter() - start,
            action={"throttle": [float(x) for x in throttle], "rule": rule.name if rule else None})


def make_policy(name: str, **options: Any) -> Any:
    """A pe1 baseline by name; unknown names list the choices."""
    if name == "naive":
        return NaivePolicy()
    if name == "predictive":
        return PredictivePolicy(**options)
    if name == "lambert":
        return LambertPolicy(**options)
    if name == "mpc":
        return MPCPolicy(**options)
    raise ValueError(f"unknown policy {name!r}; choose from {', '.join(POLICIES)}")
