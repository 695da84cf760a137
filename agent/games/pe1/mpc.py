"""`mpc`: a sampling model-predictive expert that uses the project's own batched simulator as its model.

At each decision it starts every row of a small `sim.make_vec` batch (53 rows) from the observed
state, replays what happens before its answer can act (its previous command held for the assumed
latency), then flies one candidate throttle per row for the rest of the decision interval and
through the next latency (the loop holds a command until the next answer arrives), coasts to the
horizon (120 s; 60 s against E2's random evader, which punishes long plans; or the episode's end),
and scores each predicted trajectory by

    cost = closest distance [m] + 2 x relative speed there [m/s] + 0.2 x fuel of the burn [kg]
           + 0.1 x seconds until it        (fuel 0.1 against E2)

the closest distance taken over the coast after the candidate's hold ends (before that, every
candidate shares the present trend: a separation that one burn cannot reverse would make them all
tie at "now", and the cheapest, a coast, would win for ever). Candidates: a coast
and the 26 directions of a cube grid at full and 0.35 throttle; two more rounds sample 52
throttles around the best so far (spread 0.25, then 0.08), and the best of all three rounds is
flown, rounded to the 2 decimals a reply carries (so a demonstration's label is exactly the
command flown). The speed term makes it arrive slowly (a capture at 1-3 m/s rather than a 40 m/s
fly-through, which KSPDG's sampled metric reports farther than it passed and its score punishes). `discrete=True`
chooses among the paper's 27 vessel-frame key combinations instead (perform_action labels).
The simulator is the model, so the thrust conversion, the nose tracking the evader, the mass
falling as propellant burns and the evader's scripted reaction (E3's 200 m rule, E4's constant
thrust) are predicted by the very code that flies the episode.

What it assumes, and where that comes from (only what a KSPDG agent may know):
- the observation (the 15 floats of `PursuitEvadeGroup1Env.get_observation`);
- the published rules of the scenario it is told it flies (`set_episode`, called by the control
  loop, or the constructor): E1 passive; E2's random bursts are unknown draws, so it models the E2
  evader as coasting (their mean thrust is zero) and re-plans every decision; E3 fires full
  throttle along its orbit normal whenever the pursuer is within 200 m and 2,200 m control range;
  E4 thrusts 0.2 prograde from the start;
- the vehicles' published figures (masses, thrusts, Isp); the pursuer's mass as observed, the
  evader's as full (E4 burns 2.4% of it in 240 s; re-planning every decision absorbs that);
- its own operating conditions: a decision every `interval` (5 s), about `latency` (1 s) between
  the observation and its command taking effect, its previous command held meanwhile, the
  episode timeout (240 s).
It does not read the simulator's hidden state (E2's random stream, E3's switch hold, the true
latency of a run).
"""
from __future__ import annotations

import math
import time
import zlib
from typing import Any

import numpy as np

import sim
from agent.decision import Command, OperatorDecision
from agent.games.base import LoopConditions
from sim import observation as ob

# Look-ahead [s] and fuel weight [m/kg]; against E2's random evader shorter plans and less thrift
# (measured: 19/20 captures with 120 s or 0.2 m/kg there, 20/20 with these).
_HORIZON, _RANDOM_HORIZON = 120.0, 60.0
_FUEL_WEIGHT, _RANDOM_FUEL_WEIGHT = 0.2, 0.1

# Hermite samples per predicted segment; the best one is refined by the local straight-line minimum.
_SAMPLES = np.linspace(0.0, 1.0, 11)


def _unit_directions() -> np.ndarray:
    """The 26 directions of the cube grid {-1, 0, 1}^3 without the centre, normalised."""
    g = np.array([(x, y, z) for x in (-1, 0, 1) for y in (-1, 0, 1) for z in (-1, 0, 1) if (x, y, z) != (0, 0, 0)], float)
    return g / np.linalg.norm(g, axis=1, keepdims=True)


