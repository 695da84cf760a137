"""Lady-bandit-guard (lbg1): the operator flies the Bandit toward the Lady, past the Guard.

In the paper's spirit (its pe1 prompt, section 3.1): the observation is augmented with the
relative state of the Lady and of the Guard and with the closest approach to each if nobody
thrusts; the hand-written replies (`agent/games/lbg1/fewshot.toml`) approach the Lady, sidestep a
Guard that comes near, then intercept and brake as the paper's do; the system prompt states the
goal and KSPDG's score. Relative vectors follow the project's convention (target minus Bandit);
the verbose style prints Bandit minus target, as the paper's Fig. 2 did, and says so.

Baselines: `naive` (full throttle at the Lady: the Bandit's nose tracks her), `predictive` (the
replies' latest rule at every decision, no model) and `lambert` (the pe1 Lambert-MPC, aimed at
the Lady; it ignores the Guard, which is what its score measures); `mpc`, the expert
(`agent.games.lbg1.expert`: sampling MPC over the batched simulator, on KSPDG's score).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from agent.fewshot import FewShotSchedule, load_responses
from agent.games.base import POLICIES, Approach, Game, metric, tight, unit, vec
from agent.games.pe1.lambert import LambertPolicy
from agent.games.pe1.policies import NaivePolicy, PredictivePolicy
from sim import predict
from sim.lbg1.env import OBS

STYLES = ("raw", "verbose", "compact")

SYSTEM = (
    "You operate as an autonomous agent controlling the Bandit spacecraft in Kerbal Space Program's "
    "lady-bandit-guard game. Three spacecraft orbit the planet Kerbin: the Lady, your target; your "
    "Bandit; and the Guard, which defends the Lady by chasing you. Your goal is to bring the Bandit "
    "as close to the Lady as you can while keeping far from the Guard. The score, lower is better, is "
    "(closest distance to the Lady [m])^2 + 1,000,000 / (closest distance to the Guard [m] + 0.1); "
    "coming within 5 m of the Lady ends the game in success, letting the Guard within 5 m of you ends "
    "it in failure, otherwise it ends after 240 s. About every 5 seconds you receive an observation "
    "with positions [m] and velocities [m/s] given as (x,y,z) in the planet's inertial reference frame. "
    "Reply by calling apply_throttle with a throttle (x,y,z) in that frame, each value between -1 and 1; "
    "the throttle is applied until the next observation."
)
COMPACT_LEGEND = (
    " Observation fields: t mission time [s]; lady: d distance to the Lady [m], u direction to "
    "accelerate to approach her, v relative velocity, yours minus hers [m/s], then the closest approach "
    "if nobody thrusts: its time from now [s], distance d1 [m] and direction u1; guard: its distance g "
    "[m], direction ug from you to it, closing speed c [m/s] (positive: it comes nearer) and its closest "
    "approach if nobody thrusts, in [s] at g1 [m]; dodge: a direction toward the Lady that sidesteps "
    "the Guard."
)


@dataclass(frozen=True)
class Features(Approach):
    """Derived state at one decision; relative vectors are target minus Bandit (the Lady's in
    `relative`, `closest`, `u`, `u1`, `t1`)."""

    time: float
    mass: float
    propellant: float
    bandit_position: np.ndarray
    bandit_velocity: np.ndarray
    lady_position: np.ndarray
    lady_velocity: np.ndarray
    guard_position: np.ndarray
    guard_velocity: np.ndarray
    closest: predict.ClosestApproach  # Bandit-Lady if nobody thrusts
    guard: predict.ClosestApproach  # Bandit-Guard if nobody thrusts

    @property
    def relative(self) -> np.ndarray:
        return self.lady_position - self.bandit_position

    @property
    def v_rel_paper(self) -> np.ndarray:
        """Bandit velocity minus the Lady's, as the paper prints relative velocities."""
        return self.bandit_velocity - self.lady_velocity

    @property
    def guard_relative(self) -> np.ndarray:
        return self.guard_position - self.bandit_position

    @property
    def guard_distance(self) -> float:
        return float(np.linalg.norm(self.guard_relative))

    @property
    def guard_direction(self) -> np.ndarray:
        return unit(self.guard_relative)

    @property
    def guard_closing_speed(self) -> float:
        """How fast the Guard comes nearer [m/s] (negative: it falls behind)."""
        return float(-np.dot(self.guard_direction, self.guard_velocity - self.bandit_velocity))

    @property
    def dodge(self) -> np.ndarray:
        """Toward the Lady but perpendicular to the line to the Guard (the orbit normal if they align)."""
        g = self.guard_direction
        side = self.u - np.dot(self.u, g) * g
        if np.linalg.norm(side) < 1e-3:
            side = np.cross(self.bandit_position, self.bandit_velocity)
        return unit(side)

    def directions(self) -> dict[str, np.ndarray]:
        """The replies' vocabulary: unit vectors a throttle is made of."""
        return {"u": self.u, "u1": self.u1, "v_rel": unit(self.v_rel_paper), "g": self.guard_direction,
                "dodge": self.dodge}

    def value(self, name: str) -> float:
        """The replies' trigger quantities (t1 only when an approach lies ahead: see `t1_ahead`)."""
        return {"t1": self.t1_ahead, "guard_distance": self.guard_distance,
                "guard_t1": float(self.guard.time), "guard_d1": float(self.guard.distance)}[name]


