"""The world `agent serve` flies: KSPDG's vessels in Kerbin orbit, each under the controls its
clients set, advanced on KSP's 0.02 s physics tick as wall-clock time passes.

Why a world of its own and not a `sim` env: in the game every vessel is flown by somebody's kRPC
calls (the agent's environment, KSPDG's bot threads), so the server holds no policy; `sim`'s envs
have KSPDG's bots built into their kernels. The physics is `sim`'s: its starting states, its
vehicles' figures (`sim.constants`, the Lady's Cheetah in `sim.lbg1.env`), its body-frame
rule and roll per scenario (`sim.frames.axes_scalar`, `sim.roll_of`), its Sun (`sim.sb1.sun`).

Everything here is in KSPDG's right-handed Kerbin-centred inertial frame (rhcbci); `frames.py`
turns it into kRPC's left-handed frames at the wire.

Attitude is ideal, as in `sim` (docs/kspdg.md): a vessel's nose is where its SAS mode or autopilot
asks at every tick, so `AutoPilot.error` is 0 once engaged; the roll about the nose follows the
simulator's one rule with the scenario's angle. Thrust is held constant in inertial space over a
tick (RK4 with two-body gravity); a control set between ticks acts from the next tick, as in KSP.
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from numpy.typing import NDArray

from sim import constants as C
from sim import frames as F
from sim.sb1 import sun as S

__all__ = ["PHYSICS_TICK", "Control", "AutoPilot", "Vessel", "World", "SAS_MODES"]

PHYSICS_TICK: float = C.PHYSICS_TICK  # KSP's physics step [s]
_MU = C.MU_KERBIN

#: kRPC's SpaceCenter.SASMode values (krpc.services.spacecenter.SASMode)
SAS_MODES = {"stability_assist": 0, "maneuver": 1, "prograde": 2, "retrograde": 3, "normal": 4,
             "anti_normal": 5, "radial": 6, "anti_radial": 7, "target": 8, "anti_target": 9}


def _unit(x: NDArray) -> NDArray:
    n = float(np.linalg.norm(x))
    return x / n if n > 0.0 else x


@dataclass
class Control:
    """What a client sets through `Vessel.control` (kRPC's Control): RCS translation per body axis
    (forward, right, up in [-1, 1]), the main throttle, the RCS and SAS switches, SAS's mode, and the
    rotation commands (accepted, but the ideal attitude ignores them, as `sim` does)."""

    forward: float = 0.0
    right: float = 0.0
    up: float = 0.0
    throttle: float = 0.0
    rcs: bool = False
    sas: bool = False
    sas_mode: int = 0
    pitch: float = 0.0
    yaw: float = 0.0
    roll: float = 0.0


@dataclass
class AutoPilot:
    """kRPC's AutoPilot: a target direction in a reference frame, or pitch and heading in it."""

    engaged: bool = False
    frame: object | None = None  # a frames.Frame
    direction: tuple[float, float, float] | None = None  # in `frame`'s (left-handed) axes
    pitch: float = 0.0
    heading: float = 0.0
    roll: float = float("nan")


@dataclass
class Vessel:
    """One vessel: its state, tank, propulsion and the controls its clients set."""

    name: str
    r: NDArray[np.float64]
    v: NDArray[np.float64]
    dry_mass: float  # [kg]
    mono: float  # monopropellant [kg] (RCS)
    roll_deg: float
    rcs: bool = True  # has the RCS vehicle's nozzles
    liquid: float = 0.0  # liquid fuel + oxidizer [kg] (the Lady's engine)
    engine_thrust: float = 0.0  # [N], vacuum
    engine_isp: float = 0.0  # [s]
    engine_active: bool = False
    nose: NDArray[np.float64] = field(default_factory=lambda: np.array([1.0, 0.0, 0.0]))
    control: Control = field(default_factory=Control)
    autopilot: AutoPilot = field(default_factory=AutoPilot)
    launch_ut: float = 0.0  # mission elapsed time counts from here

    def __post_init__(self) -> None:
        g = math.radians(self.roll_deg)
        self.cos_g, self.sin_g = math.cos(g), math.sin(g)

    @property
    def mass(self) -> float:
        """Total mass [kg]: dry, monopropellant and the engine's propellant."""
        return self.dry_mass + self.mono + self.liquid

    def axes(self) -> NDArray[np.float64]:
        """Body axes (rows forward, right, down) in rhcbci: the simulator's roll rule."""
        r, v, f = self.r, self.v, self.nose
        a = F.axes_scalar(r[0], r[1], r[2], v[0], v[1], v[2], f[0], f[1], f[2], self.cos_g, self.sin_g)
        return np.array(a).reshape(3, 3)


class World:
    """The vessels of one loaded save, advanced in whole physics ticks to the wall clock.

    Every read and write goes through `lock`; `advance()` brings the world to the present first,
    so each client call sees the world as of its arrival (to within a tick). `time_scale` mission
    seconds pass per wall second.
    """

    def __init__(self, time_scale: float = 1.0, clock: Callable[[], float] = time.monotonic) -> None:
        if not (time_scale > 0.0 and math.isfinite(time_scale)):
            raise ValueError(f"time_scale must be a positive number, got {time_scale}")
        self.lock = threading.RLock()
        self.time_scale = float(time_scale)
        self.clock = clock
        self.vessels: list[Vessel] = []
        self.active: Vessel | None = None
        self.target: Vessel | None = None
        self.ut0 = 0.0
        self.ticks = 0
        self.wall0 = clock()
        self.lateness: list[float] | None = None  # set to a list to record how late each tick ran [s]

    # -- time -----------------------------------------------------------------------------------

    @property
    def ut(self) -> float:
        """Universal time [s] of the world's current tick."""
        return self.ut0 + self.ticks * PHYSICS_TICK

    def due_ticks(self) -> int:
        """Ticks the wall clock has passed since the save was loaded."""
        return int(math.floor((self.clock() - self.wall0) * self.time_scale / PHYSICS_TICK + 1e-9))

    def advance(self) -> int:
        """Run every physics tick that is due; returns how many ran."""
        with self.lock:
            n = self.due_ticks() - self.ticks
            for _ in range(max(0, n)):
                self._tick()
                if self.lateness is not None:  # tick k is due once the clock has passed its end
                    due = self.wall0 + self.ticks * PHYSICS_TICK / self.time_scale
                    self.lateness.append(self.clock() - due)
            return max(0, n)

    def reset(self, vessels: list[Vessel], ut0: float, active: Vessel | None, target: Vessel | None) -> None:
        """Start a loaded save: its vessels at universal time `ut0`, the clock from now."""
        with self.lock:
            self.vessels, self.ut0, self.ticks = vessels, float(ut0), 0
            self.active, self.target = active, target
            self.wall0 = self.clock()

    # -- attitude -------------------------------------------------------------------------------

    def _wanted_nose(self, ves: Vessel) -> NDArray[np.float64] | None:
        """Where the autopilot or SAS points the nose now (None: it holds its attitude)."""
        ap = ves.autopilot
        if ap.engaged and ap.frame is not None:
            axes = ap.frame.axes(self)
            if ap.direction is not None:
                d = np.asarray(ap.direction, dtype=np.float64)
            else:  # kRPC's convention: pitch above the frame's y-z plane, heading from y toward z
                p, h = math.radians(ap.pitch), math.radians(ap.heading)
                d = np.array([math.sin(p), math.cos(p) * math.cos(h), math.cos(p) * math.sin(h)])
            w = axes.T @ d
            return w if np.linalg.norm(w) > 0.0 else None
        c = ves.control
        if not c.sas:
            return None
        r, v = ves.r, ves.v
        mode = c.sas_mode
        if mode in (SAS_MODES["prograde"], SAS_MODES["retrograde"]):
            return v if mode == SAS_MODES["prograde"] else -v
        if mode in (SAS_MODES["normal"], SAS_MODES["anti_normal"]):
            h = np.cross(r, v)
            return h if mode == SAS_MODES["normal"] else -h
        if mode in (SAS_MODES["radial"], SAS_MODES["anti_radial"]):
            n = F.ntw_axes(r, v)[0]
            return n if mode == SAS_MODES["radial"] else -n
        if mode in (SAS_MODES["target"], SAS_MODES["anti_target"]):
            if ves is self.active and self.target is not None and self.target is not ves:
                d = self.target.r - r
                return d if mode == SAS_MODES["target"] else -d
        return None  # stability assist, maneuver, or no target: hold

    def point(self, ves: Vessel) -> None:
        """Turn the nose to where it is asked (ideal attitude)."""
        want = self._wanted_nose(ves)
        if want is not None and np.linalg.norm(want) > 1e-9:
            ves.nose = _unit(np.asarray(want, dtype=np.float64))

    # -- physics --------------------------------------------------------------------------------

    def _thrust(self, ves: Vessel) -> tuple[NDArray[np.float64], float, float]:
        """Inertial force [N] and monopropellant and engine flows [kg/s] over the coming tick."""
        force = np.zeros(3)
        mono_flow = eng_flow = 0.0
        c = ves.control
        if ves.rcs and c.rcs and ves.mono > 0.0:
            tf = min(1.0, max(-1.0, c.forward))
            tr = min(1.0, max(-1.0, c.right))
            td = -min(1.0, max(-1.0, c.up))
            ff = tf * (C.THRUST_FORWARD if tf >= 0.0 else C.THRUST_REVERSE)
            fr = tr * (C.THRUST_RIGHT if tr >= 0.0 else C.THRUST_LEFT)
            fd = td * (C.THRUST_DOWN if td >= 0.0 else C.THRUST_UP)
            if ff or fr or fd:
                ax = ves.axes()
                mono_flow = (abs(ff) + abs(fr) + abs(fd)) / C.EXHAUST_VELOCITY
                scale = min(1.0, ves.mono / (mono_flow * PHYSICS_TICK))
                force += scale * (ff * ax[0] + fr * ax[1] + fd * ax[2])
                mono_flow *= scale
        thr = min(1.0, max(0.0, c.throttle))
        if ves.engine_active and thr > 0.0 and ves.liquid > 0.0 and ves.engine_thrust > 0.0:
            f = thr * ves.engine_thrust
            eng_flow = f / (C.G0 * ves.engine_isp)
            scale = min(1.0, ves.liquid / (eng_flow * PHYSICS_TICK))
            force += scale * f * ves.nose
            eng_flow *= scale
        return force, mono_flow, eng_flow

    def _tick(self) -> None:
        """One physics tick of every vessel: point, thrust, RK4 over the tick, burn propellant."""
        h = PHYSICS_TICK
        n = len(self.vessels)
        if n == 0:
            self.ticks += 1
            return
        for ves in self.vessels:
            self.point(ves)
        acc = np.zeros((n, 3))
        flows = []
        for i, ves in enumerate(self.vessels):
            force, mono_flow, eng_flow = self._thrust(ves)
            acc[i] = force / ves.mass
            flows.append((mono_flow, eng_flow))
        r = np.array([ves.r for ves in self.vessels])
        v = np.array([ves.v for ves in self.vessels])

        def deriv(rr: NDArray, vv: NDArray) -> tuple[NDArray, NDArray]:
            d = np.linalg.norm(rr, axis=1, keepdims=True)
            return vv, -_MU * rr / d**3 + acc

        k1r, k1v = deriv(r, v)
        k2r, k2v = deriv(r + 0.5 * h * k1r, v + 0.5 * h * k1v)
        k3r, k3v = deriv(r + 0.5 * h * k2r, v + 0.5 * h * k2v)
        k4r, k4v = deriv(r + h * k3r, v + h * k3v)
        r = r + h / 6.0 * (k1r + 2 * k2r + 2 * k3r + k4r)
        v = v + h / 6.0 * (k1v + 2 * k2v + 2 * k3v + k4v)
        for i, ves in enumerate(self.vessels):
            ves.r, ves.v = r[i], v[i]
            mono_flow, eng_flow = flows[i]
            ves.mono = max(0.0, ves.mono - mono_flow * h)
            ves.liquid = max(0.0, ves.liquid - eng_flow * h)
        self.ticks += 1

    # -- what clients read ----------------------------------------------------------------------

    def sun_position(self) -> NDArray[np.float64]:
        """The Sun's centre relative to Kerbin's [m] (rhcbci), now."""
        return S.sun_position(self.ut)
