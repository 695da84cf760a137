"""`mpc` for lady-bandit-guard: a sampling model-predictive expert over the project's batched simulator.

At each decision it starts every row of a `sim.make_vec` batch of the scenario from the observed
state, replays what happens before its answer can act (its previous command held for the assumed
latency), then flies one candidate throttle per row for the rest of the decision interval and
through the next latency (the loop holds a command until the next answer arrives), and from there
to the episode's end the *homing rule* (`home`, re-applied every 10 s: close on the Lady at a
speed that grows with range, sidestepping across the line of sight while the Guard is nearer than
she is and within 1 km), so that a candidate is judged by where it leaves the Bandit for the rest
of the episode: a coast after one burn cannot foresee that a detour round the Guard is bent back
onto the Lady later (measured: myopic plans pass the Guard at ~110 m, score ~7,500-9,000 on LG0;
with the rollout they go round it, ~1,540). Each row is scored by KSPDG's own objective,

    cost = d_Lady^2 + 1e6 / (d_Guard + 0.1)  (+ 0.1 x fuel of the plan [kg], to break ties)

with d_Lady and d_Guard the smaller of the minima already observed this episode and the minima of
the predicted trajectory (the kernel's continuous minima, so a capture ends a row at 5 m). The
candidates: a coast, the 26 cube-grid directions at full throttle and the homing rule's own
throttle; a second round samples 16 throttles around the best (spread 0.3), and the best of both
is flown, rounded to the 2 decimals a reply carries (`second_stage=True` adds a second explicit
burn to each plan; `magnitudes`, `refine`, `samples` widen the search at the cost of time). The
simulator is the model, so the Bandit's nose tracking the Lady, the mass falling as propellant
burns, the Guard's heuristic pursuit (LG1, LG2) and the Lady's evasive burn (LG2) are predicted by
the very code that flies the episode.

What it assumes, and where that comes from (only what a KSPDG agent may know):
- the observation (the 21 floats of `LadyBanditGuardGroup1Env.get_observation`), and the minima
  of the distances it has itself observed this episode (its score so far);
- the published rules of the scenario it is told it flies (`set_episode`, called by the control
  loop, or the constructor): LG0 passive; LG1's Guard heuristic (zero-out, turn, direct burn,
  coast: KSPDG's `LBG1_LG1_ParentEnv`); LG2's Lady dodges 10 s after min(Lady-Bandit,
  Bandit-Guard) < 500 m, along her orbit normal or anti-normal with even odds, so before her burn
  each plan is flown both ways and scored by the mean. Their phases are not observed: the policy
  estimates them with a one-row shadow of the game, flown from the last observation to this one
  with the commands it held (at the assumed latency), and corrects the Lady's from what it sees
  (her velocity off her coast orbit by > 1 m/s: the dodge is spent, and the Guard starts, as KSPDG
  starts it); the model's controller state is set to that estimate;
- the vehicles' published figures (masses, thrusts, Isp, the Lady's Cheetah); the Bandit's
  propellant as observed, the Guard's as full;
- its own operating conditions: a decision every `interval` (5 s), about `latency` (1 s) between
  the observation and its command taking effect, its previous command held meanwhile, the loop's
  KSPDG steps (`action_duration`, each converting an inertial throttle to the body frame anew),
  the episode timeout (240 s).
It does not read the simulator's hidden state (the Guard's phase, the Lady's detection time and
burn side, the true latency of a run).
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
from sim.lbg1 import kernel as K
from sim.lbg1.env import OBS
from sim.kepler import propagate

SCORE_SCALE, SCORE_OFFSET = K.SCORE_BG_SCALE, K.SCORE_BG_OFFSET


def score(d_lady: np.ndarray, d_guard: np.ndarray) -> np.ndarray:
    """KSPDG's weighted score (lower is better)."""
    return d_lady ** 2 + SCORE_SCALE / (d_guard + SCORE_OFFSET)