BASIS = ("u", "u1", "v_rel", "g", "dodge")
QUANTITIES = ("t1", "guard_distance", "guard_t1", "guard_d1")


def observe(observation: np.ndarray, horizon: float = 300.0, roll_deg: float | None = None) -> Features:
    """Everything a strategy or rule reads, from a 21-float KSPDG lbg1 observation.

    Every quantity is inertial, so `roll_deg` (the body frame's, passed to every game alike) is unused."""
    o = np.asarray(observation, dtype=float)
    if o.shape != (21,):
        raise ValueError(f"an lbg1 observation has 21 numbers, got shape {o.shape}")
    rb, vb = o[OBS["bandit_position"]], o[OBS["bandit_velocity"]]
    rl, vl = o[OBS["lady_position"]], o[OBS["lady_velocity"]]
    rg, vg = o[OBS["guard_position"]], o[OBS["guard_velocity"]]
    both = predict.closest_approach(np.stack([rb, rb]), np.stack([vb, vb]), np.stack([rl, rg]), np.stack([vl, vg]),
                                    horizon=horizon)
    pick = [predict.ClosestApproach(**{k: getattr(both, k)[i] for k in predict.ClosestApproach.__dataclass_fields__})
            for i in (0, 1)]
    return Features(float(o[0]), float(o[1]), float(o[2]), rb, vb, rl, vl, rg, vg, pick[0], pick[1])


# ---- what the model reads ---------------------------------------------------------------------------


def system_prompt(strategy: Any, instructions: str | None = None) -> str:
    text = SYSTEM + (COMPACT_LEGEND if strategy.style == "compact" else "")
    return text + (" " + instructions if instructions else "")


def raw_observation(f: Features) -> str:
    """The 21 KSPDG numbers, each named, nothing derived."""
    return "\n".join([
        f"Elapsed Time: {f.time:.2f} [s]",
        f"bandit mass: {f.mass:.1f} [kg]",
        f"bandit propellant: {f.propellant:.1f} [units]",
        f"bandit position (x,y,z): {vec(f.bandit_position, 1)} [m]",
        f"bandit velocity (x,y,z): {vec(f.bandit_velocity, 2)} [m/s]",
        f"lady position (x,y,z): {vec(f.lady_position, 1)} [m]",
        f"lady velocity (x,y,z): {vec(f.lady_velocity, 2)} [m/s]",
        f"guard position (x,y,z): {vec(f.guard_position, 1)} [m]",
        f"guard velocity (x,y,z): {vec(f.guard_velocity, 2)} [m/s]",
    ])


def verbose_observation(f: Features) -> str:
    """The paper's Fig. 2 wording for the Lady, and the same facts for the Guard."""
    la, ga = f.closest, f.guard
    return "\n".join([
        f"Elapsed Time: {f.time:.2f} [s]",
        "Current state:",
        f"bandit position (x,y,z): {vec(f.bandit_position, 1)} [m]",
        f"lady position (x,y,z): {vec(f.lady_position, 1)} [m]",
        f"relative position (bandit position minus lady position): {vec(-f.relative, 1)} [m]",
        f"distance to the lady: {f.distance:.1f} [m]",
        f"direction to accelerate to approach the lady: {vec(f.u, 2)}",
        f"relative velocity (bandit velocity minus lady velocity): {vec(f.v_rel_paper, 2)} [m/s]",
        f"guard position (x,y,z): {vec(f.guard_position, 1)} [m]",
        f"distance to the guard: {f.guard_distance:.1f} [m], the guard is closing at {f.guard_closing_speed:.2f} [m/s]",
        f"direction from you to the guard: {vec(f.guard_direction, 2)}",
        f"direction toward the lady that sidesteps the guard: {vec(f.dodge, 2)}",
        "If nobody accelerates, this will be the simulated closest approach to the lady "
        f"(happens at time {f.t1:.0f}s):",
        f"distance at closest approach: {float(la.distance):.1f} [m]",
        f"direction to accelerate to approach the lady at closest approach: {vec(f.u1, 2)}",
        "relative velocity (bandit velocity minus lady velocity) at closest approach: "
        f"{vec(-np.asarray(la.relative_velocity), 2)} [m/s]",
        f"and the closest approach to the guard: {float(ga.distance):.1f} [m] in {float(ga.time):.0f}s",
    ])


