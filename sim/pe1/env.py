"""KSPDG pe1 pursuit-evasion as a headless Gymnasium environment.

## Description

Two identical RCS spacecraft orbit Kerbin. The agent flies the **pursuer** and tries to pass as
close as possible to the **evader**, which follows one of KSPDG's scripted policies E1..E4 (see
``sim.pe1.evaders``), starting from one of four pairs of orbits I1..I4 (``sim.scenarios``). This is the
``pe1`` group of the Kerbal Space Program Differential Games suite (KSPDG, MIT Lincoln Laboratory),
rebuilt so it runs without the game: headless, faster than real time and batched.

## Physics

* **Gravity**: two-body, Kerbin point mass, mu = 3.5316e12 m^3/s^2, no atmosphere, no other bodies.
  All vectors are in KSPDG's right-handed Kerbin-centred inertial frame (rhcbci).
* **Vehicles**: 1,885 kg dry + 1,200 units of monopropellant at 4 kg/unit = 6,685 kg. RCS with vacuum
  Isp 240 s and 1,000 N nozzles: 8,000 N forward and reverse, 4,000 N right, left, up and down.
  A throttle t in [-1, 1] per body axis gives thrust t x F_max of that axis and direction, and the
  propellant flow adds over axes: mdot = (|t_f| F_f + |t_r| F_r + |t_d| F_d) / (g0 Isp). Example:
  throttle (0.5, 0.2, 0.3) burns 6000 N / 2353.6 m/s = 2.549 kg/s = 0.637 units/s. Mass falls as
  propellant burns (acceleration = F/m); thrust stops the instant the tank is empty.
* **Attitude**: the pursuer holds SAS target mode, so its nose (forward) points at the evader at
  every instant, during burns too; the body frame is right-handed (forward, right, down), rolled
  about the nose by the scenario's angle g against the (R, N) reference of ``sim.frames`` (R
  radially outward, N = R x forward): down = cos g R + sin g N, right = -sin g R + cos g N. The
  E2 evader's body frame (nose prograde) follows the same rule and angle. The roll per initial
  orbits (``sim.scenarios.ROLL_DEG``, ``env.roll_deg``):

  - I3: **37.0 deg, measured** in real KSP (+-0.1 deg over 35 burn intervals of a logged run);
  - I1: 57.5 deg, I2: 55.1 deg, I4: 32.8 deg, **modelled, not measured** (``sim.attitude``: the
    saved starting attitude slewed to the target, calibrated on I3). Uncertainty: I1 about
    +-35 deg, I4 about +-15 deg, I2 unknown (the nose turns almost 180 degrees at the start and
    the path SAS takes decides the roll). Body-frame actions in these cases may push a different
    way in KSP; ``roll_deg=`` sets a value of your own (e.g. measured with ``sim.fidelity``).

  Only body-frame thrust depends on the roll: inertial and NTW actions are converted through it
  and back, so they push the same way whatever it is (up to per-axis clipping).
* **Integration**: coasting is exact Kepler propagation; burns use an adaptive Dormand-Prince 5(4)
  integrator (1e-6 m / 1e-9 m/s per step), so a 10 s full burn matches a 100x finer reference to far
  better than 1 cm (see ``sim.pe1.kernel``).

## Action Space

Every KSPDG ``Group1BaseEnv.vessel_step`` form is accepted:

* ``{"burn_vec": [x, y, z, duration_s], "ref_frame": f, "vec_type": k}`` with ``ref_frame`` 0 = body
  (forward, right, down), 1 = rhcbci inertial, 2 = NTW of the pursuer's orbit (N = T x W, T along
  velocity, W along the orbit normal); ``vec_type`` 0 = throttle (unitless, clipped to [-1, 1] per
  body axis), 1 = thrust in newtons (divided by the max thrust of each body axis, then clipped).
  ``vec_type`` may be omitted (throttle), as in KSPDG.
* a plain ``[t_forward, t_right, t_down, duration_s]``: body-frame throttle.

A vector given in frame 1 or 2 is converted to body-frame throttle once, at the start of the step,
and the throttle is then held for ``duration_s`` in [0, 10] s (while the nose keeps tracking the
evader) and zeroed; as in KSPDG. A zero-throttle step of L seconds lets the world move on by L.
Malformed actions raise ``ValueError`` naming the field and the allowed values, and leave the
episode exactly as it was.

## Observation Space

``Box(15,)`` float64, KSPDG's layout (names in ``sim.observation``): mission time [s], pursuer mass
[kg], pursuer propellant [units], pursuer position [m] and velocity [m/s], evader position and
velocity.

## Rewards and info

The reward is 0 until the episode ends, then minus KSPDG's ``weighted_score`` of the closest
approach: (0.1 d)^2 + (0.5 v)^1.5 + (0.1 f)^1.25 + (0.01 t), with d, v, f, t the closest-approach
distance [m], relative speed [m/s], pursuer fuel used [kg] and mission time [s]. ``info`` carries
KSPDG's keys with KSPDG's figures: ``closest_approach``, ``closest_approach_time``,
``closest_approach_speed``, ``closest_approach_pursuer_fuel_usage`` and ``weighted_score`` are
*sampled* as KSPDG's ``get_info`` samples them, once at reset and at the end of every ``step`` (so
their resolution is the step length: at 50 m/s, 1 s steps can miss the true minimum by up to 25
m); ``pursuer_fuel_usage`` and ``evader_fuel_usage`` (kg) are the totals so far. The minimum over
the continuous trajectory, found between step boundaries too, is under
``closest_approach_continuous``, ``closest_approach_continuous_time``,
``closest_approach_continuous_speed``, ``closest_approach_continuous_pursuer_fuel_usage`` and
``weighted_score_continuous``. The reward uses KSPDG's (sampled) score.

## Starting State

Both vessels at their scenario's Keplerian elements, mission time 0 (the elements' epoch), full
tanks. ``reset(options=...)`` accepts ``epoch_offset`` (start that many seconds after the epoch),
``pursuer_state`` / ``evader_state`` (six numbers r, v each, replacing the elements).

## Episode End

Terminated when the distance drops below ``capture_dist`` (5 m; ``None`` disables capture), the
step is cut at that instant; truncated when mission time reaches ``episode_timeout`` (240 s), a step
that would run past it is cut there. Stepping a finished episode raises ``ValueError``.

## Arguments

``sim.make("pe1_e3_i3", capture_dist=5.0, episode_timeout=240.0, evade_dist=200.0,
control_range=2200.0, evader_throttle=None, pursuer_propellant=1200.0, evader_propellant=1200.0,
epoch_offset=0.0, roll_deg=None)``; ``evader_throttle`` None means the scenario default (E3 1.0, E4
0.2), ``roll_deg`` None the scenario's roll (above).
Also registered with Gymnasium as ``kspdg-sim/PE1_E{e}_I{i}-v0``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from numbers import Real
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from sim import constants as C
from sim.pe1 import kernel as D
from sim.pe1.evaders import E2, E3, E4
from sim.kepler import elements_to_state, propagate
from sim.scenarios import Scenario, lookup

__all__ = ["PursuitEvasionEnv", "parse_action", "parse_actions", "REF_FRAMES", "VEC_TYPES", "ENV_OPTIONS"]

REF_FRAMES = {0: "vessel body (forward, right, down)", 1: "rhcbci inertial", 2: "NTW of the pursuer's orbit"}
VEC_TYPES = {0: "throttle in [-1, 1] per axis", 1: "thrust in newtons"}
ACTION_KEYS = ("burn_vec", "ref_frame", "vec_type")
ENV_OPTIONS = (
    "capture_dist",
    "episode_timeout",
    "evade_dist",
    "control_range",
    "evader_throttle",
    "pursuer_propellant",
    "evader_propellant",
    "epoch_offset",
    "roll_deg",
    "render_mode",
)
RESET_OPTIONS = ("epoch_offset", "pursuer_state", "evader_state")

_ACTION_FORMS = (
    "a dict {'burn_vec': [x, y, z, duration_s], 'ref_frame': 0|1|2, 'vec_type': 0|1} "
    "or a list [t_forward, t_right, t_down, duration_s]"
)
_BURN_NAMES = ("x", "y", "z", "duration_s")


def _allowed(table: Mapping[int, str]) -> str:
    return ", ".join(f"{k} ({v})" for k, v in table.items())


def _number(value: Any, field: str) -> float:
    """A finite real number, or a ValueError that names ``field``."""
    if isinstance(value, bool) or isinstance(value, np.bool_) or not isinstance(value, Real):
        raise ValueError(f"{field} must be a finite real number, got {value!r} ({type(value).__name__})")
    f = float(value)
    if not math.isfinite(f):
        raise ValueError(f"{field} must be a finite real number, got {f}")
    return f


def _burn_vec(value: Any, field: str) -> tuple[float, float, float, float]:
    if isinstance(value, np.ndarray):
        if value.ndim != 1 or value.shape[0] != 4:
            raise ValueError(f"{field} must hold 4 numbers [x, y, z, duration_s], got an array of shape {value.shape}")
        value = value.tolist() if value.dtype.kind in "iuf" else list(value)
    elif isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple)):
        raise ValueError(f"{field} must be a list of 4 numbers [x, y, z, duration_s], got {type(value).__name__}")
    if len(value) != 4:
        raise ValueError(f"{field} must hold 4 numbers [x, y, z, duration_s], got {len(value)}")
    x, y, z, d = (_number(v, f"{field}[{i}] ({_BURN_NAMES[i]})") for i, v in enumerate(value))
    if not 0.0 <= d <= C.MAX_STEP_DURATION:
        raise ValueError(f"{field}[3] (duration_s) must be in [0, {C.MAX_STEP_DURATION:g}] seconds, got {d}")
    return x, y, z, d


def _choice(value: Any, field: str, table: Mapping[int, str]) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, Real):
        raise ValueError(f"{field} must be one of {_allowed(table)}; got {value!r}")
    f = float(value)
    if not math.isfinite(f) or f != int(f) or int(f) not in table:
        raise ValueError(f"{field} must be one of {_allowed(table)}; got {value!r}")
    return int(f)


def parse_action(action: Any) -> tuple[float, float, float, float, int, int]:
    """Validate a KSPDG action; return (x, y, z, duration_s, ref_frame, vec_type).

    Raises ValueError naming the offending field and the allowed values. Throttle components
    outside [-1, 1] are accepted here and clipped by the physics, as KSP does.
    """
    if isinstance(action, Mapping):
        extra = [k for k in action if k not in ACTION_KEYS]
        if extra:
            raise ValueError(f"action has unknown key(s) {extra!r}; allowed keys: {', '.join(ACTION_KEYS)}")
        if "burn_vec" not in action:
            raise ValueError("action['burn_vec'] is missing: it must be [x, y, z, duration_s]")
        if "ref_frame" not in action:
            raise ValueError(f"action['ref_frame'] is missing: it must be one of {_allowed(REF_FRAMES)}")
        x, y, z, d = _burn_vec(action["burn_vec"], "burn_vec")
        ref = _choice(action["ref_frame"], "ref_frame", REF_FRAMES)
        vt = _choice(action.get("vec_type", 0), "vec_type", VEC_TYPES)
        return x, y, z, d, ref, vt
    if isinstance(action, (list, tuple, np.ndarray)):
        x, y, z, d = _burn_vec(action, "action")
        return x, y, z, d, 0, 0
    raise ValueError(f"action must be {_ACTION_FORMS}; got {type(action).__name__}")


def parse_actions(actions: Any, n: int) -> NDArray[np.float64]:
    """Validate a batch of `n` actions into commands (n, 6), as `parse_action` does one; ValueError
    naming the row and the field. Every batched env of every game takes its actions through here."""
    cmd = np.zeros((n, D.NCMD))
    if isinstance(actions, Mapping):
        extra = [k for k in actions if k not in ("burn_vec", "ref_frame", "vec_type")]
        if extra:
            raise ValueError(f"actions has unknown key(s) {extra!r}; allowed keys: burn_vec, ref_frame, vec_type")
        if "burn_vec" not in actions or "ref_frame" not in actions:
            raise ValueError("actions must have 'burn_vec' (N x 4) and 'ref_frame' (N,), optionally 'vec_type' (N,)")
        cmd[:, :4] = _numeric(actions["burn_vec"], (n, 4), "burn_vec")
        cmd[:, 4] = _choices(actions["ref_frame"], "ref_frame", REF_FRAMES, n)
        cmd[:, 5] = _choices(actions.get("vec_type", np.zeros(n)), "vec_type", VEC_TYPES, n)
        field = "burn_vec"
    elif isinstance(actions, np.ndarray) and actions.dtype.kind in "iuf":
        cmd[:, :4] = _numeric(actions, (n, 4), "actions")
        field = "actions"
    elif isinstance(actions, (list, tuple, np.ndarray)):
        if len(actions) != n:
            raise ValueError(f"actions must hold one action per env ({n}), got {len(actions)}")
        for i, a in enumerate(actions):
            try:
                cmd[i] = parse_action(a)
            except ValueError as exc:
                raise ValueError(f"actions[{i}]: {exc}") from None
        return cmd
    else:
        raise ValueError(
            f"actions must be an ({n}, 4) array of body-frame throttles and durations, a dict of "
            f"batched 'burn_vec'/'ref_frame'/'vec_type' arrays, or a list of {n} single actions"
        )
    dur = cmd[:, 3]
    bad = np.flatnonzero((dur < 0.0) | (dur > C.MAX_STEP_DURATION))
    if bad.size:
        i = int(bad[0])
        raise ValueError(f"{field}[{i}, 3] (duration_s) must be in [0, {C.MAX_STEP_DURATION:g}] seconds, got {dur[i]}")
    return cmd


def _numeric(value: Any, shape: tuple[int, ...], field: str) -> NDArray[np.float64]:
    arr = np.asarray(value)
    if arr.dtype.kind not in "iuf":
        raise ValueError(f"{field} must be a numeric array of shape {shape}, got dtype {arr.dtype}")
    if arr.shape != shape:
        raise ValueError(f"{field} must have shape {shape}, got {arr.shape}")
    arr = arr.astype(np.float64)
    bad = np.argwhere(~np.isfinite(arr))
    if bad.size:
        idx = tuple(int(k) for k in bad[0])
        raise ValueError(f"{field}{list(idx)} must be a finite real number, got {arr[idx]}")
    return arr


def _choices(value: Any, field: str, table: Mapping[int, str], n: int) -> NDArray[np.float64]:
    arr = np.asarray(value)
    if arr.shape != (n,) or arr.dtype.kind not in "iuf":
        raise ValueError(f"{field} must be an integer array of shape ({n},) with values {_allowed(table)}")
    a = arr.astype(np.float64)
    ok = np.isfinite(a) & np.isin(a, list(table))
    if not ok.all():
        i = int(np.flatnonzero(~ok)[0])
        raise ValueError(f"{field}[{i}] must be one of {_allowed(table)}; got {arr[i]!r}")
    return a


def _positive(name: str, value: Any, *, allow_none: bool = False, allow_zero: bool = False) -> float | None:
    if value is None and allow_none:
        return None
    v = _number(value, name)
    if v < 0.0 or (v == 0.0 and not allow_zero):
        raise ValueError(f"{name} must be {'>= 0' if allow_zero else '> 0'}, got {v}")
    return v


def _state6(value: Any, field: str) -> NDArray[np.float64]:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{field} must be 6 finite numbers [x, y, z, vx, vy, vz], got {value!r}") from None
    if arr.shape != (6,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{field} must be 6 finite numbers [x, y, z, vx, vy, vz], got {value!r}")
    if np.linalg.norm(arr[:3]) <= C.R_KERBIN * 0.5:
        raise ValueError(f"{field} position must be well outside Kerbin's centre (|r| > 300 km), got {arr[:3]}")
    return arr


class ScenarioConfig:
    """Validated options of one environment, shared by the single and the batched env."""

    def __init__(
        self,
        scenario: str | Scenario = "pe1_e1_i3",
        *,
        capture_dist: float | None = C.CAPTURE_DIST,
        episode_timeout: float = C.EPISODE_TIMEOUT,
        evade_dist: float = C.EVADE_DIST,
        control_range: float = C.CONTROL_RANGE,
        evader_throttle: float | None = None,
        pursuer_propellant: float = C.PROPELLANT_UNITS,
        evader_propellant: float = C.PROPELLANT_UNITS,
        epoch_offset: float = 0.0,
        roll_deg: float | None = None,
    ) -> None:
        self.scenario = scenario if isinstance(scenario, Scenario) else lookup(scenario)
        pol = self.scenario.evader_policy
        self.capture_dist = _positive("capture_dist", capture_dist, allow_none=True)
        self.episode_timeout = _positive("episode_timeout", episode_timeout)
        self.evade_dist = _positive("evade_dist", evade_dist)
        self.control_range = _positive("control_range", control_range)
        if evader_throttle is None:
            evader_throttle = {E3: C.E3_THROTTLE, E4: C.E4_THROTTLE}.get(pol, 0.0)
        thr = _number(evader_throttle, "evader_throttle")
        if not 0.0 <= thr <= 1.0:
            raise ValueError(f"evader_throttle must be in [0, 1], got {thr}")
        self.evader_throttle = thr
        self.pursuer_propellant = _positive("pursuer_propellant", pursuer_propellant, allow_zero=True)
        self.evader_propellant = _positive("evader_propellant", evader_propellant, allow_zero=True)
        self.epoch_offset = _number(epoch_offset, "epoch_offset")
        self.roll_deg = self.scenario.roll_deg if roll_deg is None else _number(roll_deg, "roll_deg")
        self.params = D.make_params(
            pol,
            capture_dist=self.capture_dist,
            episode_timeout=self.episode_timeout,
            evade_dist=self.evade_dist,
            control_range=self.control_range,
            evader_throttle=self.evader_throttle,
            roll_deg=self.roll_deg,
        )
        sp, se = self.scenario.pursuer, self.scenario.evader
        rp, vp = elements_to_state(*sp)
        re, ve = elements_to_state(*se)
        self._epoch_state = np.concatenate([rp, vp, re, ve])

    def initial_state(self, options: Mapping[str, Any] | None) -> NDArray[np.float64]:
        """The 12 numbers [r_p, v_p, r_e, v_e] an episode starts from, given reset options."""
        options = dict(options or {})
        extra = [k for k in options if k not in RESET_OPTIONS]
        if extra:
            raise ValueError(f"unknown reset option(s) {extra!r}; allowed: {', '.join(RESET_OPTIONS)}")
        offset = _number(options.get("epoch_offset", self.epoch_offset), "epoch_offset")
        y = self._epoch_state.copy()
        if "pursuer_state" in options:
            y[0:6] = _state6(options["pursuer_state"], "pursuer_state")
        if "evader_state" in options:
            y[6:12] = _state6(options["evader_state"], "evader_state")
        if offset != 0.0:
            r, v = propagate(y.reshape(2, 6)[:, :3], y.reshape(2, 6)[:, 3:], offset)
            y = np.concatenate([r[0], v[0], r[1], v[1]])
        return y

    @property
    def uses_e2(self) -> bool:
        return self.scenario.evader_policy == E2


def observation_space() -> spaces.Box:
    """KSPDG's observation box: time, mass and propellant >= 0, then 12 unbounded numbers."""
    low = np.concatenate([np.zeros(3), np.full(12, -np.inf)])
    return spaces.Box(low=low, high=np.full(15, np.inf), dtype=np.float64)


