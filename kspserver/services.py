"""The procedures `agent serve` answers: kRPC's `KRPC` service and the part of `SpaceCenter` that
KSPDG 0.14.0's public environments, bots and runner call (docs/kspdg-server.md lists them).

A call is decoded with the types the client's own stubs encoded it with (`schema`), run against
the world under its lock, and its value encoded the same way. Anything wrong with a call becomes a
kRPC error for that call alone (`Fault`): a procedure not emulated, a wrong argument type, an
object id that does not exist.
"""
from __future__ import annotations

import math
import os
import threading
from dataclasses import dataclass, field
from typing import Any, Callable

import krpc
import krpc.schema.KRPC_pb2 as KRPC
import numpy as np
from krpc.decoder import Decoder
from krpc.encoder import Encoder
from krpc.types import ClassType, EnumerationType, MessageType, TypeBase

from kspserver import saves
from kspserver.objects import Body, Frame, Part, Registry, Remote, VesselObj
from kspserver.schema import LEGACY, TYPES, Signature, signatures
from kspserver.world import SAS_MODES, World

__all__ = ["Fault", "Session", "Services", "PROTOCOL_VERSION"]

PROTOCOL_VERSION = krpc.PROTOCOL_VERSION
_MODULES = {"KRPC": "krpc.services.krpc", "SpaceCenter": "krpc.services.spacecenter"}
_TYPE_NAMES = {v: k.lower() for k, v in KRPC.Type.TypeCode.items()}


class Fault(Exception):
    """An error answered to the client as kRPC's Error message (the client raises RPCError)."""

    def error(self) -> KRPC.Error:
        return KRPC.Error(description=str(self))


@dataclass
class Stream:
    """A client's stream: the call it repeats, and the bytes it last sent (sent again only on change)."""

    id: int
    call: KRPC.ProcedureCall
    rate: float = 0.0
    last: bytes | None = None
    last_sent: float = 0.0


@dataclass
class Session:
    """One connected client (an RPC connection, and its stream connection once attached)."""

    identifier: bytes
    name: str
    address: str
    streams: dict[int, Stream] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)


def _type_name(typ: TypeBase) -> str:
    pt = typ.protobuf_type
    if pt.service:
        return f"{pt.service}.{pt.name}"
    name = _TYPE_NAMES.get(pt.code, "?")
    if pt.types:
        name += "(" + ", ".join(_TYPE_NAMES.get(t.code, "?") for t in pt.types) + ")"
    return name


