"""What every game's operator half is made of: the `Game` record and the helpers its features share.

The game modules (`agent.games.pe1`, `.lbg1`, `.sb1`, or one a user registers) build on this module
alone of the games package, so the registry that loads them (`agent.games`) is above them all.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from agent.latency import Latency

__all__ = ["Game", "Approach", "unit", "metric", "POLICIES", "vec", "tight", "evader", "LoopConditions", "burn_in_steps"]

#: the baselines every game names (`make_policy(name)`); a game may refuse one it has not
POLICIES = ("naive", "predictive", "lambert", "mpc")


def evader(steps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """pe1's layout (lbg1 and sb1 keep it): the target's position and velocity, columns 9:12 and 12:15
    of an (n, obs) batch of observations (own position and velocity are 3:6 and 6:9 in every game)."""
    return steps[:, 9:12], steps[:, 12:15]


def burn_in_steps(env: Any, act: dict[str, np.ndarray], throttle: np.ndarray, frame: int, seconds: float,
                  step: float) -> Any:
    """Fly every row of a batched env (`sim.make_vec`) on `throttle` in `frame` for `seconds`, in
    KSPDG steps of at most `step` seconds (each converts an inertial throttle anew), reusing the
    action arrays `act`; the last step's observation, or None when `seconds` is 0. The experts'
    rollouts are made of these."""
    act["burn_vec"][:, :3] = throttle
    act["ref_frame"][:] = frame
    done, obs = 0.0, None
    while seconds - done > 1e-9:
        chunk = min(step, seconds - done)
        act["burn_vec"][:, 3] = chunk
        obs = env.step(act)[0]
        done += chunk
    return obs


class LoopConditions:
    """What the control loop tells an expert (each game's `mpc`) before and during an episode: the
    scenario, the decision interval, the KSPDG step a command is flown in, the latency when it is
    known in advance, and the command held until the expert's next answer acts. One copy for every
    game's expert; each defines `set_scenario` and `default_latency`."""

    default_latency: float

    def set_scenario(self, name: str) -> None:  # pragma: no cover - each expert defines it
        raise NotImplementedError

    def set_episode(self, *, scenario: str, interval: float, latency: Any = None,
                    action_duration: float | None = None) -> None:
        """The control loop's conditions: scenario, decision interval, the length of the KSPDG steps
        it flies a command in (None: one step per hold) and, when fixed, the latency.

        A fixed latency (milliseconds) or "none" is known in advance; "measured" is not, and the
        policy keeps the latency it was built with.
        """
        self.set_scenario(scenario)
        self.interval = float(interval)
        self.action_duration = action_duration
        known = Latency.parse(latency).known_s  # "measured" and "calibrated": not known in advance
        self.latency = self.default_latency if known is None else known

    def hold(self, throttle: Any, ref_frame: int) -> None:
        """Tell the policy which command is held until its next answer acts (DAgger: the student's)."""
        self.previous = (np.asarray(throttle, dtype=float), int(ref_frame))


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
    target: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]] = evader  # (n, obs) -> what distances are to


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


def vec(v: np.ndarray, digits: int) -> str:
    """A vector the way the paper printed it: (x, y, z), rounded."""
    return "(" + ", ".join(str(round(float(x), digits)) for x in v) + ")"


def tight(v: np.ndarray, digits: int) -> str:
    """A vector in the fewest characters: no spaces, no trailing zeros, no minus on zero."""
    return "(" + ",".join(f"{round(float(x), digits) + 0.0:g}" for x in v) + ")"
