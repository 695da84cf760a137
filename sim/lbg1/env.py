"""KSPDG lbg1 lady-bandit-guard as a headless Gymnasium environment (single and batched).

## Description

Three spacecraft orbit Kerbin. The agent flies the **Bandit** and tries to come as close as it can
to the **Lady** while keeping away from the **Guard**, which defends her. This is the ``lbg1``
group of KSPDG (MIT Lincoln Laboratory), rebuilt to run without the game: LG0 (Lady and Guard
passive), LG1 (passive Lady, the Guard's heuristic pursuit) and LG2 (the LG1 Guard, and a Lady
who makes one evasive burn), each from the initial orbits I1 or I2.

LG3-LG6 are not here: KSPDG ships their Guards only as Pyarmor-obfuscated code (the changelog says
LG3's uses iLQGames), so they cannot be reproduced. ``guard_policy=`` plugs in a Guard of your own
instead (see *Arguments*).

## Physics

* Gravity, frame, integration: as pe1 (``sim.pe1.env``): Kerbin point mass, rhcbci,
  Kepler coasts, adaptive Dormand-Prince 5(4) during burns (``sim.lbg1.kernel``).
* **Bandit** and **Guard**: the pe1 RCS vehicle (6,685 kg, Isp 240 s, 8 kN forward/reverse, 4 kN
  lateral). The Bandit holds SAS "target" on the Lady: its nose tracks her and body-frame actions
  are relative to that nose, rolled by ``roll_deg`` about it by ``sim.frames``' rule (the one pe1
  uses). Nobody has measured the roll in an lbg1 save: the default is the value measured in real
  KSP on PE1 I3 (37.0 degrees, docs/kspdg.md), an assumption that may be off by tens of degrees;
  inertial and NTW actions do not depend on it. Pass ``roll_deg=`` if you have telemetry of your
  own (``python -m sim.fidelity`` infers it from a run).
* **Lady** ("SciSat", 4,210 kg: 2,010 kg of parts, 2,200 kg of liquid fuel and oxidizer), one
  LV-T91 "Cheetah" engine, no RCS. The engine figures are KSP's stock part data, not KSPDG's:
  125 kN vacuum thrust, vacuum Isp 354 s (36.0 kg/s at full throttle); check them against your
  KSP install and pass ``lady_engine_thrust`` / ``lady_engine_isp`` if they differ.
* **The LG1 Guard** (``LBG1_LG1_ParentEnv``), run on mission time on the physics-tick grid
  (0.02 s), where KSPDG runs it as a thread polling kRPC: engage the autopilot and wait 1 s, then
  repeat (1) zero-out: nose along -v (v = v_B - v_G), reverse RCS at ``pursuit_throttle`` until
  |v| < ``min_speed_thresh`` (0.2 m/s) or ``loop_timeout`` (30 s); (2) direct burn: point at the
  Bandit, wait ``reorient_time`` (1 s), then full forward at it until |v| > ``max_speed_thresh``
  (10 m/s), 30 s, or (after ``min_burn_time``, 1 s) the angle between -v and the line of sight
  exceeds ``ang_vel_pos_thresh`` (15 degrees); (3) coast until that angle exceeds 15 degrees.
  Attitude is ideal (the nose is where the autopilot is asked to point, at once).
* **The LG2 Lady** (``LBG1_LG2_ParentEnv``): every 0.1 s from the start she checks whether
  min(Lady-Bandit, Bandit-Guard distance) < 500 m; then 10 s later she fires the Cheetah at full
  throttle for 0.5 s (about 14.9 m/s, 18 kg) along her orbit normal or anti-normal (kRPC heading
  90 or 270 in her orbital frame), drawn with probability 1/2 from the episode's seed. Only
  after that burn does the LG1 Guard start (with its 1 s wait); without a detection it never
  moves.

## Action Space

KSPDG's ``Group1BaseEnv.vessel_step`` forms, exactly as pe1: ``{"burn_vec": [x, y, z, duration_s],
"ref_frame": 0|1|2, "vec_type": 0|1}`` (0 Bandit body: forward, right, down; 1 rhcbci; 2 NTW of the
Bandit's orbit; ``vec_type`` 1 = newtons) or a plain ``[t_forward, t_right, t_down, duration_s]``.

## Observation Space

``Box(21,)`` float64, KSPDG's ``LadyBanditGuardGroup1Env.get_observation``: ``[0]`` mission time
[s]; ``[1]`` Bandit mass [kg]; ``[2]`` Bandit monopropellant [units, 1,200 at start]; ``[3:6]``,
``[6:9]`` Bandit position [m], velocity [m/s]; ``[9:12]``, ``[12:15]`` the Lady's; ``[15:18]``,
``[18:21]`` the Guard's (rhcbci). ``sim.lbg1.env.OBS`` names the slices.

## Rewards and info

Reward 0 on every step, and minus ``weighted_score`` on the step that ends the episode (lower is
better): weighted_score = d_LB^2 + 1e6 / (d_BG + 0.1), with d_LB, d_BG the closest Lady-Bandit and
Bandit-Guard approaches. KSPDG's info keys carry KSPDG's *sampled* figures (its ``get_info`` runs
once at reset and at the end of every step): ``closest_lady_bandit_approach`` [m] and
``closest_lady_bandit_approach_time`` (mission time of that sample), ``closest_bandit_guard_approach``,
``minimum_lady_bandit_distance_speed_product`` (d_LB |v_B - v_L|, m^2/s), ``bandit_fuel_usage``,
``lady_fuel_usage``, ``guard_fuel_usage`` [kg], ``weighted_score``, ``is_episode_done``. The minima
over the continuous trajectory come as ``closest_lady_bandit_approach_continuous`` (and
``..._continuous_time``), ``closest_bandit_guard_approach_continuous`` (and ``..._time``) and
``weighted_score_continuous``. ``is_lady_captured`` and ``is_bandit_captured`` say how it ended.

## Starting State

KSPDG's ``lbg1_i{1,2}_init`` saves, at their universal time (I1 0.9 s, I2 1.54 s; the mission
clock equals it): I1 puts the Bandit on pe1 I1's elliptical pursuer orbit, the Lady on the circular
orbit and the Guard ("Bodyguard") 654.5 m ahead of her; I2 puts all three on one circular orbit,
the Bandit 2,618.0 m behind the Lady and the Guard 654.5 m behind her. ``reset(options=...)``
accepts ``epoch_offset`` (start at that universal time instead) and ``bandit_state`` /
``lady_state`` / ``guard_state`` (six numbers each, replacing the save's state at the start).

## Episode End

Terminated when the Lady-Bandit distance drops below ``lady_capture_dist`` (5 m, success) or the
Bandit-Guard distance below ``bandit_capture_dist`` (5 m, failure), both checked on the continuous
trajectory and the step cut at that instant; truncated at ``episode_timeout`` (240 s of mission
time). Stepping a finished episode raises ``ValueError``.

## Arguments

``sim.make("lbg1_lg1_i2", lady_capture_dist=5.0, bandit_capture_dist=5.0, episode_timeout=240.0,
pursuit_throttle=1.0, min_speed_thresh=0.2, max_speed_thresh=10.0, ang_vel_pos_thresh=0.2618,
loop_timeout=30.0, reorient_time=1.0, min_burn_time=1.0, bandit_propellant=1200.0,
guard_propellant=1200.0, lady_engine_thrust=125000.0, lady_engine_isp=354.0, physics_tick=0.02,
epoch_offset=None, guard_policy=None, guard_period=0.1, roll_deg=37.0)``. The Guard's options keep KSPDG's
constructor names (``ang_vel_pos_thresh`` in radians).

``guard_policy``: a callable that replaces the scenario's Guard (your LG3-LG6 stand-in). It is
called with the current 21-float observation at the start of every step and every
``guard_period`` seconds within it, and returns the Guard's thrust as an inertial (rhcbci) vector
in units of its 8 kN forward thrust (norm <= 1; the Guard turns its nose along it at once). In
``sim.make_vec`` it gets the (N, 21) batch and returns (N, 3).

Registered with Gymnasium as ``kspdg-sim/LBG1_LG{0,1,2}_I{1,2}-v0``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector.vector_env import AutoresetMode
from numpy.typing import NDArray

from sim import constants as C
from sim.lbg1 import kernel as K
from sim.frames import DEFAULT_ROLL_DEG, roll_pair
from sim.kepler import elements_to_state, propagate
from sim.lockstep import LockstepVectorEnv, batched_infos
from sim.pe1.env import _number, _positive, _state6, action_space, parse_action
from sim.scenarios import normalise, Elements, gym_id

__all__ = ["LadyBanditGuardEnv", "LadyBanditGuardVectorEnv", "LBG1Scenario", "SCENARIOS", "lookup", "OBS",
           "INFO_KEYS", "OPTIONS", "GUARD_PHASES", "LADY_PHASES"]

# ---- KSPDG's and KSP's figures -------------------------------------------------------------------
LADY_DRY_MASS = 2_010.0  # [kg] the SciSat's parts
LADY_PROPELLANT = 2_200.0  # [kg] LiquidFuel 198 + Oxidizer 242 units at 5 kg each
CHEETAH_THRUST = 125_000.0  # [N] LV-T91 vacuum thrust, KSP stock part data (not in KSPDG)
CHEETAH_ISP = 354.0  # [s] LV-T91 vacuum Isp, KSP stock part data
EVASION_DIST_THRESHOLD = 500.0  # [m] KSPDG lg2_envs
EVASION_CHECK_PERIOD = 0.1  # [s] the LG2 Lady's polling sleep
EVASION_BURN_DELAY = 10.0  # [s]
EVASION_BURN_DURATION = 0.5  # [s]
EVASION_THROTTLE = 1.0
GUARD_DEFAULTS = {  # LBG1_LG1_ParentEnv's constructor defaults
    "pursuit_throttle": 1.0, "min_speed_thresh": 0.2, "max_speed_thresh": 10.0,
    "ang_vel_pos_thresh": 15.0 * math.pi / 180.0, "loop_timeout": 30.0, "reorient_time": 1.0, "min_burn_time": 1.0,
}

OBS = {"time": 0, "mass": 1, "propellant": 2, "bandit_position": slice(3, 6), "bandit_velocity": slice(6, 9),
       "lady_position": slice(9, 12), "lady_velocity": slice(12, 15), "guard_position": slice(15, 18),
       "guard_velocity": slice(18, 21)}
INFO_KEYS = (*K.INFO_KEYS, "is_episode_done", "is_lady_captured", "is_bandit_captured")
OPTIONS = ("lady_capture_dist", "bandit_capture_dist", "episode_timeout", *GUARD_DEFAULTS, "bandit_propellant",
           "guard_propellant", "lady_engine_thrust", "lady_engine_isp", "physics_tick", "epoch_offset",
           "guard_policy", "guard_period", "roll_deg")
RESET_OPTIONS = ("epoch_offset", "bandit_state", "lady_state", "guard_state")
GUARD_PHASES = {K.G_OFF: "passive", K.G_WAIT: "engaging", K.G_ZERO: "zero-out", K.G_TURN: "turning",
                K.G_BURN: "direct burn", K.G_COAST: "coast", K.G_EXT: "plug-in"}
LADY_PHASES = {K.L_IDLE: "passive", K.L_WATCH: "watching", K.L_ARMED: "burn pending", K.L_BURN: "burning",
               K.L_SPENT: "burn done"}


@dataclass(frozen=True)
class LBG1Scenario:
    """One lbg1 environment: the Lady-Guard policy LG0-LG2 and the initial orbits I1/I2."""

    name: str
    lady_guard: int  # 0, 1 or 2
    initial_orbits: int
    bandit: Elements
    lady: Elements
    guard: Elements
    epoch: float  # universal time of the elements [s]
    start_time: float  # universal time of the save, where the mission clock starts [s]
    description: str

    @property
    def gym_id(self) -> str:
        """The Gymnasium id this scenario is registered under."""
        return gym_id(self.name)

    @property
    def kspdg_class(self) -> str:
        """KSPDG's class name for the same scenario (e.g. ``LBG1_LG1_I2_Env``)."""
        return f"LBG1_LG{self.lady_guard}_I{self.initial_orbits}_Env"

    @property
    def guard_policy(self) -> int:
        return K.GUARD_PASSIVE if self.lady_guard == 0 else K.GUARD_HEURISTIC

    @property
    def lady_policy(self) -> int:
        return K.LADY_EVASIVE if self.lady_guard == 2 else K.LADY_PASSIVE