def _vec(value: Any, what: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise Fault(f"{what} must be 3 finite numbers, got {value!r}")
    return arr


def _finite(value: Any, what: str) -> float:
    f = float(value)
    if not math.isfinite(f):
        raise Fault(f"{what} must be a finite number, got {f}")
    return f


class Services:
    """The procedure table over one world, and the objects its clients hold."""

    def __init__(self, world: World) -> None:
        self.world = world
        self.registry = Registry()
        self.bodies = {name: self.registry.add(Body(name, self.registry)) for name in ("Kerbin", "Sun")}
        self.vessels: list[VesselObj] = []
        self.sessions: dict[bytes, Session] = {}
        self.rpcs = 0
        self._stream_ids = iter(range(1, 2**62))
        self._handlers = self._table()
        self._sigs: dict[tuple[str, str], Signature] = {}
        for (service, name) in self._handlers:
            sig = signatures(_MODULES[service]).get(name) or (LEGACY.get(name) if service == "SpaceCenter" else None)
            if sig is None:  # a typo here is a bug of ours: fail at start, not at a client's call
                raise RuntimeError(f"{service}.{name} is not a procedure of krpc {krpc.__version__}'s stubs")
            self._sigs[(service, name)] = sig
        self._services_msg: KRPC.Services | None = None

    # -- sessions -------------------------------------------------------------------------------

    def open_session(self, name: str, address: str) -> Session:
        s = Session(os.urandom(16), name, address)
        self.sessions[s.identifier] = s
        return s

    def close_session(self, session: Session) -> None:
        self.sessions.pop(session.identifier, None)

    # -- calls ----------------------------------------------------------------------------------

    def execute(self, session: Session, call: KRPC.ProcedureCall) -> KRPC.ProcedureResult:
        """Run one call; every failure is an error in its result, never an exception."""
        result = KRPC.ProcedureResult()
        where = f"{call.service}.{call.procedure}"
        try:
            key = (call.service, call.procedure)
            handler = self._handlers.get(key)
            if handler is None:
                raise Fault(self._unknown(call))
            sig = self._sigs[key]
            args = self._decode_args(call, sig)
            with self.world.lock:
                self.world.advance()
                value = handler(session, *args)
                self.rpcs += 1
                self._encode(result, value, sig.return_type)
        except Fault as exc:
            result.error.CopyFrom(exc.error())
        except Exception as exc:  # a bug of ours must not take the server down
            result.error.CopyFrom(KRPC.Error(description=f"{where}: internal error: {exc!r}"))
        return result

    def _unknown(self, call: KRPC.ProcedureCall) -> str:
        if not call.service and not call.procedure:
            return "the call names no service and procedure (this server needs both names, not ids)"
        if call.service not in _MODULES:
            return f"no service named {call.service!r}: this server has KRPC and SpaceCenter"
        if call.procedure not in signatures(_MODULES[call.service]) and call.procedure not in LEGACY:
            return f"{call.service} has no procedure named {call.procedure!r}"
        return (f"{call.service}.{call.procedure} is not emulated by agent serve, which answers what KSPDG's "
                "public environments call (docs/kspdg-server.md)")

    def _decode_args(self, call: KRPC.ProcedureCall, sig: Signature) -> list[Any]:
        n = len(sig.param_types)
        missing = object()
        values: list[Any] = [missing] * n
        for arg in call.arguments:
            if not 0 <= arg.position < n:
                raise Fault(f"{sig.name} takes {n} argument(s); got one at position {arg.position}")
            name = sig.param_names[arg.position]
            if arg.is_null:
                values[arg.position] = None
                continue
            values[arg.position] = self._decode(arg.value, sig.param_types[arg.position], f"{sig.name} argument {name!r}")
        for i, v in enumerate(values):
            if v is missing:
                raise Fault(f"{sig.name}: argument {sig.param_names[i]!r} is missing")
        return values

    def _decode(self, data: bytes, typ: TypeBase, what: str) -> Any:
        try:
            if isinstance(typ, ClassType):
                oid = Decoder.decode(None, data, TYPES.uint64_type)
                if Encoder.encode(oid, TYPES.uint64_type) != data:
                    raise ValueError("not an object id")
                if oid == 0:
                    return None
                obj = self.registry.get(oid)
                if obj is None:
                    raise Fault(f"{what}: no object with id {oid} (it may belong to a save loaded before)")
                want = typ.protobuf_type.name
                if obj.krpc_class != want:
                    raise Fault(f"{what}: object {oid} is a {obj.krpc_class}, not a {want}")
                return obj
            if isinstance(typ, EnumerationType):
                value = Decoder.decode(None, data, TYPES.sint32_type)
                if Encoder.encode(value, TYPES.sint32_type) != data:
                    raise ValueError("not an enumeration value")
                return value
            value = Decoder.decode(None, data, typ)
            if not isinstance(typ, MessageType) and Encoder.encode(value, typ) != data:
                raise ValueError("bytes left over")
            return value
        except Fault:
            raise
        except Exception as exc:
            raise Fault(f"{what}: wrong type, expected {_type_name(typ)} ({exc.__class__.__name__})") from None

    @staticmethod
    def _encode(result: KRPC.ProcedureResult, value: Any, typ: TypeBase | None) -> None:
        if typ is None:
            return
        if value is None:
            result.is_null = True
        elif isinstance(typ, ClassType):
            result.value = Encoder.encode(value._object_id, TYPES.uint64_type)
        elif isinstance(typ, EnumerationType):
            result.value = Encoder.encode(int(value), TYPES.sint32_type)
        elif isinstance(typ, MessageType):
            result.value = value.SerializeToString()
        else:
            result.value = Encoder.encode(value, typ)

    # -- the services message -------------------------------------------------------------------

    def services_message(self) -> KRPC.Services:
        """`KRPC.GetServices`: the emulated procedures with the stubs' types, and the classes and
        enumerations they name."""
        if self._services_msg is not None:
            return self._services_msg
        msg = KRPC.Services()
        for service in _MODULES:
            svc = msg.services.add(name=service)
            classes: set[str] = set()
            enums: set[str] = set()

            def note(t: KRPC.Type) -> None:
                if t.service == service and t.code == KRPC.Type.CLASS:
                    classes.add(t.name)
                if t.service == service and t.code == KRPC.Type.ENUMERATION:
                    enums.add(t.name)
                for sub in t.types:
                    note(sub)

            for (s, name), sig in sorted(self._sigs.items()):
                if s != service:
                    continue
                proc = svc.procedures.add(name=name)
                for pname, ptype in zip(sig.param_names, sig.param_types):
                    proc.parameters.add(name=pname).type.CopyFrom(ptype.protobuf_type)
                    note(ptype.protobuf_type)
                if sig.return_type is not None:
                    proc.return_type.CopyFrom(sig.return_type.protobuf_type)
                    note(sig.return_type.protobuf_type)
            stub = __import__(_MODULES[service], fromlist=["_"])
            for cname in sorted(classes):
                svc.classes.add(name=cname)
            for ename in sorted(enums):
                en = svc.enumerations.add(name=ename)
                for member in getattr(stub, ename):
                    en.values.add(name=member.name, value=member.value)
        self._services_msg = msg
        return msg

    # -- SpaceCenter ----------------------------------------------------------------------------

    def load(self, save_name: str) -> None:
        """Start save `save_name`: a new set of vessels (the old ones' ids stop answering)."""
        try:
            vessels, ut0, agent = saves.build(save_name)
        except ValueError as exc:
            raise Fault(str(exc)) from None
        objs = [VesselObj(v, self.registry) for v in vessels]
        for o in objs:
            self.registry.add(o)
        keep: list[Remote] = [*self.bodies.values(), *(b.frame for b in self.bodies.values())]
        for o in objs:
            keep.extend(o.objects())
        self.registry.forget(keep)
        self.vessels = objs
        self.world.reset(vessels, ut0, vessels[agent], None)

    def _vessel_obj(self, ves: Any) -> VesselObj | None:
        for o in self.vessels:
            if o.vessel is ves:
                return o
        return None

    def _need_save(self) -> None:
        if not self.vessels:
            raise Fault("no save is loaded: call space_center.load(NAME) first (e.g. 'pe1_i3_init')")

    def _transform(self, what: str, vec: Any, src: Frame, dst: Frame, position: Any = None) -> tuple[float, ...]:
        w = self.world
        if src is None or dst is None:
            raise Fault("transform: both reference frames must be given")
        if what == "direction":
            world_vec = src.to_world(w, _vec(vec, "direction"))
            return tuple(float(x) for x in dst.axes(w) @ world_vec)
        if what == "position":
            o, _ = src.origin(w)
            return dst.position_of(w, o + src.to_world(w, _vec(vec, "position")))
        _, ov = src.origin(w)
        return dst.velocity_of(w, ov + src.to_world(w, _vec(vec, "velocity")))

    def _table(self) -> dict[tuple[str, str], Callable[..., Any]]:
        w = self.world
        sc: dict[str, Callable[..., Any]] = {}

        def ves(o: Any) -> Any:
            return o.vessel

        # service-level
        sc["Load"] = lambda s, name: self.load(name)
        sc["get_ActiveVessel"] = lambda s: (self._need_save(), self._vessel_obj(w.active))[1]
        sc["set_ActiveVessel"] = lambda s, v: self._set_active(v)
        sc["get_TargetVessel"] = lambda s: self._vessel_obj(w.target)
        sc["set_TargetVessel"] = lambda s, v: setattr(w, "target", None if v is None else v.vessel)
        sc["get_Vessels"] = lambda s: list(self.vessels)
        sc["get_Bodies"] = lambda s: dict(self.bodies)
        sc["get_UT"] = lambda s: w.ut
        sc["get_G"] = lambda s: 6.67408e-11
        sc["TransformDirection"] = lambda s, d, a, b: self._transform("direction", d, a, b)
        sc["TransformPosition"] = lambda s, p, a, b: self._transform("position", p, a, b)
        sc["TransformVelocity"] = lambda s, p, v, a, b: self._transform("velocity", v, a, b)
        # Vessel
        sc["Vessel_get_Name"] = lambda s, o: ves(o).name
        sc["Vessel_set_Name"] = lambda s, o, name: setattr(ves(o), "name", str(name))
        sc["Vessel_get_MET"] = lambda s, o: w.ut - ves(o).launch_ut
        sc["Vessel_get_Mass"] = lambda s, o: ves(o).mass
        sc["Vessel_get_DryMass"] = lambda s, o: ves(o).dry_mass
        sc["Vessel_Position"] = lambda s, o, rf: self._frame(rf).position_of(w, ves(o).r)
        sc["Vessel_Velocity"] = lambda s, o, rf: self._frame(rf).velocity_of(w, ves(o).v)
        sc["Vessel_Direction"] = lambda s, o, rf: tuple(float(x) for x in self._frame(rf).axes(w) @ ves(o).nose)
        sc["Vessel_get_ReferenceFrame"] = lambda s, o: o.frame
        sc["Vessel_get_OrbitalReferenceFrame"] = lambda s, o: o.orbital_frame
        for helper in ("Control", "AutoPilot", "Resources", "Parts", "Orbit"):
            sc[f"Vessel_get_{helper}"] = (lambda h: lambda s, o: o.helpers[h])(helper)
        # Orbit, CelestialBody
        sc["Orbit_get_Body"] = lambda s, o: self.bodies["Kerbin"]
        sc["Orbit_get_Radius"] = lambda s, o: float(np.linalg.norm(o.vessel.r))
        sc["Orbit_get_Speed"] = lambda s, o: float(np.linalg.norm(o.vessel.v))
        sc["CelestialBody_get_Name"] = lambda s, b: b.name
        sc["CelestialBody_get_NonRotatingReferenceFrame"] = lambda s, b: b.frame
        sc["CelestialBody_Position"] = lambda s, b, rf: self._frame(rf).position_of(w, b.position(w))
        sc["CelestialBody_Velocity"] = lambda s, b, rf: self._frame(rf).velocity_of(w, b.velocity(w))
        sc["CelestialBody_get_GravitationalParameter"] = lambda s, b: 3.5316e12 if b.name == "Kerbin" else 1.1723328e18
        sc["CelestialBody_get_EquatorialRadius"] = lambda s, b: 600_000.0 if b.name == "Kerbin" else 261_600_000.0
        # Control
        for prop in ("Forward", "Right", "Up", "Throttle", "Pitch", "Yaw", "Roll"):
            attr = prop.lower()
            sc[f"Control_get_{prop}"] = (lambda a: lambda s, c: float(getattr(c.vessel.control, a)))(attr)
            sc[f"Control_set_{prop}"] = (lambda a: lambda s, c, x: setattr(c.vessel.control, a, _finite(x, a)))(attr)
        for prop, attr in (("RCS", "rcs"), ("SAS", "sas")):
            sc[f"Control_get_{prop}"] = (lambda a: lambda s, c: bool(getattr(c.vessel.control, a)))(attr)
            sc[f"Control_set_{prop}"] = (lambda a: lambda s, c, x: self._set_control(c, a, bool(x)))(attr)
        sc["Control_get_SASMode"] = lambda s, c: c.vessel.control.sas_mode
        sc["Control_set_SASMode"] = lambda s, c, x: self._set_control(c, "sas_mode", self._sas_mode(x))
        # AutoPilot
        sc["AutoPilot_Engage"] = lambda s, a: self._autopilot(a, engaged=True)
        sc["AutoPilot_Disengage"] = lambda s, a: self._autopilot(a, engaged=False)
        sc["AutoPilot_Wait"] = lambda s, a: None
        sc["AutoPilot_get_Engaged"] = lambda s, a: a.vessel.autopilot.engaged
        sc["AutoPilot_set_Engaged"] = lambda s, a, x: self._autopilot(a, engaged=bool(x))
        sc["AutoPilot_get_Error"] = lambda s, a: self._ap_error(a)
        sc["AutoPilot_get_ReferenceFrame"] = lambda s, a: a.vessel.autopilot.frame
        sc["AutoPilot_set_ReferenceFrame"] = lambda s, a, rf: self._autopilot(a, frame=self._frame(rf))
        sc["AutoPilot_get_TargetDirection"] = lambda s, a: self._ap_direction(a)
        sc["AutoPilot_set_TargetDirection"] = lambda s, a, d: self._autopilot(a, direction=tuple(_vec(d, "target_direction")))
        for prop, attr in (("TargetPitch", "pitch"), ("TargetHeading", "heading"), ("TargetRoll", "roll")):
            sc[f"AutoPilot_get_{prop}"] = (lambda t: lambda s, a: float(getattr(a.vessel.autopilot, t)))(attr)
            sc[f"AutoPilot_set_{prop}"] = (lambda t: lambda s, a, x: self._autopilot(a, **{t: _finite(x, t)}))(attr)
        # Resources, Parts, Engine
        sc["Resources_Amount"] = lambda s, r, name: self._resource(r.vessel, name)[0]
        sc["Resources_Max"] = lambda s, r, name: self._resource(r.vessel, name)[1]
        sc["Resources_HasResource"] = lambda s, r, name: self._resource(r.vessel, name)[1] > 0.0
        sc["Resources_get_Names"] = lambda s, r: [n for n in ("MonoPropellant", "LiquidFuel", "Oxidizer")
                                                 if self._resource(r.vessel, n)[1] > 0.0]
        sc["Parts_get_Engines"] = lambda s, p: list(p.vessel_obj.engines)
        sc["Engine_get_Active"] = lambda s, e: e.vessel.engine_active
        sc["Engine_set_Active"] = lambda s, e, x: setattr(e.vessel, "engine_active", bool(x))
        sc["Engine_get_MaxThrust"] = lambda s, e: e.vessel.engine_thrust
        sc["Engine_get_AvailableThrust"] = lambda s, e: e.vessel.engine_thrust if e.vessel.liquid > 0.0 else 0.0
        sc["Engine_get_Thrust"] = lambda s, e: (e.vessel.engine_thrust * min(1.0, max(0.0, e.vessel.control.throttle))
                                                if e.vessel.engine_active and e.vessel.liquid > 0.0 else 0.0)
        sc["Engine_get_SpecificImpulse"] = lambda s, e: e.vessel.engine_isp

        kr: dict[str, Callable[..., Any]] = {
            "GetServices": lambda s: self.services_message(),
            "GetStatus": lambda s: KRPC.Status(version=krpc.__version__, rpcs_executed=self.rpcs,
                                               protocol_version=PROTOCOL_VERSION),
            "GetClientID": lambda s: s.identifier,
            "GetClientName": lambda s: s.name,
            "get_Clients": lambda s: [(x.identifier, x.name, x.address) for x in list(self.sessions.values())],
            "get_GameScene": lambda s: 1,  # FLIGHT
            "get_Paused": lambda s: False,
            "AddStream": self._add_stream,
            "RemoveStream": lambda s, sid: self._remove_stream(s, sid),
            "SetStreamRate": lambda s, sid, rate: self._stream_rate(s, sid, rate),
        }
        table = {("SpaceCenter", k): v for k, v in sc.items()}
        table.update({("KRPC", k): v for k, v in kr.items()})
        return table

    # -- helpers of the table -------------------------------------------------------------------

    def _frame(self, rf: Frame | None) -> Frame:
        if rf is None:
            raise Fault("a reference frame is required here, got None")
        return rf

    def _set_active(self, v: VesselObj | None) -> None:
        if v is None:
            raise Fault("active_vessel cannot be None")
        self.world.active = v.vessel

    def _set_control(self, c: Part, attr: str, value: Any) -> None:
        setattr(c.vessel.control, attr, value)
        if attr == "sas" and value:
            c.vessel.autopilot.engaged = False  # as in KSP: SAS and the autopilot exclude each other
        self.world.point(c.vessel)

    @staticmethod
    def _sas_mode(x: int) -> int:
        if x not in SAS_MODES.values():
            raise Fault(f"sas_mode must be one of {', '.join(f'{k} ({v})' for k, v in SAS_MODES.items())}; got {x}")
        return x

    def _autopilot(self, a: Part, **changes: Any) -> None:
        ap = a.vessel.autopilot
        for k, v in changes.items():
            setattr(ap, k, v)
        if "pitch" in changes or "heading" in changes:
            ap.direction = None  # pitch and heading replace a direction set before, and the other way
        if changes.get("engaged"):
            if ap.frame is None:
                ap.frame = a.vessel_obj.frame  # kRPC's default: the vessel's own frame
            a.vessel.control.sas = False
        self.world.point(a.vessel)

    def _ap_direction(self, a: Part) -> tuple[float, float, float]:
        ap = a.vessel.autopilot
        if ap.direction is not None:
            return ap.direction
        p, h = math.radians(ap.pitch), math.radians(ap.heading)
        return (math.sin(p), math.cos(p) * math.cos(h), math.cos(p) * math.sin(h))

    def _ap_error(self, a: Part) -> float:
        """Degrees between the nose and where the autopilot points it (0 once it has turned)."""
        ves = a.vessel
        if not ves.autopilot.engaged or ves.autopilot.frame is None:
            return 0.0
        want = ves.autopilot.frame.to_world(self.world, self._ap_direction(a))
        n = float(np.linalg.norm(want))
        if n == 0.0:
            return 0.0
        c = float(np.clip(np.dot(want / n, ves.nose), -1.0, 1.0))
        return math.degrees(math.acos(c))

    @staticmethod
    def _resource(v: Any, name: str) -> tuple[float, float]:
        """(amount, capacity) in KSP's units: monopropellant 4 kg a unit; the Lady's liquid fuel and
        oxidizer 5 kg a unit, 198 and 242 units full (0.45 and 0.55 of her propellant by mass)."""
        if name == "MonoPropellant":
            return (v.mono / 4.0, 1200.0) if v.rcs else (0.0, 0.0)
        share = {"LiquidFuel": (0.45, 198.0), "Oxidizer": (0.55, 242.0)}.get(name)
        if share is None or v.engine_thrust <= 0.0:
            return 0.0, 0.0
        return v.liquid * share[0] / 5.0, share[1]

    # -- streams --------------------------------------------------------------------------------

    def _add_stream(self, s: Session, call: KRPC.ProcedureCall) -> KRPC.Stream:
        first = self.execute(s, call)  # the call must work now; its first value goes out at once
        if first.HasField("error"):
            raise Fault(f"cannot stream {call.service}.{call.procedure}: {first.error.description}")
        stream = Stream(next(self._stream_ids), call)
        with s.lock:
            s.streams[stream.id] = stream
        return KRPC.Stream(id=stream.id)

    def _remove_stream(self, s: Session, sid: int) -> None:
        with s.lock:
            if s.streams.pop(sid, None) is None:
                raise Fault(f"no stream with id {sid}")

    def _stream_rate(self, s: Session, sid: int, rate: float) -> None:
        with s.lock:
            if sid not in s.streams:
                raise Fault(f"no stream with id {sid}")
            s.streams[sid].rate = max(0.0, float(rate))

    def stream_update(self, s: Session, now: float) -> KRPC.StreamUpdate | None:
        """The results of `s`'s streams that changed (or are due at their rate), or None."""
        with s.lock:
            streams = list(s.streams.values())
        update = KRPC.StreamUpdate()
        for st in streams:
            if st.rate > 0.0 and now - st.last_sent < 1.0 / st.rate:
                continue
            res = self.execute(s, st.call)
            data = res.SerializeToString()
            if data == st.last:
                continue
            st.last, st.last_sent = data, now
            update.results.add(id=st.id).result.CopyFrom(res)
        return update if update.results else None
