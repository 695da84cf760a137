"""The paper's manual replies (section 3.2): triggers, directions and texts read from data.

`FewShotSchedule` answers "does a hand-written reply fire at this decision, and which throttle
does it apply?". The LLM operator appends the fired reply to the conversation in place of a model
call; the `predictive` baseline applies the latest fired rule at every decision.

The replies are data in the vocabulary of their game: pe1's directions are u, u1 and v_rel and its
trigger is t1; another game's features name their own (`features.directions()`, a dict of
vectors, and `features.value(name)`), and `load_responses(basis=..., quantities=...)` checks a
file against them.
"""
from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

BASIS = ("u", "u1", "v_rel")


class FewShotConfigError(ValueError):
    """A few-shot file that cannot be used; the message names the file, reply and field."""


@dataclass(frozen=True)
class ManualResponse:
    """One hand-written reply: when it fires, where it points, and the reasoning it shows."""

    name: str
    trigger: str | float | tuple[str, float]  # "first", a t1 threshold [s], or (quantity, threshold)
    weights: dict[str, float]
    text: str

    def fires(self, features: Any, first_decision: bool) -> bool:
        """True when this reply's trigger condition holds now."""
        if self.trigger == "first":
            return first_decision
        quantity, threshold = self.trigger if isinstance(self.trigger, tuple) else ("t1", float(self.trigger))
        if hasattr(features, "value"):
            return features.value(quantity) < threshold
        return features.t1 < threshold

    def throttle(self, features: Any) -> np.ndarray:
        """The weighted sum of the game's direction vectors, limited to magnitude 1 (a valid throttle)."""
        if hasattr(features, "directions"):
            vectors = features.directions()
        else:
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


def load_responses(path: str | Path | None = None, *, basis: tuple[str, ...] = BASIS,
                   quantities: tuple[str, ...] = ("t1",), packaged: str = "games/pe1/fewshot.toml") -> list[ManualResponse]:
    """Read the replies from a TOML file (default: the package's `packaged` file, the paper's three).

    `basis` names the directions and `quantities` the trigger values (`{ NAME_below = X }`) of the
    game the replies are for.
    """
    if path is None:
        source = f"agent/{packaged}"
        data = tomllib.loads(resources.files("agent").joinpath(packaged).read_text())
    else:
        source = str(path)
        data = tomllib.loads(Path(path).read_text())
    out = []
    for i, entry in enumerate(data.get("response", [])):
        where = f"{source}: response {i + 1} ({entry.get('name', '?')})"
        out.append(_parse_entry(entry, where, basis, quantities))
    if not out:
        raise FewShotConfigError(f"{source}: no [[response]] entries; add at least one")
    return out


def _parse_entry(entry: dict[str, Any], where: str, basis: tuple[str, ...] = BASIS,
                 quantities: tuple[str, ...] = ("t1",)) -> ManualResponse:
    unknown = set(entry) - {"name", "trigger", "direction", "text"}
    if unknown:
        raise FewShotConfigError(f"{where}: unknown key {sorted(unknown)[0]!r}; allowed: name, trigger, direction, text")
    for key in ("name", "trigger", "direction", "text"):
        if key not in entry:
            raise FewShotConfigError(f"{where}: missing field {key!r}")
    trigger = entry["trigger"]
    if trigger != "first":
        keys = {f"{q}_below" for q in quantities}
        if not (isinstance(trigger, dict) and len(trigger) == 1 and set(trigger) <= keys
                and isinstance(next(iter(trigger.values())), (int, float))):
            allowed = " or ".join(f"{{ {k} = VALUE }}" for k in sorted(keys))
            raise FewShotConfigError(f"{where}: field 'trigger' must be \"first\" or {allowed}")
        key, value = next(iter(trigger.items()))
        quantity = key.removesuffix("_below")
        trigger = float(value) if quantity == "t1" else (quantity, float(value))
    weights = entry["direction"]
    if not isinstance(weights, dict) or not weights or set(weights) - set(basis):
        raise FewShotConfigError(f"{where}: field 'direction' must weight some of {', '.join(basis)}")
    return ManualResponse(str(entry["name"]), trigger, {k: float(v) for k, v in weights.items()},
                          str(entry["text"]))


@dataclass
class FewShotSchedule:
    """Fires each reply once, the first time its trigger holds, as the paper did.

    With `ordered`, the replies are stages in file order: firing one spends every earlier one, so
    an earlier stage never comes back after a later one.
    """

    responses: list[ManualResponse] = field(default_factory=load_responses)
    fired: set[str] = field(default_factory=set)
    decisions: int = 0
    latest: ManualResponse | None = None
    ordered: bool = False

    def reset(self) -> None:
        """Start a new episode: nothing has fired yet."""
        self.fired.clear()
        self.decisions = 0
        self.latest = None

    def check(self, features: Any) -> ManualResponse | None:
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
        if self.ordered:
            self.fired.update(r.name for r in self.responses[: self.responses.index(due[-1])])
        self.latest = due[-1]
        return due[-1]
