"""`mpc` for sun-blocking: a sampling model-predictive expert over the project's batched simulator.

At each decision it starts every row of a `sim.make_vec` batch of the scenario from the observed
state, replays what happens before its answer can act (its previous command held for the assumed
latency), then flies one candidate throttle per row for the rest of the decision interval and
through the next latency (the loop holds a command until the next answer arrives), and from there
to the episode's end the *station-keeping rule* (`station`, re-applied every `interval`: approach
the blocking point at a speed it can still brake from, then hold it), so that a candidate is
judged by where it leaves the blocker for the rest of the episode, not by a coast that drifts off
the point (a 40 s coast after one burn never reaches a point 2.6 km away, and a coast from the
point drifts away from it). Each row is scored by KSPDG's own objective, the predicted reward
integral from now to the episode's end (the model's `weighted_score`, sampled as KSPDG samples
it), less 1e-4 x the final distance to the blocking point [m] (a tie-break while every plan is out
of reach of the reward) and 0.05 x fuel [kg] (calm near the point, where the reward is flat). The candidates: a coast, the 26 cube-grid
directions at full and 0.25 throttle, and the station-keeping rule's own throttle; two more
rounds sample around the best so far (spread 0.2, then 0.05), and the best is flown, rounded to the
2 decimals a reply carries. The simulator is the model, so the thrust conversion, the nose
tracking the evader and the mass falling as propellant burns are predicted by the very code that
flies the episode.

What it assumes, and where that comes from (only what a KSPDG agent may know):
- the observation (the 18 floats of `SunBlockingGroup1Env.get_observation`, the Sun's direction
  among them);
- the published rules: E1's evader is passive, the reward and its 100 m viewing distance, no
  capture, the 240 s timeout;
- the vehicles' published figures (masses, thrusts, Isp); the blocker's mass as observed;
- its own operating conditions: a decision every `interval` (5 s), about `latency` (1 s) between
  the observation and its command taking effect, its previous command held meanwhile, the loop's
  KSPDG steps (`action_duration`).
It does not read the simulator's hidden state (the true latency of a run).
"""
from __future__ import annotations

import math
import time
import zlib
from typing import Any

import numpy as np

import sim
from agent.decision import INERTIAL, Command, OperatorDecision
from agent.games.base import LoopConditions, burn_in_steps
from agent.games.pe1.mpc import _unit_directions
from sim import constants as C
from sim.sb1.env import SUN, TARGET_VIEWING_DISTANCE


def station(obs: np.ndarray, hold: float = 5.0, brake: float = 0.4, top: float = 40.0,
            settle: float = 10.0) -> np.ndarray:
    """The station-keeping rule per row of (n, 18) observations: the inertial throttle that turns
    the velocity relative to the blocking point, over `hold` seconds, into a closing speed it can
    brake from at `brake` m/s^2 (at most `top` m/s; near the point, the distance over `settle`
    seconds), so that it comes to rest on the point."""
    r = obs[:, 9:12] + TARGET_VIEWING_DISTANCE * obs[:, SUN] - obs[:, 3:6]
    v = obs[:, 12:15] - obs[:, 6:9]  # the target's velocity relative to the own vessel
    d = np.linalg.norm(r, axis=1, keepdims=True)
    want = r / np.maximum(d, 1e-9) * np.minimum(np.minimum(top, np.sqrt(2.0 * brake * d)), d / settle)
    thr = (want + v) * (obs[:, 1:2] / (0.7 * C.THRUST_FORWARD * hold))
    n = np.linalg.norm(thr, axis=1, keepdims=True)
    return thr / np.maximum(n, 1.0)


