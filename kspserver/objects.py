"""The remote objects clients hold: vessels and their parts of kRPC's API, celestial bodies and
reference frames, each a uint64 id on the wire.

kRPC's reference frames are left-handed: Kerbin's non-rotating frame is KSPDG's rhcbci with y and
z swapped (`kspdg.utils.utils.convert_lhcbci_to_rhcbci`); a vessel's frame has x right, y forward
(the nose), z down; a vessel's orbital frame has x anti-radial (toward Kerbin), y prograde, z the
orbit normal (KSPDG's `convert_lhntw_to_rhntw` negates x of the NTW frame). A frame here is its
origin (position and velocity in rhcbci) and its three axes as rows in rhcbci. Frames carry no
angular velocity: a velocity in a vessel frame is the inertial difference turned into its axes
(kRPC does the same for the orbital frame; the reference notes in docs/kspdg-server.md).
"""
from __future__ import annotations

import itertools
import threading
from typing import Any

import numpy as np
from numpy.typing import NDArray

from kspserver.world import Vessel, World
from sim import frames as F
from sim.sb1 import sun as S

__all__ = ["Registry", "Frame", "Body", "VesselObj", "Part", "LH_CBCI"]

#: rows: kRPC's left-handed Kerbin-centred axes in rhcbci (x, then rhcbci z, then rhcbci y)
LH_CBCI = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])


class Remote:
    """Anything a client can hold: `krpc_class` is its kRPC class name, `_object_id` its wire id."""

    krpc_class = ""
    _object_id = 0


class Registry:
    """Object ids: stable for an object's life, never reused, 0 meaning None (as in kRPC)."""

    def __init__(self) -> None:
        self._ids = itertools.count(1)
        self._objects: dict[int, Remote] = {}
        self._lock = threading.Lock()

    def add(self, obj: Remote) -> Remote:
        with self._lock:
            obj._object_id = next(self._ids)
            self._objects[obj._object_id] = obj
        return obj

    def get(self, object_id: int) -> Remote | None:
        return self._objects.get(object_id)

    def forget(self, keep: "list[Remote]") -> None:
        """Drop every object except `keep` (after a load: the old save's vessels are gone)."""
        with self._lock:
            keep_ids = {o._object_id for o in keep}
            self._objects = {k: o for k, o in self._objects.items() if k in keep_ids}


class Frame(Remote):
    """A reference frame: `kind` is body_nonrotating, vessel or vessel_orbital."""

    krpc_class = "ReferenceFrame"

    def __init__(self, kind: str, owner: Any) -> None:
        self.kind, self.owner = kind, owner

    def origin(self, world: World) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Position and velocity of the frame's origin in rhcbci."""
        if self.kind == "body_nonrotating":
            return self.owner.position(world), self.owner.velocity(world)
        ves: Vessel = self.owner.vessel
        return ves.r, ves.v

    def axes(self, world: World) -> NDArray[np.float64]:
        """The frame's x, y, z axes as rows, in rhcbci."""
        if self.kind == "body_nonrotating":
            return LH_CBCI
        ves: Vessel = self.owner.vessel
        if self.kind == "vessel":
            fwd, right, down = ves.axes()
            return np.array([right, fwd, down])
        n, t, w = F.ntw_axes(ves.r, ves.v)
        return np.array([-n, t, w])

    def position_of(self, world: World, r: NDArray) -> tuple[float, float, float]:
        o, _ = self.origin(world)
        return tuple(float(x) for x in self.axes(world) @ (np.asarray(r) - o))

    def velocity_of(self, world: World, v: NDArray) -> tuple[float, float, float]:
        _, ov = self.origin(world)
        return tuple(float(x) for x in self.axes(world) @ (np.asarray(v) - ov))

    def to_world(self, world: World, d: Any) -> NDArray[np.float64]:
        """An inertial direction from components along this frame's axes."""
        return self.axes(world).T @ np.asarray(d, dtype=np.float64)


class Body(Remote):
    """A celestial body: Kerbin (the centre of every frame) or the Sun (for sun-blocking)."""

    krpc_class = "CelestialBody"

    def __init__(self, name: str, registry: Registry) -> None:
        self.name = name
        self.frame = registry.add(Frame("body_nonrotating", self))

    def position(self, world: World) -> NDArray[np.float64]:
        return world.sun_position() if self.name == "Sun" else np.zeros(3)

    def velocity(self, world: World) -> NDArray[np.float64]:
        if self.name != "Sun":
            return np.zeros(3)
        ut = world.ut
        return (S.sun_position(ut + 0.5) - S.sun_position(ut - 0.5))


class Part(Remote):
    """One part a client reaches through `Vessel.parts` (the Lady's engine) or the vessel's
    helpers (`control`, `auto_pilot`, `resources`, `parts`, `orbit`): `krpc_class` says which."""

    def __init__(self, krpc_class: str, vessel: "VesselObj") -> None:
        self.krpc_class = krpc_class
        self.vessel_obj = vessel

    @property
    def vessel(self) -> Vessel:
        return self.vessel_obj.vessel


class VesselObj(Remote):
    """A vessel as clients see it, with its helper objects made once."""

    krpc_class = "Vessel"

    def __init__(self, vessel: Vessel, registry: Registry) -> None:
        self.vessel = vessel
        self.frame = registry.add(Frame("vessel", self))
        self.orbital_frame = registry.add(Frame("vessel_orbital", self))
        self.helpers = {name: registry.add(Part(name, self))
                        for name in ("Control", "AutoPilot", "Resources", "Parts", "Orbit")}
        self.engines = [registry.add(Part("Engine", self))] if vessel.engine_thrust > 0.0 else []

    def objects(self) -> list[Remote]:
        return [self, self.frame, self.orbital_frame, *self.helpers.values(), *self.engines]