#: (Bandit, Lady, Guard elements, their epoch, the save's UT, description) from lbg1_i{1,2}_init.sfs
INITIAL_ORBITS: dict[int, tuple[Elements, Elements, Elements, float, float, str]] = {
    1: (
        Elements(724999.90000000002, 0.034483000636100769, 0.0001, 180.0, 0.0, 2.7743753789701864),
        Elements(750000.0, 0.0, 0.0001, 180.0, 0.0, 2.7925268031909272),
        Elements(750000.0, 0.0, 0.0001, 180.0, 0.0, 2.7933994678169247),
        0.0, 0.9,
        "Bandit on an ellipse below the Lady's circular orbit (pe1 I1), the Guard 654.5 m ahead of her",
    ),
    2: (
        Elements(750000.00038436183, 2.1123697265882874e-09, 0.00010001254264300554, 258.95665810750887,
                 0.019710607302272365, 1.415094163280219),
        Elements(749999.99652801652, 2.6933647801411643e-09, 0.00010197315771026238, 187.78856415210598,
                 2.8767727932516891, 2.6108372422869954),
        Elements(749999.99959744024, 4.6690382756847644e-10, 0.00010001245149471835, 116.10139462256683,
                 0.019724520350280272, 3.9110066183478152),
        1.54, 1.54,
        "one circular orbit: the Bandit 2,618 m behind the Lady, the Guard 654.5 m behind her",
    ),
}
POLICY_TEXT = {0: "Lady and Guard passive", 1: "passive Lady, heuristic Guard pursuit",
               2: "LG1 Guard, Lady makes one evasive burn when the Bandit comes within 500 m"}