class SB1Expert(LoopConditions):
    """Sampling MPC over `sim.make_vec` for sb1; decisions take tens of milliseconds on one core."""

    name = "mpc"

    def __init__(self, scenario: str | None = None, *, latency: float = 1.0, interval: float = 5.0,
                 magnitudes: tuple[float, ...] = (1.0, 0.25), refine: tuple[float, ...] = (0.2, 0.05),
                 samples: int = 20, fuel_weight: float = 0.05, distance_weight: float = 1e-4,
                 rollout_step: float = 5.0, action_duration: float | None = None,
                 episode_timeout: float = 240.0) -> None:
        self.latency, self.interval, self.refine, self.samples = latency, interval, refine, samples
        self.fuel_weight, self.distance_weight, self.rollout_step = fuel_weight, distance_weight, rollout_step
        self.action_duration, self.episode_timeout = action_duration, episode_timeout
        self.default_latency = latency
        self.roll_deg: float | None = None
        dirs = _unit_directions()
        self.directions = np.vstack([np.zeros(3)] + [m * dirs for m in magnitudes])
        self.scenario: str | None = None
        if scenario is not None:
            self.set_scenario(scenario)
        self.reset()

    def set_scenario(self, name: str) -> None:
        self.scenario = sim.sb1.lookup(name).name

    def reset(self) -> None:
        self.previous = (np.zeros(3), 0)
        self._envs: dict[tuple[Any, ...], Any] = {}

    def describe(self) -> dict[str, Any]:
        return {"policy": self.name, "scenario_model": self.scenario, "latency": self.latency,
                "interval": self.interval, "action_duration": self.action_duration,
                "candidates": len(self.directions) + 1, "refine": list(self.refine), "samples": self.samples}

    def predict(self, observation: np.ndarray, throttles: np.ndarray) -> dict[str, np.ndarray]:
        """Fly each throttle (inertial), then the station-keeping rule, in the model from `observation`."""
        if self.scenario is None:
            raise ValueError("SB1Expert needs the scenario it flies: SB1Expert('sb1_e1_i3') or set_scenario(name)")
        obs = np.asarray(observation, dtype=float)
        n = len(throttles)
        roll = {} if self.roll_deg is None else {"roll_deg": self.roll_deg}
        key = (self.scenario, n, self.roll_deg)
        env = self._envs.get(key)
        if env is None:
            env = self._envs[key] = sim.make_vec(self.scenario, n, autoreset_mode="disabled", parallel=False,
                                                 episode_timeout=1e6, **roll)
        env.config.pursuer_propellant = max(float(obs[2]), 0.0)  # the blocker's as observed
        o = env.reset(options={"epoch_offset": float(obs[0]), "pursuer_state": obs[3:9], "evader_state": obs[9:15]})[0]
        left = self.episode_timeout - float(obs[0])
        lat = min(self.latency, max(left, 0.0))
        zeros = np.zeros(n, int)
        act = {"burn_vec": np.zeros((n, 4)), "ref_frame": zeros + 1, "vec_type": zeros}

        def burn(throttle: np.ndarray, frame: int, seconds: float, step: float) -> np.ndarray:
            nonlocal o
            got = burn_in_steps(env, act, throttle, frame, seconds, step)
            o = o if got is None else got
            return o

        fine = self.action_duration or 0.4
        prev, frame = self.previous
        if lat > 0:
            burn(np.broadcast_to(prev, (n, 3)), frame, lat, fine)
        held = max(min(self.interval, left - lat), 0.0)
        burn(throttles, INERTIAL, held, fine)
        t = lat + held
        while left - t > 1e-9:
            seconds = min(self.interval, left - t)
            burn(station(o), INERTIAL, seconds, self.rollout_step)
            t += seconds
        integral = env._acc[:, 2].copy()  # the reward's trapezoid sum since this reset: KSPDG's score from now
        r = o[:, 9:12] + TARGET_VIEWING_DISTANCE * o[:, SUN] - o[:, 3:6]
        final = np.linalg.norm(r, axis=1)
        fuel = env._info[:, 4].copy()
        cost = -integral + self.distance_weight * final + self.fuel_weight * fuel
        return {"reward": integral, "final_distance": final, "fuel": fuel, "cost": cost}

    def plan(self, observation: np.ndarray) -> tuple[np.ndarray, dict[str, float]]:
        obs = np.asarray(observation, dtype=float)
        rng = np.random.default_rng(zlib.crc32(obs.tobytes()))
        cands = np.vstack([self.directions, station(obs[None])])
        best, best_cost, best_pred = None, math.inf, {}
        for spread in (None, *self.refine):
            if spread is not None:
                noise = rng.normal(0.0, spread, (self.samples - 1, 3))
                cands = np.vstack([best, np.clip(best[None] + noise, -1.0, 1.0)])
            cands = np.round(cands, 2)
            pred = self.predict(obs, cands)
            k = int(np.argmin(pred["cost"]))
            if pred["cost"][k] < best_cost:
                best, best_cost = cands[k].copy(), float(pred["cost"][k])
                best_pred = {key: float(v[k]) for key, v in pred.items()}
        return best, best_pred

    def decide(self, observation: np.ndarray) -> Any:
        start = time.perf_counter()
        throttle, pred = self.plan(observation)
        self.hold(throttle, INERTIAL)
        values = [float(x) + 0.0 for x in throttle]
        action = {"throttle": values, "predicted": {k: round(v, 3) for k, v in pred.items()}}
        return OperatorDecision(command=Command(tuple(values), INERTIAL), source="policy",
                                latency_s=time.perf_counter() - start, action=action)
