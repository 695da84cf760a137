"""Sun-blocking (sb1): the operator flies the blocker to the point between the Sun and the evader.

The point to hold is the *blocking point*, ``target_viewing_distance`` (100 m) from the evader on
the Sun's side: there KSPDG's reward is +1. The augmented observation gives the Sun-evader
geometry (the angle at the evader between the Sun and the blocker, the reward now), the blocking
point's relative position and the closest approach to it if the blocker coasts, and a "hold"
throttle that cancels the relative velocity while closing the offset in about 10 s. The
hand-written replies (`agent/games/sb1/fewshot.toml`) approach, intercept and brake as the paper's
do, then hold. The system prompt states the goal and KSPDG's score (the reward integral, higher is
better).

Baselines: `naive` (full throttle toward the blocking point), `predictive` (the replies' latest
rule at every decision) and `lambert` (the pe1 Lambert-MPC aimed at the blocking point, arriving
with the evader's velocity); `mpc`, the expert (`agent.games.sb1.expert`: sampling MPC over the
batched simulator, on the reward integral).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from agent.fewshot import FewShotSchedule, load_responses
from agent.decision import INERTIAL, Command, OperatorDecision
from agent.games.base import POLICIES, Approach, Game, metric, tight, unit, vec
from agent.games.pe1.lambert import LambertPolicy
from agent.games.pe1.policies import PredictivePolicy
from sim import constants as C
from sim import predict
from sim.sb1.env import REWARD_DECAY_COEF, SUN, TARGET_VIEWING_DISTANCE

STYLES = ("raw", "verbose", "compact")
HOLD_TIME = 10.0  # [s] the hold throttle closes the offset to the blocking point over about this long

SYSTEM = (
    "You operate as an autonomous agent controlling a spacecraft, the blocker, in Kerbal Space "
    "Program's sun-blocking game. Your spacecraft and an evader orbit the planet Kerbin; the evader "
    "does not manoeuvre. Your goal is to shade the evader: stay between the Sun and the evader, 100 m "
    "from the evader on the Sun's side, the blocking point. At every moment the reward is "
    "-cos(angle between the directions from you to the evader and from you to the Sun) times "
    "exp(-0.00001 (distance to the evader [m] - 100)^2): +1 at the blocking point, -1 with the evader "
    "between you and the Sun, about 0 beyond 1 km. The score is the reward summed over time, higher is "
    "better, for 240 s. About every 5 seconds you receive an observation with positions [m] and "
    "velocities [m/s] given as (x,y,z) in the planet's inertial reference frame. Reply by calling "
    "apply_throttle with a throttle (x,y,z) in that frame, each value between -1 and 1; the throttle is "
    "applied until the next observation."
)
COMPACT_LEGEND = (
    " Observation fields: t mission time [s]; r the reward now; sun the angle [deg] at the evader "
    "between the Sun and you (0 is ideal); b distance to the blocking point [m]; u direction to "
    "accelerate to approach it; v relative velocity, yours minus the evader's [m/s]; then the closest "
    "approach to the blocking point if you coast: its time from now [s], distance b1 [m] and direction "
    "u1; hold: the throttle that holds the blocking point."
)


@dataclass(frozen=True)
class Features(Approach):
    """Derived state at one decision; the target (`relative`, `closest`, `u`, `u1`, `t1`) is the
    blocking point."""

    time: float
    mass: float
    propellant: float
    pursuer_position: np.ndarray
    pursuer_velocity: np.ndarray
    evader_position: np.ndarray
    evader_velocity: np.ndarray
    sun: np.ndarray  # unit vector toward the Sun
    closest: predict.ClosestApproach  # to the blocking point, moving with the evader, if nobody thrusts

    @property
    def blocking_point(self) -> np.ndarray:
        return self.evader_position + TARGET_VIEWING_DISTANCE * self.sun

    @property
    def relative(self) -> np.ndarray:
        """Blocking point minus blocker."""
        return self.blocking_point - self.pursuer_position

    @property
    def v_rel_paper(self) -> np.ndarray:
        """Blocker velocity minus the evader's."""
        return self.pursuer_velocity - self.evader_velocity

    @property
    def evader_distance(self) -> float:
        return float(np.linalg.norm(self.evader_position - self.pursuer_position))

    @property
    def sun_angle(self) -> float:
        """Degrees, at the evader, between the Sun and the blocker (0 when the blocker shades it)."""
        return math.degrees(math.acos(float(np.clip(np.dot(unit(self.pursuer_position - self.evader_position), self.sun), -1, 1))))

    @property
    def reward(self) -> float:
        """KSPDG's reward now (the Sun's direction from the observation: 5e-5 rad from exact)."""
        d = self.evader_distance
        if d == 0.0:
            return 0.0
        e = (self.evader_position - self.pursuer_position) / d
        return float(-np.dot(e, self.sun) * math.exp(-REWARD_DECAY_COEF * (d - TARGET_VIEWING_DISTANCE) ** 2))

    @property
    def hold(self) -> np.ndarray:
        """Throttle that cancels the relative velocity and closes the offset in about HOLD_TIME."""
        dv = self.relative / HOLD_TIME - self.v_rel_paper
        t = dv / (HOLD_TIME * C.THRUST_FORWARD / self.mass)
        n = float(np.linalg.norm(t))
        return t / n if n > 1.0 else t

    def directions(self) -> dict[str, np.ndarray]:
        return {"u": self.u, "u1": self.u1, "v_rel": unit(self.v_rel_paper), "hold": self.hold}

    def value(self, name: str) -> float:
        return {"t1": self.t1_ahead, "distance": self.distance}[name]


