"""KSPDG sb1 sun-blocking as a headless Gymnasium environment (single and batched).

## Description

The pe1 pursuit-evasion world with another goal. The agent flies the **pursuer** (the "blocker")
and tries to sit between the Sun and the **evader**, 100 m from it, so that the evader looks into
the blocker instead of the Sun. As in KSPDG (``SunBlockingGroup1Env`` subclasses
``PursuitEvadeGroup1Env``), this environment subclasses the pe1 one: the same two RCS vessels, the
same action forms, the same compiled physics (``sim.pe1.kernel``), with KSPDG's only sb1 evader, E1
(passive), and no capture.

## Observation Space

``Box(18,)`` float64: the 15 pe1 numbers (mission time, pursuer mass [kg] and monopropellant
[units], pursuer and evader position [m] and velocity [m/s], rhcbci), then ``[15:18]`` the unit
vector from Kerbin's centre to the Sun (``sim.sb1.sun``; KSPDG's docstring calls it the pursuer's
sun-pointing vector, its code reads the Sun's position in Kerbin's frame: the two differ by at
most 5.5e-5 rad).

## Rewards and info

Every step returns KSPDG's ``get_reward`` at the step's end:
r = -(u_E . u_S) exp(-k (d - d0)^2), with u_E the unit vector pursuer -> evader, u_S pursuer -> Sun
centre, d the pursuer-evader distance, d0 = ``target_viewing_distance`` (100 m), k =
``reward_decay_coef`` (1e-5 m^-2). +1 with the pursuer exactly between Sun and evader at 100 m,
-1 with the evader between them; ~0 beyond a kilometre.

``info`` (KSPDG's keys, sampled as KSPDG's ``get_info`` samples them: once at reset and at the end
of every step): ``is_episode_done``, ``min_reward`` and ``max_reward`` over the samples,
``pursuer_fuel_usage`` and ``evader_fuel_usage`` [kg], and ``weighted_score``, the trapezoid sum of
r over the samples' mission times (higher is better; it starts from r = 0 at the reset, so the
first, zero-length interval adds nothing). Short steps make it approach the integral of r; there
is no ``_continuous`` twin because KSPDG defines the score only on its samples.

## Starting State and Episode End

The vessels start at KSPDG's ``sb1_i{1..5}_init`` saves: I1-I4 are pe1's I1-I4 orbits, I5 puts the
pursuer 99.6 m radially outside the evader, on the Sun side. The mission clock starts at the save's
universal time (I1 0.02, I2 0.14, I3 0.02, I4 0.06, I5 0.64 s; KSP's MET equals UT there).
Truncated when mission time reaches ``episode_timeout`` (240 s); never terminated (KSPDG sets no
capture distance, even on contact).

## Arguments

``sim.make("sb1_e1_i5", episode_timeout=240.0, target_viewing_distance=100.0,
reward_decay_coef=1e-5, pursuer_propellant=1200.0, evader_propellant=1200.0, epoch_offset=None,
roll_deg=None)``; ``epoch_offset`` is the universal time the episode starts at (None: the save's);
``roll_deg`` the pursuer's body-frame roll (None: I1-I4 pe1's values, I3 measured in real KSP and
the others modelled; I5 57.1 degrees from the same model, ``sim.attitude``; unmeasured in any sb1
save, so body-frame actions may push tens of degrees off). Registered with
Gymnasium as ``kspdg-sim/SB1_E1_I{1..5}-v0``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.vector.utils import batch_space
from gymnasium.vector.vector_env import AutoresetMode
from numpy.typing import NDArray

from sim.pe1 import kernel as D
from sim._jit import njit
from sim.attitude import modelled_roll_for
from sim.pe1.env import PursuitEvasionEnv, ScenarioConfig, _state6
from sim.scenarios import normalise, INITIAL_ORBITS, ROLL_DEG, Elements, Scenario, gym_id
from sim.sb1.sun import sun_scalar
from sim.pe1.vector import PursuitEvasionVectorEnv

__all__ = ["SunBlockingEnv", "SunBlockingVectorEnv", "SunBlockingScenario", "SCENARIOS", "lookup",
           "INFO_KEYS", "OPTIONS", "TARGET_VIEWING_DISTANCE", "REWARD_DECAY_COEF"]

TARGET_VIEWING_DISTANCE: float = 100.0  # [m] KSPDG's DEFAULT_TARGET_VIEWING_DISTANCE
REWARD_DECAY_COEF: float = 1e-5  # [1/m^2] KSPDG's DEFAULT_REWARD_DECAY_COEF
OBS_LEN = 18
SUN = slice(15, 18)
INFO_KEYS = ("is_episode_done", "min_reward", "max_reward", "pursuer_fuel_usage", "evader_fuel_usage",
             "weighted_score")
OPTIONS = ("episode_timeout", "target_viewing_distance", "reward_decay_coef", "pursuer_propellant",
           "evader_propellant", "epoch_offset", "roll_deg")


@dataclass(frozen=True)
class SunBlockingScenario(Scenario):
    """One sb1 environment: the pe1 scenario fields plus the save's universal time."""

    start_time: float = 0.0

    @property
    def roll_deg(self) -> float:
        """The body-frame roll [deg]: I1-I4 fly pe1's orbits and take pe1's values (``sim.scenarios``:
        I3 measured, the others modelled); I5's comes from the same model (``sim.attitude``), run on
        its orbits. Nobody has measured it in an sb1 save."""
        return SB1_ROLL_DEG[self.initial_orbits]

    @property
    def kspdg_class(self) -> str:
        """KSPDG's class name for the same scenario (e.g. ``SB1_E1_I5_Env``)."""
        return f"SB1_E1_I{self.initial_orbits}_Env"