SCENARIOS: dict[str, LBG1Scenario] = {}
for _g in range(3):
    for _i, (_b, _l, _gd, _ep, _ut, _desc) in INITIAL_ORBITS.items():
        SCENARIOS[f"lbg1_lg{_g}_i{_i}"] = LBG1Scenario(
            f"lbg1_lg{_g}_i{_i}", _g, _i, _b, _l, _gd, _ep, _ut, f"LG{_g} ({POLICY_TEXT[_g]}); I{_i}: {_desc}")


def lookup(name: str) -> LBG1Scenario:
    """Find an lbg1 scenario by ``lbg1_lg1_i2``, ``LBG1_LG1_I2_V1``, ``LBG1_LG1_I2_Env`` or its Gymnasium id."""
    key = normalise(name) if isinstance(name, str) else ""
    if key not in SCENARIOS:
        if key.startswith("lbg1_lg") and key[7:8] in "3456" and key[7:8]:
            raise ValueError(
                f"{name!r}: KSPDG's LG3-LG6 Guards are obfuscated (Pyarmor) and cannot be reproduced; fly "
                f"lbg1_lg1_i{key[-1] if key[-1] in '12' else 2} with guard_policy=<your callable> instead "
                "(see sim.lbg1.env)")
        raise ValueError(f"unknown lbg1 scenario {name!r}; valid names: {', '.join(SCENARIOS)}")
    return SCENARIOS[key]


