"""Lambert-targeting model-predictive control, the strongest SpaceGym baseline.

At every decision: propagate the evader on its coast orbit to candidate arrival times, solve
Lambert's problem from the pursuer's position to each (lamberthub's Izzo solver, a well-kept
implementation), score each transfer by departure plus arrival delta-v (fuel and speed at closest
approach, KSPDG's two costly terms), keep the best (with a little loyalty to the last plan's
arrival time so the plan does not chatter), and burn the departure delta-v over the next interval.
Re-planning every few seconds absorbs the evader's manoeuvres; that is the "MPC" part.
"""
from __future__ import annotations

import time
from typing import Any

import numpy as np

from agent.decision import BODY, Command, OperatorDecision
from sim import constants as C
from sim import frames
from sim import observation as ob
from sim.kepler import propagate

AXIS_THRUST = np.array([C.THRUST_FORWARD, C.THRUST_RIGHT, C.THRUST_DOWN])  # N per body axis (each symmetric)


def _solver() -> Any:
    from lamberthub import izzo2015

    return izzo2015


class LambertPolicy:
    """Re-planned Lambert intercept; decisions take milliseconds (the first compiles numba code)."""

    name = "lambert"

    def __init__(self, *, burn_time: float = 5.0, min_tof: float = 10.0, max_tof: float = 200.0,
                 tof_step: float = 5.0, arrival_weight: float = 1.0, loyalty: float = 0.05,
                 episode_timeout: float = 240.0) -> None:
        self.burn_time, self.min_tof, self.max_tof, self.tof_step = burn_time, min_tof, max_tof, tof_step
        self.arrival_weight, self.loyalty, self.episode_timeout = arrival_weight, loyalty, episode_timeout
        self.izzo = _solver()
        self.roll_deg = frames.DEFAULT_ROLL_DEG  # the scenario's, set by the control loop
        self._warm_up()
        self.reset()

    def _warm_up(self) -> None:
        """Compile the solver now, so its seconds of JIT are not charged to the first decision."""
        r1 = np.array([750000.0, 0.0, 0.0])
        r2 = np.array([749000.0, 40000.0, 0.0])
        self.izzo(C.MU_KERBIN, r1, r2, 20.0)

    def reset(self) -> None:
        self.arrival: float | None = None  # mission time the current plan meets the evader

    def describe(self) -> dict[str, Any]:
        return {"policy": self.name, "solver": "lamberthub.izzo2015", "burn_time": self.burn_time,
                "tof": [self.min_tof, self.max_tof, self.tof_step]}

    def target(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Position and velocity of what to intercept, coasting: the evader (other games override)."""
        return obs[ob.EVADER_POS], obs[ob.EVADER_VEL]

    def plan(self, observation: np.ndarray) -> tuple[np.ndarray, float] | None:
        """Best departure delta-v [m/s] and its arrival time, or None when no transfer is worth it."""
        obs = np.asarray(observation, dtype=float)
        t = float(obs[ob.TIME])
        r_p, v_p = obs[ob.PURSUER_POS], obs[ob.PURSUER_VEL]
        r_e, v_e = self.target(obs)
        latest = min(self.max_tof, self.episode_timeout - t)
        tofs = list(np.arange(self.min_tof, latest + 1e-9, self.tof_step))
        if self.arrival is not None and self.min_tof <= self.arrival - t <= latest:
            tofs.append(self.arrival - t)
        if not tofs:
            return None
        tofs_arr = np.asarray(tofs)
        r_t, v_t = propagate(np.broadcast_to(r_e, (len(tofs), 3)), np.broadcast_to(v_e, (len(tofs), 3)), tofs_arr)
        best: tuple[float, np.ndarray, float] | None = None
        for i, tof in enumerate(tofs_arr):
            try:
                v1, v2 = self.izzo(C.MU_KERBIN, r_p, r_t[i], float(tof))
            except Exception:  # no solution for this geometry (e.g. a 180-degree transfer)
                continue
            dv1 = np.asarray(v1) - v_p
            cost = float(np.linalg.norm(dv1) + self.arrival_weight * np.linalg.norm(v_t[i] - np.asarray(v2)))
            if self.arrival is not None and abs(t + tof - self.arrival) < 1e-6:
                cost *= 1.0 - self.loyalty
            if np.isfinite(cost) and (best is None or cost < best[0]):
                best = (cost, dv1, t + float(tof))
        if best is None:
            return None
        return best[1], best[2]

    def decide(self, observation: np.ndarray) -> Any:
        start = time.perf_counter()
        obs = np.asarray(observation, dtype=float)
        planned = self.plan(obs)
        if planned is None:
            self.arrival = None
            throttle = np.zeros(3)
            dv = np.zeros(3)
        else:
            dv, self.arrival = planned
            axes = frames.body_axes(obs[ob.PURSUER_POS], obs[ob.PURSUER_VEL], obs[ob.EVADER_POS], self.roll_deg)
            force_body = frames.to_body(dv * float(obs[ob.MASS]) / self.burn_time, axes)
            throttle = force_body / AXIS_THRUST
            peak = float(np.max(np.abs(throttle)))
            if peak > 1.0:
                throttle = throttle / peak  # keep the direction, saturate the largest axis
        return OperatorDecision(
            command=Command(tuple(float(x) for x in throttle), BODY), source="policy",
            latency_s=time.perf_counter() - start,
            action={"throttle": [float(x) for x in throttle], "frame": "body", "delta_v": [float(x) for x in dv],
                    "arrival_time": self.arrival})