def home(obs: np.ndarray, hold: float = 5.0, avoid: float = 0.0, avoid_range: float = 1000.0) -> np.ndarray:
    """The homing rule, per row of (n, 21) observations: the inertial throttle that turns the
    relative velocity, over `hold` seconds, into a closing speed toward the Lady that grows with
    range (2 m/s + 5% of the distance, at most 20 m/s), plus, while the Guard is nearer than the
    Lady, `avoid` m/s across the line of sight away from it, fading to 0 at `avoid_range` metres."""
    r = obs[:, 9:12] - obs[:, 3:6]
    v = obs[:, 12:15] - obs[:, 6:9]  # the target's velocity relative to the own vessel
    d = np.linalg.norm(r, axis=1, keepdims=True)
    u = r / np.maximum(d, 1e-9)
    want = u * np.minimum(20.0, 0.05 * d + 2.0)
    if avoid > 0:  # sidestep a Guard nearer than the Lady: away from it, across the line of sight
        away = obs[:, 3:6] - obs[:, 15:18]
        d_g = np.linalg.norm(away, axis=1, keepdims=True)
        side = away - np.sum(away * u, axis=1, keepdims=True) * u
        side /= np.maximum(np.linalg.norm(side, axis=1, keepdims=True), 1e-9)
        want += side * avoid * np.clip(1.0 - d_g / avoid_range, 0.0, 1.0) * (d_g < d)
    thr = (want + v) * (obs[:, 1:2] / (0.7 * sim.constants.THRUST_FORWARD * hold))
    n = np.linalg.norm(thr, axis=1, keepdims=True)
    return thr / np.maximum(n, 1.0)