def observation_space() -> spaces.Box:
    """KSPDG's lbg1 box: time, mass and propellant >= 0, then 18 unbounded numbers."""
    low = np.concatenate([np.zeros(3), np.full(18, -np.inf)])
    return spaces.Box(low=low, high=np.full(K.NOBS, np.inf), dtype=np.float64)


class LBG1Config:
    """Validated options of one lbg1 environment, shared by the single and the batched env."""

    def __init__(self, scenario: str | LBG1Scenario = "lbg1_lg1_i2", *,
                 lady_capture_dist: float | None = C.CAPTURE_DIST, bandit_capture_dist: float | None = C.CAPTURE_DIST,
                 episode_timeout: float = C.EPISODE_TIMEOUT, bandit_propellant: float = C.PROPELLANT_UNITS,
                 guard_propellant: float = C.PROPELLANT_UNITS, lady_engine_thrust: float = CHEETAH_THRUST,
                 lady_engine_isp: float = CHEETAH_ISP, physics_tick: float = C.PHYSICS_TICK,
                 epoch_offset: float | None = None, guard_policy: Callable[[NDArray], Any] | None = None,
                 guard_period: float = 0.1, roll_deg: float | None = None, **guard: float) -> None:
        self.scenario = scenario if isinstance(scenario, LBG1Scenario) else lookup(scenario)
        unknown = [k for k in guard if k not in GUARD_DEFAULTS]
        if unknown:
            raise ValueError(f"unknown option(s) {unknown!r}; allowed: {', '.join(OPTIONS)}")
        g = {**GUARD_DEFAULTS, **{k: _positive(k, v, allow_zero=k in ("min_speed_thresh", "reorient_time",
                                                                      "min_burn_time")) for k, v in guard.items()}}
        if g["pursuit_throttle"] > 1.0:
            raise ValueError(f"pursuit_throttle must be in (0, 1], got {g['pursuit_throttle']}")
        if guard_policy is not None and not callable(guard_policy):
            raise ValueError(f"guard_policy must be a callable obs -> inertial throttle (3,), got {guard_policy!r}")
        self.guard_policy = guard_policy
        self.guard_period = _positive("guard_period", guard_period)
        self.lady_capture_dist = _positive("lady_capture_dist", lady_capture_dist, allow_none=True)
        self.bandit_capture_dist = _positive("bandit_capture_dist", bandit_capture_dist, allow_none=True)
        self.episode_timeout = _positive("episode_timeout", episode_timeout)
        self.propellant = np.array([_positive("bandit_propellant", bandit_propellant, allow_zero=True) * C.KG_PER_UNIT,
                                    LADY_PROPELLANT,
                                    _positive("guard_propellant", guard_propellant, allow_zero=True) * C.KG_PER_UNIT])
        tick = _positive("physics_tick", physics_tick)
        self.epoch_offset = self.scenario.start_time if epoch_offset is None else _number(epoch_offset, "epoch_offset")
        sc = self.scenario
        p = np.zeros(K.NPARAM)
        p[K.P_MU] = C.MU_KERBIN
        p[K.P_CAP_L] = -1.0 if self.lady_capture_dist is None else self.lady_capture_dist
        p[K.P_CAP_B] = -1.0 if self.bandit_capture_dist is None else self.bandit_capture_dist
        p[K.P_TIMEOUT] = self.episode_timeout
        p[K.P_DRY] = C.DRY_MASS
        p[K.P_FF], p[K.P_FB] = C.THRUST_FORWARD, C.THRUST_REVERSE
        p[K.P_FR], p[K.P_FL] = C.THRUST_RIGHT, C.THRUST_LEFT
        p[K.P_FD], p[K.P_FU] = C.THRUST_DOWN, C.THRUST_UP
        p[K.P_VEX] = C.EXHAUST_VELOCITY
        p[K.P_DRY_L] = LADY_DRY_MASS
        p[K.P_LF] = _positive("lady_engine_thrust", lady_engine_thrust)
        p[K.P_LVEX] = C.G0 * _positive("lady_engine_isp", lady_engine_isp)
        p[K.P_GUARD] = K.GUARD_EXTERNAL if guard_policy is not None else sc.guard_policy
        p[K.P_LADY] = sc.lady_policy
        p[K.P_GTHR] = g["pursuit_throttle"]
        p[K.P_VMIN] = g["min_speed_thresh"]
        p[K.P_VMAX] = g["max_speed_thresh"]
        p[K.P_COSANG] = math.cos(g["ang_vel_pos_thresh"])
        p[K.P_LOOP] = g["loop_timeout"]
        p[K.P_REORIENT] = g["reorient_time"]
        p[K.P_MINBURN] = g["min_burn_time"]
        p[K.P_TICK] = tick
        p[K.P_EDIST] = EVASION_DIST_THRESHOLD
        p[K.P_ECHECK] = EVASION_CHECK_PERIOD
        p[K.P_EDELAY] = EVASION_BURN_DELAY
        p[K.P_EDUR] = EVASION_BURN_DURATION
        p[K.P_ETHR] = EVASION_THROTTLE
        p[K.P_ATOL_R], p[K.P_ATOL_V] = 1e-6, 1e-9
        p[K.P_HMAX] = C.MAX_STEP_DURATION
        p[K.P_KG_UNIT] = C.KG_PER_UNIT
        self.roll_deg = DEFAULT_ROLL_DEG if roll_deg is None else _number(roll_deg, "roll_deg")
        p[K.P_COSG], p[K.P_SING] = roll_pair(self.roll_deg)
        self.params = p
        self._epoch_state = np.concatenate([np.concatenate(elements_to_state(*e)) for e in (sc.bandit, sc.lady, sc.guard)])

    def initial_state(self, options: Mapping[str, Any] | None) -> tuple[NDArray[np.float64], float]:
        """The 18 numbers [Bandit, Lady, Guard] an episode starts from, and its start time."""
        options = dict(options or {})
        extra = [k for k in options if k not in RESET_OPTIONS]
        if extra:
            raise ValueError(f"unknown reset option(s) {extra!r}; allowed: {', '.join(RESET_OPTIONS)}")
        start = _number(options.get("epoch_offset", self.epoch_offset), "epoch_offset")
        y = self._epoch_state.reshape(3, 6).copy()
        dt = start - self.scenario.epoch
        if dt != 0.0:
            r, v = propagate(y[:, :3], y[:, 3:], dt)
            y = np.concatenate([r, v], axis=1)
        for i, key in enumerate(("bandit_state", "lady_state", "guard_state")):
            if key in options:
                y[i] = _state6(options[key], key)
        return y.reshape(18), start