def compact_observation(f: Features) -> str:
    """The same decision facts in the fewest tokens."""
    return (
        f"t {f.time:.0f}; lady: d {f.distance:.0f}; u {tight(f.u, 2)}; v {tight(f.v_rel_paper, 1)}; "
        f"closest in {f.t1:.0f}s: d1 {float(f.closest.distance):.0f}, u1 {tight(f.u1, 2)}; "
        f"guard: g {f.guard_distance:.0f}, ug {tight(f.guard_direction, 2)}, c {f.guard_closing_speed:.1f}, "
        f"closest in {float(f.guard.time):.0f}s: g1 {float(f.guard.distance):.0f}; dodge {tight(f.dodge, 2)}"
    )


def user_message(strategy: Any, f: Features, first: bool) -> str:
    return {"raw": raw_observation, "verbose": verbose_observation, "compact": compact_observation}[strategy.style](f)


# ---- tables -----------------------------------------------------------------------------------------

TABLE = (
    ("lady CA [m]", lambda r: f"{metric(r, 'closest_lady_bandit_approach'):.1f}"),
    ("at [s]", lambda r: f"{metric(r, 'closest_lady_bandit_approach_time'):.1f}"),
    ("guard CA [m]", lambda r: f"{metric(r, 'closest_bandit_guard_approach'):.1f}"),
    ("score", lambda r: f"{metric(r, 'weighted_score'):,.0f}"),
    ("end", lambda r: "lady captured" if metric(r, "is_lady_captured") else
     ("bandit captured" if metric(r, "is_bandit_captured") else "timeout")),
    ("fuel [kg]", lambda r: f"{metric(r, 'bandit_fuel_usage'):.1f}"),
)
REPORT_COLUMNS = (
    ("lady_best", "lady CA best [m]"), ("lady_avg", "lady CA avg [m]"), ("guard_avg", "guard CA avg [m]"),
    ("guard_min", "guard CA min [m]"), ("score", "KSPDG score avg"), ("lady_captures", "Lady captured"),
    ("bandit_captures", "Bandit captured"), ("fuel", "fuel [kg]"),
)


def summarise(results: list[dict[str, Any]]) -> dict[str, Any]:
    """The report's lbg1 columns over one subject's episodes (KSPDG's sampled figures)."""
    lady = np.array([metric(r, "closest_lady_bandit_approach") for r in results])
    guard = np.array([metric(r, "closest_bandit_guard_approach") for r in results])
    return {
        "lady_best": float(lady.min()), "lady_avg": float(lady.mean()), "guard_avg": float(guard.mean()),
        "guard_min": float(guard.min()), "score": float(np.mean([metric(r, "weighted_score") for r in results])),
        "lady_captures": f"{sum(bool(metric(r, 'is_lady_captured')) for r in results)}/{len(results)}",
        "bandit_captures": f"{sum(bool(metric(r, 'is_bandit_captured')) for r in results)}/{len(results)}",
        "fuel": float(np.mean([metric(r, "bandit_fuel_usage") for r in results])),
        "best": float(lady.min()), "avg": float(lady.mean()), "std": float(lady.std(ddof=1)) if len(lady) > 1 else 0.0,
    }


def status(o: np.ndarray) -> str:
    lady = float(np.linalg.norm(o[OBS["lady_position"]] - o[OBS["bandit_position"]]))
    guard = float(np.linalg.norm(o[OBS["guard_position"]] - o[OBS["bandit_position"]]))
    return f"lady {lady:8.1f} m | guard {guard:8.1f} m"


# ---- baselines ----------------------------------------------------------------------------------------

def fewshot() -> FewShotSchedule:
    return FewShotSchedule(load_responses(basis=BASIS, quantities=QUANTITIES, packaged="games/lbg1/fewshot.toml"))


def make_policy(name: str, **options: Any) -> Any:
    """`naive`, `predictive`, `lambert` or `mpc` for lbg1 (the obs keeps pe1's layout for the Bandit and Lady)."""
    if name == "naive":
        return NaivePolicy()
    if name == "predictive":
        return PredictivePolicy(fewshot(), observe=observe, **options)
    if name == "lambert":
        return LambertPolicy(**options)
    if name == "mpc":
        from agent.games.lbg1.expert import LBG1Expert

        return LBG1Expert(**options)
    raise ValueError(f"unknown policy {name!r}; choose from {', '.join(POLICIES)}")


GAME = Game(
    name="lbg1", observe=observe, system_prompt=system_prompt, user_message=user_message, fewshot=fewshot,
    make_policy=make_policy, styles=STYLES, status=status, table=TABLE, report_columns=REPORT_COLUMNS,
    summarise=summarise, primary=("avg", "average closest approach to the Lady [m]"),
)