#: universal time of each ``sb1_i{k}_init`` save (the mission clock starts there)
SAVE_UT = {1: 0.02, 2: 0.14, 3: 0.02, 4: 0.06, 5: 0.64}
_I5 = (
    Elements(750050.12499999977, 6.6000000515667741e-05, 0.0, 180.0, 0.0, 3.1415926535897931),
    Elements(750000.0, 0.0, 0.0001, 180.0, 0.0, 3.1415926535897931),
    "pursuer 99.6 m radially outside a circular evader, on the Sun side (the blocking position)",
)
#: body-frame roll per initial orbits [deg] (see SunBlockingScenario.roll_deg)
SB1_ROLL_DEG: dict[int, float] = {**ROLL_DEG, 5: round(modelled_roll_for(_I5[0], _I5[1]), 1)}
SCENARIOS: dict[str, SunBlockingScenario] = {}
for _i in range(1, 6):
    _p, _e, _desc = _I5 if _i == 5 else INITIAL_ORBITS[_i]
    SCENARIOS[f"sb1_e1_i{_i}"] = SunBlockingScenario(
        f"sb1_e1_i{_i}", 1, _i, _p, _e, f"E1 (passive evader); I{_i}: {_desc}", SAVE_UT[_i])


def lookup(name: str) -> SunBlockingScenario:
    """Find an sb1 scenario by ``sb1_e1_i5``, ``SB1_E1_I5_V1``, ``SB1_E1_I5_Env`` or its Gymnasium id."""
    key = normalise(name) if isinstance(name, str) else name
    if key not in SCENARIOS:
        raise ValueError(f"unknown sb1 scenario {name!r}; valid names: {', '.join(SCENARIOS)}")
    return SCENARIOS[key]


def observation_space() -> spaces.Box:
    """KSPDG's sb1 box: time, mass and propellant >= 0, then 15 unbounded numbers."""
    low = np.concatenate([np.zeros(3), np.full(15, -np.inf)])
    return spaces.Box(low=low, high=np.full(OBS_LEN, np.inf), dtype=np.float64)


def _pe1_options(scenario: SunBlockingScenario, options: dict[str, Any]) -> dict[str, Any]:
    unknown = [k for k in options if k not in OPTIONS]
    if unknown:
        raise ValueError(f"unknown option(s) {unknown!r}; allowed: {', '.join(OPTIONS)}")
    out = {k: v for k, v in options.items() if k not in ("target_viewing_distance", "reward_decay_coef")}
    if out.get("epoch_offset") is None:
        out["epoch_offset"] = scenario.start_time
    return {**out, "capture_dist": None}  # KSPDG: no capture in sb1


class SunBlockingConfig(ScenarioConfig):
    """pe1's options, with ``pursuer_state`` / ``evader_state`` meaning the state at the start time."""

    def initial_state(self, options: dict[str, Any] | None) -> NDArray[np.float64]:
        options = dict(options or {})
        given = {k: options.pop(k) for k in ("pursuer_state", "evader_state") if k in options}
        y = super().initial_state(options)
        for key, sl in (("pursuer_state", slice(0, 6)), ("evader_state", slice(6, 12))):
            if key in given:
                y[sl] = _state6(given[key], key)
        return y