def _hermite_bases(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cubic Hermite basis (value, derivative) at fractions s, columns for p0, h w0, p1, h w1."""
    s2, s3 = s * s, s * s * s
    value = np.stack([2 * s3 - 3 * s2 + 1, s3 - 2 * s2 + s, -2 * s3 + 3 * s2, s3 - s2], axis=1)
    slope = np.stack([6 * s2 - 6 * s, 3 * s2 - 4 * s + 1, -6 * s2 + 6 * s, 3 * s2 - 2 * s], axis=1)
    return value, slope


_VALUE, _SLOPE = _hermite_bases(_SAMPLES)


def hermite_min(p0: np.ndarray, w0: np.ndarray, p1: np.ndarray, w1: np.ndarray,
                h: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Minimum distance on cubic Hermite segments of the relative position (batched, last axis 3).

    p, w are relative position and velocity at each segment's ends, h its duration.
    Returns (distance, fraction of the segment where it is, relative speed there).
    """
    hh = h[..., None, None]
    ends = np.stack([p0, hh[..., 0] * w0, p1, hh[..., 0] * w1], axis=-2)  # (..., 4, 3)
    pos = _VALUE @ ends  # (..., samples, 3)
    vel = (_SLOPE @ ends) / hh
    d2 = np.einsum("...k,...k->...", pos, pos)
    k = np.argmin(d2, axis=-1)
    pk = np.take_along_axis(pos, k[..., None, None], axis=-2)[..., 0, :]
    vk = np.take_along_axis(vel, k[..., None, None], axis=-2)[..., 0, :]
    # straight-line refinement around the best sample, within half a sample spacing either way
    vv = np.einsum("...k,...k->...", vk, vk)
    tau = np.where(vv > 0, -np.einsum("...k,...k->...", pk, vk) / np.where(vv > 0, vv, 1.0), 0.0)
    half = 0.5 * (_SAMPLES[1] - _SAMPLES[0]) * h
    tau = np.clip(tau, -half, half)
    best = pk + vk * tau[..., None]
    return np.linalg.norm(best, axis=-1), _SAMPLES[k] + tau / h, np.sqrt(vv)


class MPCPolicy(LoopConditions):
    """Sampling MPC over `sim.make_vec`; decisions take a few milliseconds on one core."""

    name = "mpc"

    def __init__(self, scenario: str | None = None, *, latency: float = 1.0, interval: float = 5.0,
                 horizon: float | None = None, coast_step: float = 5.0, speed_weight: float = 2.0,
                 fuel_weight: float | None = None, time_weight: float = 0.1,
                 magnitudes: tuple[float, ...] = (1.0, 0.35), refine: tuple[float, ...] = (0.25, 0.08),
                 discrete: bool = False, action_duration: float | None = None,
                 episode_timeout: float = 240.0) -> None:
        self.latency, self.interval, self.horizon, self.coast_step = latency, interval, horizon, coast_step
        self.speed_weight, self.refine = speed_weight, refine
        self.episode_timeout, self.fuel_weight, self.time_weight = episode_timeout, fuel_weight, time_weight
        self.discrete, self.action_duration = discrete, action_duration
        self.roll_deg: float | None = None  # the env's body-frame roll when the loop gives one; else the scenario's
        if discrete:  # the paper's perform_action: each body axis full on, full reverse or off
            self.coarse = np.array([(f, r, d) for f in (-1, 0, 1) for r in (-1, 0, 1) for d in (-1, 0, 1)], float)
            self.refine = ()
        else:
            dirs = _unit_directions()
            self.coarse = np.vstack([np.zeros(3)] + [m * dirs for m in magnitudes])
        self.frame = 0 if discrete else 1  # candidates' KSPDG ref_frame: body or inertial
        self.scenario: str | None = None
        self._model: str | None = None
        self._horizon = horizon or _HORIZON
        self._fuel_weight = _FUEL_WEIGHT if fuel_weight is None else fuel_weight
        self.default_latency = latency
        if scenario is not None:
            self.set_scenario(scenario)
        self.reset()

    def set_scenario(self, name: str) -> None:
        """The scenario the next episodes fly: its evader rules are part of the model (E2's draws
        are unknown, so its model is their mean, a coasting evader, looked at over a shorter horizon)."""
        sc = sim.scenarios.lookup(name)
        random = sc.evader_policy == 2
        self._model = f"pe1_e{1 if random else sc.evader_policy}_i{sc.initial_orbits}"
        self._horizon = self.horizon or (_RANDOM_HORIZON if random else _HORIZON)
        default = _RANDOM_FUEL_WEIGHT if random else _FUEL_WEIGHT
        self._fuel_weight = default if self.fuel_weight is None else self.fuel_weight
        self.scenario = name

    def reset(self) -> None:
        """A new episode: the command held before the first answer is a coast."""
        self.previous = (np.zeros(3), 0)  # (throttle, ref_frame) held until this decision acts

    def describe(self) -> dict[str, Any]:
        return {"policy": self.name, "scenario_model": self._model, "latency": self.latency,
                "interval": self.interval, "action_duration": self.action_duration, "horizon": self._horizon,
                "weights": {"speed": self.speed_weight, "fuel": self._fuel_weight, "time": self.time_weight},
                "candidates": len(self.coarse), "refine": list(self.refine), "discrete": self.discrete}

    # -- prediction ---------------------------------------------------------------------------

    def _model_env(self, observation: np.ndarray, rows: int) -> Any:
        """A batch of `rows` model episodes for one decision (the pursuer's mass as observed)."""
        if self._model is None:
            raise ValueError("MPCPolicy needs the scenario it flies: MPCPolicy('pe1_e3_i3') or set_scenario(name)")
        roll = {} if self.roll_deg is None else {"roll_deg": self.roll_deg}
        return sim.make_vec(self._model, rows, autoreset_mode="disabled", parallel=False, capture_dist=None,
                            episode_timeout=1e6, pursuer_propellant=max(float(observation[ob.PROPELLANT]), 0.0), **roll)

    def predict(self, observation: np.ndarray, throttles: np.ndarray, env: Any = None) -> dict[str, np.ndarray]:
        """Fly each throttle row (inertial; body when discrete) in the model from `observation`;
        the predicted closest approach per row.

        `env` may be a batch from `_model_env` with one row per throttle (reused between rounds).
        """
        obs = np.asarray(observation, dtype=float)
        n = len(throttles)
        env = env if env is not None else self._model_env(obs, n)
        o = env.reset(options={"pursuer_state": obs[3:9], "evader_state": obs[9:15]})[0]
        left = self.episode_timeout - float(obs[ob.TIME])
        lat = min(self.latency, max(left, 0.0))
        first = min(self.interval - lat, left - lat) if self.interval > lat else 0.0
        second = min(lat, left - lat - first)
        horizon = min(self._horizon, left)
        zeros = np.zeros(n, int)

        def burn(throttle: np.ndarray, frame: int, seconds: float) -> np.ndarray:
            """Hold `throttle` for `seconds` in the loop's KSPDG steps (each converts it to the body frame anew)."""
            act = {"burn_vec": np.c_[throttle, np.zeros(n)], "ref_frame": zeros + frame, "vec_type": zeros}
            step = self.action_duration or seconds
            done = 0.0
            while seconds - done > 1e-9:
                act["burn_vec"][:, 3] = min(step, seconds - done)
                out = env.step(act)[0]
                done += act["burn_vec"][0, 3]
            return out

        states = []
        prev, frame = self.previous
        if lat > 0:
            o = burn(np.broadcast_to(prev, (n, 3)), frame, lat)
        states.append(o)
        t = lat
        for seconds in (first, second):
            if seconds > 1e-9:
                states.append(burn(throttles, self.frame, seconds))
                t += seconds
        held = len(states) - 1  # segments during which the candidate is held
        coast = np.zeros((n, 4))
        while t < horizon - 1e-9:  # fine steps while near, twice as long beyond 40 s
            coast[:, 3] = min(self.coast_step * (1 if t < 40.0 else 2), horizon - t)
            states.append(env.step(coast)[0])
            t += coast[0, 3]
        S = np.stack(states)  # (segments + 1, n, 15)
        fuel = S[0, :, 1] - S[-1, :, 1]  # [kg] the candidate's burn
        p = S[..., 9:12] - S[..., 3:6]
        w = S[..., 12:15] - S[..., 6:9]
        if len(S) == 1:  # the episode ends before this answer can act: nothing left to choose
            return {"distance": np.linalg.norm(p[0], axis=-1), "speed": np.linalg.norm(w[0], axis=-1),
                    "time": S[0, :, 0], "fuel": np.zeros(n)}
        # The closest approach after the candidate's hold ends: until then the candidates share the
        # trajectory's trend (a separation one burn cannot reverse would make every one tie, and
        # the cheapest, a coast, win forever). If the episode ends first, the hold is all there is.
        first_seg = held if len(S) - 1 > held else 0
        S, p, w = S[first_seg:], p[first_seg:], w[first_seg:]
        h = S[1:, :, 0] - S[:-1, :, 0]
        d, frac, speed = hermite_min(p[:-1], w[:-1], p[1:], w[1:], np.maximum(h, 1e-9))
        seg = np.argmin(d, axis=0)
        cols = np.arange(n)
        return {"distance": d[seg, cols], "speed": speed[seg, cols],
                "time": S[seg, cols, 0] + frac[seg, cols] * h[seg, cols],  # model time starts at 0: from now
                "fuel": fuel}

    def cost(self, pred: dict[str, np.ndarray]) -> np.ndarray:
        """Lower is better: distance [m] plus speed, fuel and time at their weights (metres per unit)."""
        return (pred["distance"] + self.speed_weight * pred["speed"] + self._fuel_weight * pred["fuel"]
                + self.time_weight * pred["time"])

    # -- decision -----------------------------------------------------------------------------

    def plan(self, observation: np.ndarray) -> tuple[np.ndarray, dict[str, float]]:
        """The best throttle (inertial, rounded to the 2 decimals a reply carries; body-frame keys
        when discrete) and its prediction."""
        rng = np.random.default_rng(zlib.crc32(np.asarray(observation, dtype=float).tobytes()))
        cands = self.coarse
        n = len(cands)
        env = self._model_env(np.asarray(observation, dtype=float), n)
        best, best_cost, best_pred = None, math.inf, None
        for spread in (None, *self.refine):
            if spread is not None:
                noise = rng.normal(0.0, spread, (n - 1, 3))
                cands = np.vstack([best, np.clip(best[None] + noise, -1.0, 1.0)])
            cands = np.round(cands, 2)
            pred = self.predict(observation, cands, env)
            c = self.cost(pred)
            k = int(np.argmin(c))
            if c[k] < best_cost:
                best, best_cost = cands[k].copy(), float(c[k])
                best_pred = {key: float(v[k]) for key, v in pred.items()}
        return best, {"cost": best_cost, **(best_pred or {})}

    def decide(self, observation: np.ndarray) -> Any:
        start = time.perf_counter()
        throttle, pred = self.plan(observation)
        self.hold(throttle, self.frame)
        values = [float(x) + 0.0 for x in throttle]
        if self.discrete:
            action: dict[str, Any] = {k: names[int(np.sign(x))] for k, x, names in zip(("ft", "rt", "dt"), values, _KEYS)}
        else:
            action = {"throttle": values}
        action["predicted"] = {k: round(v, 3) for k, v in pred.items()}
        return OperatorDecision(command=Command(tuple(values), self.frame), source="policy",
                                latency_s=time.perf_counter() - start, action=action)


# perform_action's words for -1, 0, +1 on the body axes forward, right, down
_KEYS = ({-1: "backward", 0: "none", 1: "forward"}, {-1: "left", 0: "none", 1: "right"}, {-1: "up", 0: "none", 1: "down"})
