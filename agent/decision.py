"""What every operator answers: a throttle `Command` and the `OperatorDecision` the transcript keeps.

The lowest piece of the operator: the language-model operator (`agent.operator`), every game's
baselines and experts (`agent.games.<game>`) and the control loop build on these names, and this
module imports nothing of the agent, so no game's baseline depends on the operator that asks the
games (no cycle).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

__all__ = ["BODY", "INERTIAL", "Command", "COAST", "OperatorDecision", "Operator", "command_from_action", "action_dict",
           "give_roll"]

BODY, INERTIAL = 0, 1  # KSPDG ref_frame codes


@dataclass(frozen=True)
class Command:
    """A throttle to hold: three components in `ref_frame` (0 body, 1 inertial), each in [-1, 1]."""

    throttle: tuple[float, float, float]
    ref_frame: int

    def kspdg_action(self, duration: float) -> dict[str, Any]:
        """The KSPDG action dict that holds this throttle for `duration` seconds."""
        return {"burn_vec": [*map(float, self.throttle), float(duration)], "ref_frame": self.ref_frame, "vec_type": 0}


COAST = Command((0.0, 0.0, 0.0), BODY)


@dataclass
class OperatorDecision:
    """One decision as the transcript records it. `command` is None when the reply failed."""

    command: Command | None
    source: str  # "model", "fewshot" or "policy"
    latency_s: float
    text: str = ""
    action: dict[str, Any] | None = None
    error: str | None = None
    new_messages: list[dict[str, str]] = field(default_factory=list)
    prompt_tokens: int = 0
    cached_tokens: int = 0
    completion_tokens: int = 0
    forced_tokens: int = 0  # of completion_tokens, those the grammar forced (appended without sampling)
    cpu_s: float | None = None  # CPU time of the deciding thread (a 1-thread model's latency, free of other load)
    label: dict[str, Any] | None = None  # an expert's action for the same observation (DAgger), if asked


class Operator(Protocol):
    """The one interface the control loop needs."""

    name: str

    def reset(self) -> None: ...

    def decide(self, observation: np.ndarray) -> OperatorDecision: ...

    def describe(self) -> dict[str, Any]: ...


def command_from_action(action: Any) -> Command:
    """A parsed backend action -> the command it means (inertial throttle or vessel-frame keys)."""
    if hasattr(action, "throttle"):
        return Command(tuple(float(x) for x in action.throttle), INERTIAL)
    forward = {"forward": 1.0, "backward": -1.0, "none": 0.0}[action.ft]
    right = {"right": 1.0, "left": -1.0, "none": 0.0}[action.rt]
    down = {"down": 1.0, "up": -1.0, "none": 0.0}[action.dt]
    return Command((forward, right, down), BODY)


def action_dict(action: Any) -> dict[str, Any]:
    """A parsed action as plain JSON data for transcripts."""
    if hasattr(action, "throttle"):
        out: dict[str, Any] = {"throttle": [float(x) for x in action.throttle]}
    else:
        out = {"ft": action.ft, "rt": action.rt, "dt": action.dt}
    if getattr(action, "reasoning", None):
        out["reasoning"] = action.reasoning
    return out


def give_roll(operator: Any, roll_deg: float | None) -> float | None:
    """Tell an operator the body frame's roll it flies in [deg] (`sim.frames`), where it has one
    (`roll_deg`: the vessel-frame prompts and conversions read it). The one place the roll reaches
    an operator: from the env (`env.unwrapped.roll_deg`, the control loop) or the scenario's game
    entry (`sim.roll_of`, the KSPDG adapter). Returns the roll given (None: none known)."""
    if roll_deg is not None and hasattr(operator, "roll_deg"):
        operator.roll_deg = float(roll_deg)
    return None if roll_deg is None else float(roll_deg)
