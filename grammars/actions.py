"""The actions a reply can carry: what the agent turns into a KSPDG burn."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Union

__all__ = ["ThrottleAction", "DiscreteAction", "Action", "FT", "RT", "DT", "ParseError"]

FT = ("forward", "backward", "none")
RT = ("right", "left", "none")
DT = ("down", "up", "none")


class ParseError(ValueError):
    """A reply holds no valid action; `reason` says what was wrong, in words for a transcript."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


@dataclass(frozen=True)
class ThrottleAction:
    """The paper's apply_throttle: (x, y, z) throttle in the inertial frame.

    Range is not enforced here (hand-written few-shot replies may exceed 1 and are clamped by
    `serialise`); parsed actions are always in [-1, 1].
    """

    throttle: tuple[float, float, float]
    reasoning: str | None = None

    def __post_init__(self) -> None:
        values = tuple(float(x) for x in self.throttle)
        if len(values) != 3 or not all(math.isfinite(x) for x in values):
            raise ValueError(f"throttle must be 3 finite numbers, got {self.throttle!r}")
        object.__setattr__(self, "throttle", values)


@dataclass(frozen=True)
class DiscreteAction:
    """The paper's perform_action: thruster directions in the vessel frame."""

    ft: str
    rt: str
    dt: str
    reasoning: str | None = None

    def __post_init__(self) -> None:
        for field, value, allowed in (("ft", self.ft, FT), ("rt", self.rt, RT), ("dt", self.dt, DT)):
            if value not in allowed:
                raise ValueError(f"{field} must be one of {', '.join(allowed)}; got {value!r}")


Action = Union[ThrottleAction, DiscreteAction]