BASIS = ("u", "u1", "v_rel", "hold")
QUANTITIES = ("t1", "distance")


def observe(observation: np.ndarray, horizon: float = 300.0, roll_deg: float | None = None) -> Features:
    """Everything a strategy or rule reads, from an 18-float KSPDG sb1 observation.

    Every quantity is inertial, so `roll_deg` (the body frame's, passed to every game alike) is unused."""
    o = np.asarray(observation, dtype=float)
    if o.shape != (18,):
        raise ValueError(f"an sb1 observation has 18 numbers, got shape {o.shape}")
    rp, vp, re, ve, sun = o[3:6], o[6:9], o[9:12], o[12:15], o[SUN]
    block = re + TARGET_VIEWING_DISTANCE * sun
    ca = predict.closest_approach(rp, vp, block, ve, horizon=horizon)
    return Features(float(o[0]), float(o[1]), float(o[2]), rp, vp, re, ve, sun, ca)


# ---- what the model reads ---------------------------------------------------------------------------


def system_prompt(strategy: Any, instructions: str | None = None) -> str:
    text = SYSTEM + (COMPACT_LEGEND if strategy.style == "compact" else "")
    return text + (" " + instructions if instructions else "")


def raw_observation(f: Features) -> str:
    return "\n".join([
        f"Elapsed Time: {f.time:.2f} [s]",
        f"blocker mass: {f.mass:.1f} [kg]",
        f"blocker propellant: {f.propellant:.1f} [units]",
        f"blocker position (x,y,z): {vec(f.pursuer_position, 1)} [m]",
        f"blocker velocity (x,y,z): {vec(f.pursuer_velocity, 2)} [m/s]",
        f"evader position (x,y,z): {vec(f.evader_position, 1)} [m]",
        f"evader velocity (x,y,z): {vec(f.evader_velocity, 2)} [m/s]",
        f"direction to the Sun (x,y,z): {vec(f.sun, 4)}",
    ])


def verbose_observation(f: Features) -> str:
    ca = f.closest
    return "\n".join([
        f"Elapsed Time: {f.time:.2f} [s]",
        "Current state:",
        f"reward now: {f.reward:.3f}",
        f"distance to the evader: {f.evader_distance:.1f} [m]; angle at the evader between the Sun and you: {f.sun_angle:.1f} [deg]",
        f"blocking point (100 m from the evader towards the Sun) (x,y,z): {vec(f.blocking_point, 1)} [m]",
        f"relative position (blocker position minus blocking point): {vec(-f.relative, 1)} [m]",
        f"distance to the blocking point: {f.distance:.1f} [m]",
        f"direction to accelerate to approach the blocking point: {vec(f.u, 2)}",
        f"relative velocity (blocker velocity minus evader velocity): {vec(f.v_rel_paper, 2)} [m/s]",
        "If you stop accelerating, this will be the simulated closest approach to the blocking point "
        f"(happens at time {f.t1:.0f}s):",
        f"distance at closest approach: {float(ca.distance):.1f} [m]",
        f"direction to accelerate to approach the blocking point at closest approach: {vec(f.u1, 2)}",
        f"throttle that holds the blocking point: {vec(f.hold, 2)}",
    ])