def action_space() -> spaces.Dict:
    """KSPDG's Group1 action space (the plain 4-list form is accepted by ``step`` as well)."""
    return spaces.Dict(
        {
            "burn_vec": spaces.Box(
                low=np.array([-1.0, -1.0, -1.0, 0.0]), high=np.array([1.0, 1.0, 1.0, C.MAX_STEP_DURATION]), dtype=np.float64
            ),
            "ref_frame": spaces.Discrete(3),
            "vec_type": spaces.Discrete(2),
        }
    )


class PursuitEvasionEnv(gym.Env):
    """One KSPDG pe1 episode (see the module docstring for physics, spaces and options)."""

    metadata = {"render_modes": []}

    def __init__(self, scenario: str | Scenario = "pe1_e1_i3", render_mode: str | None = None, **options: Any) -> None:
        unknown = [k for k in options if k not in ENV_OPTIONS]
        if unknown:
            raise ValueError(f"unknown option(s) {unknown!r}; allowed: {', '.join(o for o in ENV_OPTIONS if o != 'render_mode')}")
        if render_mode is not None:
            raise ValueError(f"render_mode must be None (this simulator is headless), got {render_mode!r}")
        self.config = ScenarioConfig(scenario, **options)
        self.scenario = self.config.scenario
        self.render_mode = None
        self.observation_space = observation_space()
        self.action_space = action_space()
        self._params = self.config.params
        # one-row batches: the single env runs the batched kernel itself (same code, same bits)
        self._S1 = np.zeros((1, D.NSTATE))
        self._obs1 = np.zeros((1, D.NOBS))
        self._info1 = np.zeros((1, D.NINFO))
        self._cmd1 = np.zeros((1, D.NCMD))
        self._live1 = np.ones(1, dtype=np.bool_)
        self._state, self._obs, self._info, self._cmd = self._S1[0], self._obs1[0], self._info1[0], self._cmd1[0]
        self._set_buffer(D.new_e2_buffer(1))
        self._has_reset = False

    def _set_buffer(self, buf: NDArray[np.float64]) -> None:
        self._buf = buf
        self._buf1 = buf[None]

    # -- Gymnasium API ----------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[NDArray[np.float64], dict[str, float]]:
        """Start an episode at the scenario's orbits; E2's random stream is seeded from ``seed``."""
        y = self.config.initial_state(options)  # validate before touching anything
        super().reset(seed=seed)
        cfg = self.config
        D.reset_env(self._state, self._params, y, cfg.pursuer_propellant * C.KG_PER_UNIT,
                    cfg.evader_propellant * C.KG_PER_UNIT, self._buf, self._obs, self._info)
        if cfg.uses_e2:
            self._set_buffer(D.ensure_e2_coverage(self._state, D.new_e2_buffer(), self.np_random, 0.0))
            D.start_e2_if_in_range(self._state, self._params, self._buf)
        self._has_reset = True
        return self._obs.copy(), self._make_info()

    def step(self, action: Any) -> tuple[NDArray[np.float64], float, bool, bool, dict[str, float]]:
        """Hold the action's throttle for its duration, then return the Gymnasium 5-tuple."""
        if not self._has_reset:
            raise ValueError("call reset() before step(): the episode has not started")
        done = self._state[D.DONE]
        if done != 0.0:
            why = "captured" if done == 1.0 else "timed out"
            raise ValueError(f"the episode has ended ({why} at t = {self._state[D.T]:.3f} s); call reset() to start a new one")
        x, y, z, d, ref, vt = parse_action(action)
        cmd = self._cmd
        cmd[0], cmd[1], cmd[2], cmd[3], cmd[4], cmd[5] = x, y, z, d, ref, vt
        if self.config.uses_e2 and self._state[D.E2_COVER] < d + 2.0:
            buf = D.ensure_e2_coverage(self._state, self._buf, self.np_random, d)
            if buf is not self._buf:
                self._set_buffer(buf)
        D.step_rows(self._S1, self._params, self._cmd1, self._buf1, self._live1, self._obs1, self._info1)
        done = float(self._state[D.DONE])
        info = self._make_info()
        reward = -info["weighted_score"] if done != 0.0 else 0.0
        return self._obs.copy(), reward, done == 1.0, done == 2.0, info

    def close(self) -> None:
        """Nothing to release: the simulator holds no external resources."""

    # -- helpers ----------------------------------------------------------------------------

    def _make_info(self) -> dict[str, float]:
        return dict(zip(D.INFO_KEYS, map(float, self._info)))

    @property
    def state(self) -> NDArray[np.float64]:
        """A copy of the full internal state row (layout in ``sim.pe1.kernel``), for tests and replays."""
        return self._state.copy()

    @property
    def roll_deg(self) -> float:
        """The body-frame roll this env flies [deg] (the scenario's, or the ``roll_deg`` option)."""
        return self.config.roll_deg

    @property
    def mission_time(self) -> float:
        """Mission elapsed time [s]."""
        return float(self._state[D.T])

    @property
    def done(self) -> bool:
        """Whether the current episode has ended (captured or timed out)."""
        return bool(self._state[D.DONE] != 0.0)

    @property
    def evader_evading(self) -> bool:
        """Whether the evader is currently thrusting under its policy (E2 burst, E3 evading, E4)."""
        s, pol = self._state, self.scenario.evader_policy
        if s[D.PROP_E] <= 0.0:
            return False
        if pol == E2:
            return bool(s[D.E2_ACTIVE] == 1.0 and (s[D.E2_TF] != 0.0 or s[D.E2_TR] != 0.0 or s[D.E2_TU] != 0.0))
        if pol == E3:
            return bool(s[D.E3_ON] == 1.0 and self.config.evader_throttle > 0.0)
        return bool(pol == E4 and self.config.evader_throttle > 0.0)
