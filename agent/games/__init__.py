"""Each KSPDG game's half of the operator, behind one small interface.

A `Game` says what the operator derives from that game's observation (`observe`), how a strategy
words it (`system_prompt`, `user_message`), which hand-written replies it has (`fewshot`), which
baselines fly it (`make_policy`) and how its episodes are tabulated (`table`, `report_columns`,
`summarise`). The operator, the loop, the CLI and `agent compare` ask the game of their scenario
instead of assuming pursuit-evasion:

    from agent import games
    game = games.for_scenario("lbg1_lg1_i2")      # or games.get("lbg1")
    features = game.observe(observation)

Each game is a package, `agent.games.<name>` (`pe1`, `lbg1`, `sb1`), whose `GAME` is built from
`agent.games.base` alone of this package; `REGISTRY` names them (a static table the layering test
reads as imports) and `register(name, module)` adds one at run time.
"""
from __future__ import annotations

import importlib
from typing import Any

import sim
from agent.games.base import POLICIES, Approach, Game, metric, unit
from agent.strategies import StrategyError

__all__ = ["Game", "GAMES", "REGISTRY", "register", "added", "make_policy", "POLICIES", "Approach", "unit", "metric", "get", "for_scenario", "for_observation", "check_strategy"]

#: game name -> the module whose `GAME` is that game's operator half. A static table of names: the
#: layering test reads it as the imports they are; `register` adds a user's game at run time.
REGISTRY: dict[str, str] = {
    "pe1": "agent.games.pe1",
    "lbg1": "agent.games.lbg1",
    "sb1": "agent.games.sb1",
}
GAMES = REGISTRY  # the names (iterating, `in`), kept under the old name


def get(name: str | Game | None = None) -> Game:
    """The game called `name` (pe1 when None); unknown names list the choices."""
    if isinstance(name, Game):
        return name
    key = "pe1" if name is None else str(name).lower()
    if key not in REGISTRY:
        raise ValueError(f"unknown game {name!r}; choose from {', '.join(REGISTRY)}")
    return importlib.import_module(REGISTRY[key]).GAME


def for_scenario(scenario: str | None) -> Game:
    """The game a scenario name belongs to (`pe1_e3_i3` -> pe1, `lbg1_lg1_i2` -> lbg1)."""
    return get(sim.game_of(scenario) if scenario else "pe1")


def for_observation(observation: Any) -> Game:
    """The game an observation comes from, by its length (15 pe1, 21 lbg1, 18 sb1)."""
    by_length = {sim.games.obs_length(g): g for g in REGISTRY if g in sim.games.GAMES}
    return get(by_length.get(len(observation), "pe1"))


def check_strategy(strategy: Any, game: str | Game | None) -> None:
    """StrategyError when a strategy's observation style is not one the game words."""
    g = get(game)
    if strategy.style not in g.styles:
        names = {"raw": "baseline", "verbose": "augmented"}
        allowed = ", ".join(names.get(s, s) for s in g.styles)
        raise StrategyError(f"strategy {strategy.name!r} is not available for {g.name} scenarios "
                            f"(the {strategy.style} style is the pe1 paper's); choose from {allowed}")


_SHIPPED = dict(REGISTRY)


def added() -> dict[str, str]:
    """The games registered at run time (name -> module), beyond the shipped table."""
    return {k: v for k, v in REGISTRY.items() if _SHIPPED.get(k) != v}


def register(name: str, module: str) -> None:
    """Make game `name` the one `module` (importable, with a `GAME`) defines; the simulator's half
    is registered with `sim.games.register`."""
    REGISTRY[str(name).lower()] = module


def make_policy(name: str, game: str | Game | None = None, **options: Any) -> Any:
    """A baseline by name for `game`'s scenarios (pe1 when None); unknown names list the choices."""
    return get(game).make_policy(name, **options)