def _info_dict(info: NDArray, done: float) -> dict[str, Any]:
    out: dict[str, Any] = {k: float(info[i]) for i, k in enumerate(K.INFO_KEYS)}
    out["is_episode_done"] = bool(done != 0.0)
    out["is_lady_captured"] = bool(done == K.DONE_LADY)
    out["is_bandit_captured"] = bool(done == K.DONE_BANDIT)
    return out


def _guard_command(policy: Callable[[NDArray], Any], obs: NDArray, shape: tuple[int, ...]) -> NDArray[np.float64]:
    """The plug-in Guard's answer, checked: finite numbers of the right shape."""
    try:
        out = np.asarray(policy(obs.copy()), dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"guard_policy must return numbers (an inertial throttle {shape}); it raised {exc!r}") from None
    if out.shape != shape or not np.all(np.isfinite(out)):
        raise ValueError(f"guard_policy must return finite numbers of shape {shape} (inertial throttle, norm <= 1), "
                         f"got {out!r}")
    return out


_NCMD = K.NCMD + 1  # the action's 6 numbers plus "sample at the end" (the end of the agent's step)


class LadyBanditGuardEnv(gym.Env):
    """One KSPDG lbg1 episode (see the module docstring for physics, spaces and options)."""

    metadata = {"render_modes": []}

    def __init__(self, scenario: str | LBG1Scenario = "lbg1_lg1_i2", render_mode: str | None = None, **options: Any) -> None:
        unknown = [k for k in options if k not in OPTIONS]
        if unknown:
            raise ValueError(f"unknown option(s) {unknown!r}; allowed: {', '.join(OPTIONS)}")
        if render_mode is not None:
            raise ValueError(f"render_mode must be None (this simulator is headless), got {render_mode!r}")
        self.config = LBG1Config(scenario, **options)
        self.scenario = self.config.scenario
        self.roll_deg = self.config.roll_deg  # the Bandit's body-frame roll [deg]
        self.render_mode = None
        self.observation_space = observation_space()
        self.action_space = action_space()
        self._params = self.config.params
        self._S1 = np.zeros((1, K.NSTATE))
        self._obs1 = np.zeros((1, K.NOBS))
        self._info1 = np.zeros((1, K.NINFO))
        self._cmd1 = np.zeros((1, _NCMD))
        self._live1 = np.ones(1, dtype=np.bool_)
        self._state, self._obs, self._info, self._cmd = self._S1[0], self._obs1[0], self._info1[0], self._cmd1[0]
        self._has_reset = False

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[NDArray[np.float64], dict[str, Any]]:
        """Start an episode at the save's orbits and time; the LG2 Lady's burn side comes from ``seed``."""
        y, t0 = self.config.initial_state(options)  # validate before touching anything
        super().reset(seed=seed)
        lady_dir = 1.0 if self.np_random.random() < 0.5 else -1.0
        K.reset_row(self._state, self._params, y, self.config.propellant, t0, lady_dir, self._obs, self._info)
        self._has_reset = True
        return self._obs.copy(), _info_dict(self._info, self._state[K.DONE])

    def step(self, action: Any) -> tuple[NDArray[np.float64], float, bool, bool, dict[str, Any]]:
        """Hold the action's throttle for its duration, then return the Gymnasium 5-tuple."""
        if not self._has_reset:
            raise ValueError("call reset() before step(): the episode has not started")
        done = self._state[K.DONE]
        if done != 0.0:
            why = {K.DONE_LADY: "Lady captured", K.DONE_BANDIT: "Bandit captured"}.get(done, "timed out")
            raise ValueError(f"the episode has ended ({why} at t = {self._state[K.T]:.3f} s); call reset() to start a new one")
        cmd = self._cmd
        cmd[:6] = parse_action(action)
        cmd[6] = 1.0
        policy = self.config.guard_policy
        if policy is None:
            K.step_rows(self._S1, self._params, self._cmd1, self._live1, self._obs1, self._info1)
        else:
            self._step_with_plugin(policy)
        done = float(self._state[K.DONE])
        info = _info_dict(self._info, done)
        reward = -info["weighted_score"] if done != 0.0 else 0.0
        return self._obs.copy(), reward, done in (K.DONE_LADY, K.DONE_BANDIT), done == K.DONE_TIMEOUT, info

    def _step_with_plugin(self, policy: Callable[[NDArray], Any]) -> None:
        """The step in ``guard_period`` chunks, asking the plug-in Guard before each one."""
        remaining = float(self._cmd[3])
        K.to_body_rows(self._S1, self._params, self._cmd1, self._live1)  # converted once, at the step start
        period = self.config.guard_period
        while True:
            chunk = min(period, remaining)
            remaining -= chunk
            self._state[K.GX:K.GZ + 1] = _guard_command(policy, self._obs, (3,))
            self._cmd[3] = chunk
            self._cmd[6] = 1.0 if remaining <= 1e-12 else 0.0
            K.step_rows(self._S1, self._params, self._cmd1, self._live1, self._obs1, self._info1)
            if self._cmd[6] == 1.0 or self._state[K.DONE] != 0.0:
                return

    def close(self) -> None:
        """Nothing to release: the simulator holds no external resources."""

    @property
    def state(self) -> NDArray[np.float64]:
        """A copy of the full internal state row (layout in ``sim.lbg1.kernel``)."""
        return self._state.copy()

    @property
    def mission_time(self) -> float:
        """Mission elapsed time [s]."""
        return float(self._state[K.T])

    @property
    def done(self) -> bool:
        """Whether the current episode has ended."""
        return bool(self._state[K.DONE] != 0.0)

    @property
    def guard_phase(self) -> str:
        """The Guard's current phase: passive, engaging, zero-out, turning, direct burn, coast or plug-in."""
        return GUARD_PHASES[int(self._state[K.G_MODE])]

    @property
    def lady_phase(self) -> str:
        """The Lady's: passive, watching, burn pending, burning or burn done."""
        return LADY_PHASES[int(self._state[K.L_MODE])]

    @property
    def lady_detection_time(self) -> float | None:
        """When the LG2 Lady detected the Bandit (None before that, or in LG0/LG1)."""
        return float(self._state[K.L_TRIG]) if self._state[K.L_MODE] >= K.L_ARMED else None


