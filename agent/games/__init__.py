"""Each KSPDG game's half of the operator, behind one small interface.

A `Game` says what the operator derives from that game's observation (`observe`), how a strategy
words it (`system_prompt`, `user_message`), which hand-written replies it has (`fewshot`), which
baselines fly it (`make_policy`) and how its episodes are tabulated (`table`, `report_columns`,
`summarise`). The operator, the loop, the CLI and `agent compare` ask the game of their scenario
instead of assuming pursuit-evasion:

    from agent import games
    game = games.for_scenario("lbg1_lg1_i2")      # or games.get("lbg1")
    features = game.observe(observation)

pe1 (`agent.games.pe1`) wraps the modules the paper's operator was built from; lbg1 and sb1 are
`agent.games.lbg1` and `agent.games.sb1`.
"""
from __future__ import annotations

import importlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["Game", "GAMES", "Approach", "unit", "metric", "get", "for_scenario", "for_observation", "check_strategy"]

GAMES = ("pe1", "lbg1", "sb1")
_OBS_LEN = {15: "pe1", 21: "lbg1", 18: "sb1"}  # KSPDG's observation lengths differ per group


@dataclass(frozen=True)
class Game:
    """One game's operator-side pieces (see the module docstring)."""

    name: str
    observe: Callable[..., Any]  # (observation, horizon, roll_deg) -> features (roll: the body frame's)
    system_prompt: Callable[[Any, str | None], str]  # (strategy, free-mode instructions) -> text
    user_message: Callable[[Any, Any, bool], str]  # (strategy, features, first) -> text
    fewshot: Callable[[], Any]  # -> a fresh FewShotSchedule of the game's replies
    make_policy: Callable[..., Any]  # (name, **options) -> a baseline operator
    styles: tuple[str, ...]  # the observation styles the game words
    status: Callable[[np.ndarray], str]  # the live line's distances for an observation
    table: Sequence[tuple[str, Callable[[Any], str]]] = ()  # `agent run`'s columns (header, cell)
    report_columns: Sequence[tuple[str, str]] = ()  # `agent compare`'s game columns (key, header)
    summarise: Callable[[list[dict[str, Any]]], dict[str, Any]] | None = None  # results -> those keys
    primary: tuple[str, str] = ("avg", "average closest approach [m]")  # the plots' y axis
    metrics: tuple[str, ...] = field(default_factory=tuple)  # info keys an episode result keeps


def unit(v: np.ndarray) -> np.ndarray:
    """v / |v|, or zeros for a zero vector."""
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else np.zeros(3)


class Approach:
    """What every game's features derive from a target: `relative` (target minus own vessel, set by
    the game) and `closest` (`sim.predict.ClosestApproach` to it if nobody thrusts)."""

    relative: np.ndarray
    closest: Any

    @property
    def distance(self) -> float:
        return float(np.linalg.norm(self.relative))

    @property
    def u(self) -> np.ndarray:
        """Direction to accelerate to approach the target now."""
        return unit(self.relative)

    @property
    def u1(self) -> np.ndarray:
        """Direction to the target at the predicted closest approach."""
        return np.asarray(self.closest.direction, dtype=float)

    @property
    def t1(self) -> float:
        """Seconds to the predicted closest approach."""
        return float(self.closest.time)

    @property
    def t1_ahead(self) -> float:
        """t1 when an approach lies ahead, else infinity: on a shared circular orbit the range is
        constant and the "closest approach" is now, which is no cue to intercept or brake."""
        return self.t1 if float(self.closest.distance) < self.distance - 1.0 else np.inf


def metric(result: Any, key: str) -> float:
    """One of an episode's KSPDG metrics, from an EpisodeResult or its stored dict (nan if absent)."""
    return float((result.metrics if hasattr(result, "metrics") else result["metrics"]).get(key, float("nan")))


def get(name: str | Game | None = None) -> Game:
    """The game called `name` (pe1 when None); unknown names list the choices."""
    if isinstance(name, Game):
        return name
    key = "pe1" if name is None else str(name).lower()
    if key not in GAMES:
        raise ValueError(f"unknown game {name!r}; choose from {', '.join(GAMES)}")
    return importlib.import_module(f"agent.games.{key}").GAME


def for_scenario(scenario: str | None) -> Game:
    """The game a scenario name belongs to (`pe1_e3_i3` -> pe1, `lbg1_lg1_i2` -> lbg1)."""
    import sim

    return get(sim.game_of(scenario) if scenario else "pe1")


def for_observation(observation: Any) -> Game:
    """The game an observation comes from, by its length (15 pe1, 21 lbg1, 18 sb1)."""
    return get(_OBS_LEN.get(len(observation), "pe1"))


def check_strategy(strategy: Any, game: str | Game | None) -> None:
    """StrategyError when a strategy's observation style is not one the game words."""
    from agent.strategies import StrategyError

    g = get(game)
    if strategy.style not in g.styles:
        names = {"raw": "baseline", "verbose": "augmented"}
        allowed = ", ".join(names.get(s, s) for s in g.styles)
        raise StrategyError(f"strategy {strategy.name!r} is not available for {g.name} scenarios "
                            f"(the {strategy.style} style is the pe1 paper's); choose from {allowed}")
