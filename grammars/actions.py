"""The actions a reply can carry: what the agent turns into a KSPDG burn."""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any, Union
import reprlib

__all__ = ["ThrottleAction", "DiscreteAction", "Action", "FT", "RT", "DT", "ParseError", "loads_reply", "show"]

FT = ("forward", "backward", "none")
RT = ("right", "left", "none")
DT = ("down", "up", "none")


class ParseError(ValueError):
    """A reply holds no valid action; `reason` says what was wrong, in words for a transcript."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


def loads_reply(text: Any, what: str = "reply is") -> Any:
    """`json.loads` for model output: whatever the text (nesting 50,000 deep, a 5,000-digit
    number, not a string at all), a ParseError saying why, never another exception."""
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise ParseError(f"{what} not JSON: {exc}") from None
    except RecursionError:
        raise ParseError(f"{what} not usable JSON: nested too deep") from None
    except (TypeError, ValueError) as exc:  # not a str; an integer over Python's digit limit
        raise ParseError(f"{what} not usable JSON: {str(exc).splitlines()[0][:120] if str(exc) else type(exc).__name__}") from None


def show(value: Any, limit: int = 60) -> str:
    """A short repr of a decoded value for an error reason: bounded in length and depth, and never
    raising (a huge int's repr, a deeply nested list's, both would)."""

    r = reprlib.Repr()
    r.maxlevel, r.maxstring, r.maxother, r.maxlist, r.maxdict = 3, limit, limit, 4, 4
    try:
        if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 64:
            return f"<an integer of {value.bit_length()} bits>"
        text = r.repr(value)
    except Exception:  # noqa: BLE001 - a reason must not fail
        text = f"<{type(value).__name__}>"
    return text if len(text) <= limit else text[: limit - 3] + "..."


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