def _reward_params(target_viewing_distance: Any, reward_decay_coef: Any) -> NDArray[np.float64]:
    for name, v in (("target_viewing_distance", target_viewing_distance), ("reward_decay_coef", reward_decay_coef)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
    return np.array([float(target_viewing_distance), float(reward_decay_coef)])


# ---- compiled sampler: Sun vector, reward and KSPDG's running metrics for many rows -------------
# accumulator columns: reward now, previous sample time, trapezoid sum, min, max
A_R, A_TPREV, A_SUM, A_MIN, A_MAX = 0, 1, 2, 3, 4
NACC = 5
KEEP, UPDATE, FRESH = 0, 1, 2  # per-row flags: leave the metrics, add this sample, start them (reset)


@njit
def sample_rows(S: NDArray, obs15: NDArray, R: NDArray, flags: NDArray, acc: NDArray, obs: NDArray) -> None:
    """For every row: the 18-float observation and the reward now (acc[:, A_R]); rows flagged FRESH
    (just reset) start KSPDG's metrics, rows flagged UPDATE (just stepped) add this sample."""
    d0, k = R[0], R[1]
    for i in range(S.shape[0]):
        t = S[i, D.T]
        sx, sy, sz = sun_scalar(t)
        sn = math.sqrt(sx * sx + sy * sy + sz * sz)
        for j in range(15):
            obs[i, j] = obs15[i, j]
        obs[i, 15], obs[i, 16], obs[i, 17] = sx / sn, sy / sn, sz / sn
        px, py, pz = S[i, D.RP], S[i, D.RP + 1], S[i, D.RP + 2]
        ex, ey, ez = S[i, D.RE] - px, S[i, D.RE + 1] - py, S[i, D.RE + 2] - pz
        qx, qy, qz = sx - px, sy - py, sz - pz
        d = math.sqrt(ex * ex + ey * ey + ez * ez)
        q = math.sqrt(qx * qx + qy * qy + qz * qz)
        r = 0.0
        if d > 0.0:
            r = -(ex * qx + ey * qy + ez * qz) / (d * q) * math.exp(-k * (d - d0) * (d - d0))
        if flags[i] == FRESH:
            acc[i, A_SUM] = 0.0  # 0.5 (r + 0) (t - t_reset) with the sample at the reset itself
            acc[i, A_MIN] = r
            acc[i, A_MAX] = r
        elif flags[i] == UPDATE:
            acc[i, A_SUM] += 0.5 * (r + acc[i, A_R]) * (t - acc[i, A_TPREV])
            acc[i, A_MIN] = min(acc[i, A_MIN], r)
            acc[i, A_MAX] = max(acc[i, A_MAX], r)
        acc[i, A_R] = r
        acc[i, A_TPREV] = t


def _start_time(config: Any, options: dict[str, Any] | None) -> float:
    """Mission time an episode starts at: the epoch offset it is reset with (the save's UT)."""
    return float((options or {}).get("epoch_offset", config.epoch_offset))


class SunBlockingEnv(PursuitEvasionEnv):
    """One KSPDG sb1 episode (see the module docstring)."""

    def __init__(self, scenario: str | SunBlockingScenario = "sb1_e1_i5", render_mode: str | None = None, *,
                 target_viewing_distance: float = TARGET_VIEWING_DISTANCE,
                 reward_decay_coef: float = REWARD_DECAY_COEF, **options: Any) -> None:
        sc = scenario if isinstance(scenario, SunBlockingScenario) else lookup(scenario)
        super().__init__(sc, render_mode, **_pe1_options(sc, options))
        self.config = SunBlockingConfig(sc, **_pe1_options(sc, options))
        self.observation_space = observation_space()
        self._reward_params = _reward_params(target_viewing_distance, reward_decay_coef)
        self._acc = np.zeros((1, NACC))
        self._obs18 = np.zeros((1, OBS_LEN))
        self._flags = {flag: np.full(1, flag, dtype=np.int8) for flag in (UPDATE, FRESH)}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[NDArray[np.float64], dict[str, Any]]:
        """Start at the save's orbits and universal time."""
        super().reset(seed=seed, options=options)
        t0 = _start_time(self.config, options)
        self._state[D.T] = t0
        self._obs[0] = t0
        self._sample(fresh=True)
        return self._obs18[0].copy(), self._sb1_info()

    def step(self, action: Any) -> tuple[NDArray[np.float64], float, bool, bool, dict[str, Any]]:
        """Hold the action for its duration; the reward is KSPDG's sun-blocking reward at the end."""
        _, _, _, truncated, _ = super().step(action)
        self._sample(fresh=False)
        return self._obs18[0].copy(), float(self._acc[0, A_R]), False, truncated, self._sb1_info()

    def _sample(self, fresh: bool) -> None:
        sample_rows(self._S1, self._obs1, self._reward_params, self._flags[FRESH if fresh else UPDATE], self._acc,
                    self._obs18)

    def _sb1_info(self) -> dict[str, Any]:
        a = self._acc[0].tolist()
        fuel_p, fuel_e = self._info[4:6].tolist()
        return {"is_episode_done": self.done, "min_reward": a[A_MIN], "max_reward": a[A_MAX],
                "pursuer_fuel_usage": fuel_p, "evader_fuel_usage": fuel_e, "weighted_score": a[A_SUM]}

    @property
    def reward(self) -> float:
        """The sun-blocking reward at the current state (what the last step returned)."""
        return float(self._acc[0, A_R])


class SunBlockingVectorEnv(PursuitEvasionVectorEnv):
    """``num_envs`` sb1 episodes in lockstep on the pe1 kernel (seeding and autoreset as pe1's)."""

    def __init__(self, scenario: str | SunBlockingScenario = "sb1_e1_i5", num_envs: int = 1, *,
                 autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP, parallel: bool | int | None = None,
                 target_viewing_distance: float = TARGET_VIEWING_DISTANCE,
                 reward_decay_coef: float = REWARD_DECAY_COEF, **options: Any) -> None:
        sc = scenario if isinstance(scenario, SunBlockingScenario) else lookup(scenario)
        super().__init__(sc, num_envs, autoreset_mode=autoreset_mode, parallel=parallel, **_pe1_options(sc, options))
        self.config = SunBlockingConfig(sc, **_pe1_options(sc, options))
        self._reward_params = _reward_params(target_viewing_distance, reward_decay_coef)
        self.single_observation_space = observation_space()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        n = self.num_envs
        self._acc = np.zeros((n, NACC))
        self._obs18 = np.zeros((n, OBS_LEN))
        self._fresh = np.zeros(n, dtype=bool)

    def _reset_row(self, i: int, y: NDArray[np.float64]) -> None:
        super()._reset_row(i, y)
        t0 = _start_time(self.config, self._reset_options)
        self._S[i, D.T] = t0
        self._obs[i, 0] = t0
        self._fresh[i] = True

    def reset(self, *, seed: Any = None, options: dict[str, Any] | None = None):
        """Reset all rows (or ``options["reset_mask"]``), at the save's universal time."""
        self._fresh[:] = False
        super().reset(seed=seed, options=options)
        self._sample(np.zeros(self.num_envs, dtype=bool))
        return self._obs18.copy(), self._sb1_infos()

    def _sample(self, update: NDArray[np.bool_]) -> None:
        flags = np.where(self._fresh, FRESH, np.where(update, UPDATE, KEEP)).astype(np.int8)
        sample_rows(self._S, self._obs, self._reward_params, flags, self._acc, self._obs18)

    def step(self, actions: Any):
        """Step every live row; rewards are each row's sun-blocking reward at the step's end."""
        live = self._S[:, D.DONE] == 0.0
        self._fresh[:] = False
        _, _, _, truncated, _ = super().step(actions)
        live &= ~self._fresh
        self._sample(live)
        rewards = np.where(live, self._acc[:, A_R], 0.0)
        return self._obs18.copy(), rewards, np.zeros(self.num_envs, dtype=bool), truncated, self._sb1_infos()

    def _sb1_infos(self) -> dict[str, NDArray]:
        n = self.num_envs
        values = {
            "is_episode_done": self._S[:, D.DONE] != 0.0, "min_reward": self._acc[:, A_MIN].copy(),
            "max_reward": self._acc[:, A_MAX].copy(), "pursuer_fuel_usage": self._info[:, 4].copy(),
            "evader_fuel_usage": self._info[:, 5].copy(), "weighted_score": self._acc[:, A_SUM].copy(),
        }
        out: dict[str, NDArray] = {}
        for key, v in values.items():
            out[key] = v
            out["_" + key] = np.ones(n, dtype=bool)
        return out


GYM_IDS = tuple(gym_id(n) for n in SCENARIOS)
