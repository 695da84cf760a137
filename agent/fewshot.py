"""The paper's manual replies (section 3.2): triggers, directions and texts read from data.

`FewShotSchedule` answers "does a hand-written reply fire at this decision, and which throttle
does it apply?". The LLM operator appends the fired reply to the conversation in place of a model
call; the `predictive` baseline applies the latest fired rule at every decision.
"""
from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from agent.features import Features

BASIS = ("u", "u1", "v_rel")


class FewShotConfigError(ValueError):
    """A few-shot file that cannot be used; the message names the file, reply and field."""


@dataclass(frozen=True)
class ManualResponse:
    """One hand-written reply: when it fires, where it points, and the reasoning it shows."""

    name: str
    trigger: str | float  # "first" or a t1 threshold in seconds
    weights: dict[str, float]
    text: str

    def fires(self, features: Features, first_decision: bool) -> bool:
        """True when this reply's trigger condition holds now."""
        if self.trigger == "first":
            return first_decision
        return features.t1 < float(self.trigger)

    def throttle(self, features: Features) -> np.ndarray:
        """The weighted sum of unit vectors, limited to magnitude 1 (a valid throttle)."""
        vectors = {"u": features.u, "u1": features.u1, "v_rel": _unit(features.v_rel_paper)}
        total = sum(w * vectors[k] for k, w in self.weights.items())
        norm = float(np.linalg.norm(total))
        return total / norm if norm > 1.0 else np.asarray(total, dtype=float)

    def reasoning(self, throttle: np.ndarray) -> str:
        """The reply's text with the applied throttle written in, rounded like the prompt."""
        return self.text.replace("{direction}", format_direction(throttle))


def format_direction(v: np.ndarray) -> str:
    """A throttle as the paper writes it, e.g. (-0.75, 0.66, 0.0)."""
    return "(" + ", ".join(f"{round(float(x), 2) + 0.0:g}" for x in v) + ")"


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else np.zeros(3)


def load_responses(path: str | Path | None = None) -> list[ManualResponse]:
    """Read the replies from a TOML file (default: the paper's three, shipped with the package)."""
    if path is None:
        source = "agent/data/fewshot.toml"
        data = tomllib.loads(resources.files("agent").joinpath("data/fewshot.toml").read_text())
    else:
        source = str(path)
        data = tomllib.loads(Path(path).read_text())
    out = []
    for i, entry in enumerate(data.get("response", [])):
        where = f"{source}: response {i + 1} ({entry.get('name', '?')})"
        out.append(_parse_entry(entry, where))
    if not out:
        raise FewShotConfigError(f"{source}: no [[response]] entries; add at least one")
    return out


def _parse_entry(entry: dict[str, Any], where: str) -> ManualResponse:
    unknown = set(entry) - {"name", "trigger", "direction", "text"}
    if unknown:
        raise FewShotConfigError(f"{where}: unknown key {sorted(unknown)[0]!r}; allowed: name, trigger, direction, text")
    for key in ("name", "trigger", "direction", "text"):
        if key not in entry:
            raise FewShotConfigError(f"{where}: missing field {key!r}")
    trigger = entry["trigger"]
    if trigger != "first":
        if not (isinstance(trigger, dict) and set(trigger) == {"t1_below"}
                and isinstance(trigger["t1_below"], (int, float))):
            raise FewShotConfigError(f"{where}: field 'trigger' must be \"first\" or {{ t1_below = SECONDS }}")
        trigger = float(trigger["t1_below"])
    weights = entry["direction"]
    if not isinstance(weights, dict) or not weights or set(weights) - set(BASIS):
        raise FewShotConfigError(f"{where}: field 'direction' must weight some of {', '.join(BASIS)}")
    return ManualResponse(str(entry["name"]), trigger, {k: float(v) for k, v in weights.items()},
                          str(entry["text"]))


@dataclass
class FewShotSchedule:
    """Fires each reply once, the first time its trigger holds, as the paper did."""

    responses: list[ManualResponse] = field(default_factory=load_responses)
    fired: set[str] = field(default_factory=set)
    decisions: int = 0
    latest: ManualResponse | None = None

    def reset(self) -> None:
        """Start a new episode: nothing has fired yet."""
        self.fired.clear()
        self.decisions = 0
        self.latest = None

    def check(self, features: Features) -> ManualResponse | None:
        """The reply that fires at this decision, if any (at most one per decision)."""
        first = self.decisions == 0
        self.decisions += 1
        due = [r for r in self.responses if r.name not in self.fired and r.fires(features, first)]
        if not due:
            return None
        # When several become due together (t1 already below 30 s at the first check), the
        # last in file order is the most advanced stage; the earlier ones are spent with it.
        for r in due:
            self.fired.add(r.name)
        self.latest = due[-1]
        return due[-1]