class LadyBanditGuardVectorEnv(LockstepVectorEnv):
    """``num_envs`` lbg1 episodes stepped in lockstep; the same kernel as the single env, bit for bit."""

    def __init__(self, scenario: str | LBG1Scenario = "lbg1_lg1_i2", num_envs: int = 1, *,
                 autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP, parallel: bool | int | None = None,
                 **options: Any) -> None:
        unknown = [k for k in options if k not in OPTIONS]
        if unknown:
            raise ValueError(f"unknown option(s) {unknown!r}; allowed: {', '.join(OPTIONS)}")
        self.config = LBG1Config(scenario, **options)
        self.scenario = self.config.scenario
        self.roll_deg = self.config.roll_deg  # the Bandit's body-frame roll [deg]
        self._init_lockstep(num_envs, autoreset_mode, parallel, observation_space(), action_space(), _NCMD)
        n = self.num_envs
        self._params = self.config.params
        self._S = np.zeros((n, K.NSTATE))
        self._obs = np.zeros((n, K.NOBS))
        self._info = np.zeros((n, K.NINFO))

    def _initial(self, options: dict[str, Any]) -> tuple[NDArray[np.float64], float]:
        return self.config.initial_state(options)

    def _reset_row(self, i: int, start: tuple[NDArray[np.float64], float]) -> None:
        y, t0 = start
        lady_dir = 1.0 if self._rngs[i].random() < 0.5 else -1.0
        K.reset_row(self._S[i], self._params, y, self.config.propellant, t0, lady_dir, self._obs[i], self._info[i])

    def _done_codes(self) -> NDArray[np.float64]:
        return self._S[:, K.DONE]

    def _kernel(self, rows: slice, live: NDArray[np.bool_]) -> None:
        K.step_rows(self._S[rows], self._params, self._cmd[rows], live[rows], self._obs[rows], self._info[rows])

    def _run(self, live: NDArray[np.bool_]) -> None:
        self._cmd[:, 6] = 1.0
        policy = self.config.guard_policy
        if policy is None:
            super()._run(live)
            return
        remaining = self._cmd[:, 3].copy()
        K.to_body_rows(self._S, self._params, self._cmd, live)
        active = live.copy()
        n = self.num_envs
        while active.any():
            chunk = np.minimum(self.config.guard_period, remaining)
            remaining -= chunk
            command = _guard_command(policy, self._obs, (n, 3))
            self._S[active, K.GX:K.GZ + 1] = command[active]
            self._cmd[:, 3] = chunk
            self._cmd[:, 6] = np.where(remaining <= 1e-12, 1.0, 0.0)
            super()._run(active)
            active &= (remaining > 1e-12) & (self._S[:, K.DONE] == 0.0)

    def _outcome(self, live: NDArray[np.bool_]) -> tuple[NDArray, NDArray, NDArray]:
        done = self._S[:, K.DONE]
        rewards = np.where(live & (done != 0.0), -self._info[:, 7], 0.0)
        return rewards, (done == K.DONE_LADY) | (done == K.DONE_BANDIT), done == K.DONE_TIMEOUT

    def _observations(self) -> NDArray[np.float64]:
        return self._obs.copy()

    def _infos(self) -> dict[str, NDArray]:
        done = self._S[:, K.DONE]
        values = {k: self._info[:, i] for i, k in enumerate(K.INFO_KEYS)}
        values.update(is_episode_done=done != 0.0, is_lady_captured=done == K.DONE_LADY,
                      is_bandit_captured=done == K.DONE_BANDIT)
        return batched_infos(values)

    @property
    def states(self) -> NDArray[np.float64]:
        """A copy of every row's internal state (layout in ``sim.lbg1.kernel``)."""
        return self._S.copy()


GYM_IDS = tuple(gym_id(n) for n in SCENARIOS)