def compact_observation(f: Features) -> str:
    return (
        f"t {f.time:.0f}; r {f.reward:.2f}; sun {f.sun_angle:.0f}; b {f.distance:.0f}; u {tight(f.u, 2)}; "
        f"v {tight(f.v_rel_paper, 1)}; closest in {f.t1:.0f}s: b1 {float(f.closest.distance):.0f}, "
        f"u1 {tight(f.u1, 2)}; hold {tight(f.hold, 2)}"
    )


def user_message(strategy: Any, f: Features, first: bool) -> str:
    return {"raw": raw_observation, "verbose": verbose_observation, "compact": compact_observation}[strategy.style](f)


# ---- tables -----------------------------------------------------------------------------------------

TABLE = (
    ("reward integral", lambda r: f"{metric(r, 'weighted_score'):.2f}"),
    ("min reward", lambda r: f"{metric(r, 'min_reward'):.3f}"),
    ("max reward", lambda r: f"{metric(r, 'max_reward'):.3f}"),
    ("fuel [kg]", lambda r: f"{metric(r, 'pursuer_fuel_usage'):.1f}"),
)
REPORT_COLUMNS = (
    ("score_best", "reward integral best"), ("score_avg", "reward integral avg"),
    ("min_reward", "min reward avg"), ("fuel", "fuel [kg]"),
)


def summarise(results: list[dict[str, Any]]) -> dict[str, Any]:
    """The report's sb1 columns over one subject's episodes (the integral: higher is better)."""
    score = np.array([metric(r, "weighted_score") for r in results])
    short = np.array([float(r["mission_time"]) - metric(r, "weighted_score") for r in results])
    return {"score_best": float(score.max()), "score_avg": float(score.mean()),
            "min_reward": float(np.mean([metric(r, "min_reward") for r in results])),
            "fuel": float(np.mean([metric(r, "pursuer_fuel_usage") for r in results])),
            "best": float(short.min()), "avg": float(short.mean()), "std": float(short.std(ddof=1)) if len(short) > 1 else 0.0}


def status(o: np.ndarray) -> str:
    f = observe(o, horizon=1.0)
    return f"blocking point {f.distance:8.1f} m | reward {f.reward:+.3f}"


# ---- baselines ----------------------------------------------------------------------------------------

def fewshot() -> FewShotSchedule:
    responses = load_responses(basis=BASIS, quantities=QUANTITIES, packaged="games/sb1/fewshot.toml")
    return FewShotSchedule(responses, ordered=True)  # stages: once holding, never approach again


class NaiveBlocker:
    """Full throttle toward the blocking point at every decision (pe1's naive, aimed at the point)."""

    name = "naive"

    def reset(self) -> None:
        """Stateless."""

    def describe(self) -> dict[str, Any]:
        return {"policy": self.name}

    def decide(self, observation: np.ndarray) -> Any:
        start = time.perf_counter()
        o = np.asarray(observation, dtype=float)
        u = unit(o[9:12] + TARGET_VIEWING_DISTANCE * o[SUN] - o[3:6])
        return OperatorDecision(command=Command(tuple(float(x) for x in u), INERTIAL), source="policy",
                                latency_s=time.perf_counter() - start, action={"throttle": [float(x) for x in u]})


class LambertBlocker(LambertPolicy):
    """The Lambert-MPC whose target is the blocking point, moving with the evader."""

    def target(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return obs[9:12] + TARGET_VIEWING_DISTANCE * obs[SUN], obs[12:15]


def make_policy(name: str, **options: Any) -> Any:
    """`naive`, `predictive`, `lambert` or `mpc` for sb1."""
    if name == "naive":
        return NaiveBlocker()
    if name == "predictive":
        return PredictivePolicy(fewshot(), observe=observe, **options)
    if name == "lambert":
        return LambertBlocker(**options)
    if name == "mpc":
        from agent.games.sb1.expert import SB1Expert

        return SB1Expert(**options)
    raise ValueError(f"unknown policy {name!r}; choose from {', '.join(POLICIES)}")


GAME = Game(
    name="sb1", observe=observe, system_prompt=system_prompt, user_message=user_message, fewshot=fewshot,
    make_policy=make_policy, styles=STYLES, status=status, table=TABLE, report_columns=REPORT_COLUMNS,
    summarise=summarise, primary=("avg", "seconds of blocking missed (final mission time - reward integral)"),
)