class LBG1Expert(LoopConditions):
    """Sampling MPC over `sim.make_vec` for lbg1; decisions take tens of milliseconds on one core."""

    name = "mpc"

    def __init__(self, scenario: str | None = None, *, latency: float = 1.0, interval: float = 5.0,
                 magnitudes: tuple[float, ...] = (1.0,), refine: tuple[float, ...] = (0.3,),
                 samples: int = 16, fuel_weight: float = 0.1, second_stage: bool = False,
                 coarse_step: float = 1.0, rollout: float | None = None, rollout_step: float = 10.0, avoid: float = 10.0,
                 action_duration: float | None = None,
                 episode_timeout: float = 240.0) -> None:
        self.latency, self.interval, self.refine, self.samples = latency, interval, refine, samples
        self.fuel_weight, self.second_stage, self.coarse_step = fuel_weight, second_stage, coarse_step
        self.action_duration, self.episode_timeout = action_duration, episode_timeout
        self.rollout, self.rollout_step, self.avoid = rollout, rollout_step, avoid
        self.default_latency = latency
        self.roll_deg: float | None = None  # the env's body-frame roll when the loop gives one
        dirs = _unit_directions()
        self.directions = np.vstack([np.zeros(3)] + [m * dirs for m in magnitudes])
        self.scenario: str | None = None
        self.lady_guard = 0
        self._initial = 1
        if scenario is not None:
            self.set_scenario(scenario)
        self.reset()

    # -- the loop's interface -----------------------------------------------------------------

    def set_scenario(self, name: str) -> None:
        sc = sim.lbg1.lookup(name)
        self.scenario, self.lady_guard, self._initial = sc.name, sc.lady_guard, sc.initial_orbits

    def reset(self) -> None:
        self.previous = (np.zeros(3), 0)
        self.past_lady = math.inf  # minima this policy has observed
        self.past_guard = math.inf
        self.dodged = False  # LG2: her burn observed
        self.last_obs: np.ndarray | None = None
        self.ctrl: np.ndarray | None = None  # estimated [G_MODE, G_START, L_MODE, L_TRIG] at last_obs
        self._held: tuple[tuple[np.ndarray, int], tuple[np.ndarray, int]] | None = None  # commands since last_obs
        self._envs: dict[tuple[str, int], Any] = {}

    def describe(self) -> dict[str, Any]:
        return {"policy": self.name, "scenario_model": self.scenario, "latency": self.latency,
                "interval": self.interval, "action_duration": self.action_duration,
                "candidates": len(self.directions), "refine": list(self.refine), "samples": self.samples,
                "second_stage": self.second_stage, "fuel_weight": self.fuel_weight,
                "rollout": {"every_s": self.rollout_step, "avoid_m_s": self.avoid, "until_s": self.rollout}}

    # -- what it knows ------------------------------------------------------------------------

    _CTRL = (K.G_MODE, K.G_START, K.L_MODE, K.L_TRIG)

    def _reset_model(self, env: Any, obs: np.ndarray, ctrl: np.ndarray | None) -> None:
        """Start every row of a model batch at the observed state, its controllers at `ctrl`."""
        env.config.propellant[0] = max(float(obs[OBS["propellant"]]), 0.0) * sim.constants.KG_PER_UNIT
        env.reset(options={"epoch_offset": float(obs[0]), "bandit_state": obs[3:9], "lady_state": obs[9:15],
                           "guard_state": obs[15:21]})
        if ctrl is not None:  # the model's own controller state, set from this policy's estimate
            env._S[:, list(self._CTRL)] = ctrl

    def _track(self, obs: np.ndarray) -> None:
        """Update the observed minima and the estimate of the Guard's and Lady's phases: a one-row
        shadow of the game flown from the last observation with the commands held since."""
        rb, rl, rg = obs[OBS["bandit_position"]], obs[OBS["lady_position"]], obs[OBS["guard_position"]]
        d_l, d_g = float(np.linalg.norm(rl - rb)), float(np.linalg.norm(rg - rb))
        self.past_lady, self.past_guard = min(self.past_lady, d_l), min(self.past_guard, d_g)
        prev = self.last_obs
        self.last_obs = obs.copy()
        if self.lady_guard == 0 or prev is None or self._held is None:
            return  # at the start every controller is where the scenario's rules put it
        dt = float(obs[0] - prev[0])
        shadow = self._env(1, prev)
        self._reset_model(shadow, prev, self.ctrl)
        (before, frame0), (cmd, frame1) = self._held
        lat = min(self.latency, dt)
        for throttle, frame, seconds in ((before, frame0, lat), (cmd, frame1, dt - lat)):
            done = 0.0
            while seconds - done > 1e-9 and shadow._S[0, K.DONE] == 0.0:
                chunk = min(self.action_duration or 0.4, seconds - done)
                shadow.step({"burn_vec": np.array([[*throttle, chunk]]), "ref_frame": np.array([frame]),
                             "vec_type": np.array([0])})
                done += chunk
        ctrl = shadow._S[0, list(self._CTRL)].copy()
        if self.lady_guard == 2:
            if not self.dodged:  # her velocity against her coast since the last observation
                _, v = propagate(prev[OBS["lady_position"]][None], prev[OBS["lady_velocity"]][None], np.array([dt]))
                self.dodged = float(np.linalg.norm(v[0] - obs[OBS["lady_velocity"]])) > 1.0
            if self.dodged and ctrl[2] != K.L_SPENT:  # she burned sooner than the shadow thought
                ctrl[2] = K.L_SPENT
                ctrl[0], ctrl[1] = K.G_WAIT, float(obs[0])
            elif not self.dodged and ctrl[2] == K.L_SPENT:  # later: her burn is due now
                ctrl[2], ctrl[3] = K.L_ARMED, float(obs[0]) - sim.lbg1.env.EVASION_BURN_DELAY
                ctrl[0], ctrl[1] = K.G_OFF, 0.0
            elif not self.dodged and ctrl[2] in (K.L_ARMED, K.L_BURN) and ctrl[3] + 10.0 < float(obs[0]):
                ctrl[2], ctrl[3] = K.L_ARMED, float(obs[0]) - sim.lbg1.env.EVASION_BURN_DELAY
        self.ctrl = ctrl

    def _model(self) -> str:
        return f"lbg1_lg{self.lady_guard}_i{self._initial}"

    def _env(self, rows: int, obs: np.ndarray) -> Any:
        key = (self._model(), rows)
        env = self._envs.get(key)
        if env is None:
            roll = {} if self.roll_deg is None else {"roll_deg": self.roll_deg}
            env = sim.make_vec(key[0], rows, autoreset_mode="disabled", parallel=False, episode_timeout=1e6, **roll)
            self._envs[key] = env
        return env

    # -- prediction ---------------------------------------------------------------------------

    def predict(self, observation: np.ndarray, plans: np.ndarray) -> dict[str, np.ndarray]:
        """Fly each plan (n, stages, 3) of inertial throttles in the model from `observation`;
        per plan the predicted minima (d_lady, d_guard, both ways in LG2), fuel and cost."""
        obs = np.asarray(observation, dtype=float)
        n = len(plans)
        both = self.lady_guard == 2 and not self.dodged
        rows = 2 * n if both else n
        plans_rows = np.concatenate([plans, plans]) if both else plans
        env = self._env(rows, obs)
        t_now = float(obs[0])
        self._reset_model(env, obs, self.ctrl)
        if both:
            env._S[:n, K.L_DIR], env._S[n:, K.L_DIR] = 1.0, -1.0
        left = self.episode_timeout - t_now
        lat = min(self.latency, max(left, 0.0))
        first = max(min(self.interval - lat, left - lat), 0.0)
        second = max(min(lat, left - lat - first), 0.0)
        zeros = np.zeros(rows, int)
        act = {"burn_vec": np.zeros((rows, 4)), "ref_frame": zeros + 1, "vec_type": zeros}

        def burn(throttle: np.ndarray, frame: int, seconds: float, step: float) -> None:
            burn_in_steps(env, act, throttle, frame, seconds, step)

        fine = self.action_duration or 0.4
        prev, frame = self.previous
        if lat > 0:
            burn(np.broadcast_to(prev, (rows, 3)), frame, lat, fine)
        burn(plans_rows[:, 0], INERTIAL, first + second, fine)
        t = lat + first + second
        for k in range(1, plans.shape[1]):
            seconds = min(self.interval, left - t)
            if seconds > 1e-9:
                burn(plans_rows[:, k], INERTIAL, seconds, self.coarse_step)
                t += seconds
        # then the homing rule (what later decisions would roughly do), every `interval`, to the end
        until = min(left, t + self.rollout) if self.rollout is not None else left
        while until - t > 1e-9:
            seconds = min(self.rollout_step, until - t)
            burn(home(env._obs, hold=self.rollout_step, avoid=self.avoid), INERTIAL, seconds, self.rollout_step)
            t += seconds
        if left - t > 1e-9:
            burn(np.zeros((rows, 3)), INERTIAL, left - t, 10.0)  # KSPDG's longest step
        info = env._info
        d_l = np.minimum(info[:, 8], self.past_lady)  # closest_lady_bandit_approach_continuous
        d_g = np.minimum(info[:, 10], self.past_guard)  # closest_bandit_guard_approach_continuous
        fuel = info[:, 4]
        cost = score(d_l, d_g) + self.fuel_weight * fuel
        out = {"d_lady": d_l, "d_guard": d_g, "fuel": fuel, "cost": cost,
               "t_lady": info[:, 9] - t_now}
        if both:
            out = {k: 0.5 * (v[:n] + v[n:]) for k, v in out.items()}
            out["cost_worst"] = np.maximum(cost[:n], cost[n:])
        return out

    def _heuristic(self, obs: np.ndarray) -> np.ndarray:
        return home(obs[None])[0]

    def plan(self, observation: np.ndarray) -> tuple[np.ndarray, dict[str, float]]:
        obs = np.asarray(observation, dtype=float)
        rng = np.random.default_rng(zlib.crc32(obs.tobytes()))
        stages = 2 if self.second_stage else 1
        first = self.directions
        if stages == 2:
            plans = np.concatenate([np.stack([first, np.zeros_like(first)], axis=1),
                                    np.stack([first, first], axis=1)[1:]])
        else:
            plans = first[:, None, :]
        h = self._heuristic(obs)
        plans = np.concatenate([plans, np.broadcast_to(h, (1, stages, 3))])
        best, best_cost, best_pred = None, math.inf, {}
        for spread in (None, *self.refine):
            if spread is not None:
                noise = rng.normal(0.0, spread, (self.samples - 1, stages, 3))
                plans = np.concatenate([best[None], np.clip(best[None] + noise, -1.0, 1.0)])
            plans = np.round(plans, 2)
            pred = self.predict(obs, plans)
            k = int(np.argmin(pred["cost"]))
            if pred["cost"][k] < best_cost:
                best, best_cost = plans[k].copy(), float(pred["cost"][k])
                best_pred = {key: float(v[k]) for key, v in pred.items()}
        return best[0], best_pred

    def decide(self, observation: np.ndarray) -> Any:
        start = time.perf_counter()
        obs = np.asarray(observation, dtype=float)
        self._track(obs)
        throttle, pred = self.plan(obs)
        self._held = (self.previous, (throttle, INERTIAL))
        self.hold(throttle, INERTIAL)
        values = [float(x) + 0.0 for x in throttle]
        action = {"throttle": values, "predicted": {k: round(v, 3) for k, v in pred.items()}}
        return OperatorDecision(command=Command(tuple(values), INERTIAL), source="policy",
                                latency_s=time.perf_counter() - start, action=action)
