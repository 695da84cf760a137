"""kRPC's wire protocol on two TCP ports (RPC and streams), over `services.Services`.

The messages are kRPC's own protobuf messages (`krpc.schema.KRPC_pb2`), framed and parsed with
`krpc`'s Encoder and Decoder: a varint size prefix, then the message. Each client gets a thread per
connection (KSPDG's environment, bot and termination threads share one connection and take turns
on it; a runner and an agent may hold two). A bad message gets a kRPC error on that connection and
the server goes on serving everyone else; a message whose size prefix cannot be trusted ends only
that connection, since nothing after it can be framed.
"""
from __future__ import annotations

import socket
import socketserver
import threading
import time
from typing import Any

import krpc.schema.KRPC_pb2 as KRPC
from google.protobuf.message import DecodeError, Message
from krpc.decoder import Decoder
from krpc.encoder import Encoder

from kspserver.services import PROTOCOL_VERSION, Services, Session
from kspserver.world import PHYSICS_TICK, World

__all__ = ["KRPCServer", "MAX_MESSAGE_BYTES"]

MAX_MESSAGE_BYTES = 16 * 1024 * 1024  # no KSPDG call comes near; a bigger prefix is garbage
HANDSHAKE_TIMEOUT_S = 10.0
STREAM_PERIOD_S = PHYSICS_TICK  # streams are evaluated once a physics tick at most, as in the game


class Closed(Exception):
    """The peer closed the connection."""


class Unframed(Exception):
    """The size prefix is broken: the rest of the connection cannot be read."""


class Wire:
    """One accepted socket, read and written a whole kRPC message at a time."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.buffer = bytearray()
        self.lock = threading.Lock()

    def receive(self) -> bytes:
        """The next message's bytes (Unframed, Closed)."""
        while True:
            try:
                size, prefix = Decoder.decode_size_prefix(self.buffer)
            except IndexError:  # the prefix is not all here yet
                if len(self.buffer) >= 10:
                    raise Unframed("the size prefix is not a valid varint") from None
                self._fill()
                continue
            except Exception as exc:
                raise Unframed(f"the size prefix cannot be read ({exc})") from None
            if size > MAX_MESSAGE_BYTES:
                raise Unframed(f"a message of {size} bytes is announced; the limit is {MAX_MESSAGE_BYTES}")
            while len(self.buffer) < prefix + size:
                self._fill()
            data = bytes(self.buffer[prefix:prefix + size])
            del self.buffer[:prefix + size]
            return data

    def _fill(self) -> None:
        chunk = self.sock.recv(65536)
        if not chunk:
            raise Closed()
        self.buffer += chunk

    def send(self, message: Message) -> None:
        data = Encoder.encode_message_with_size(message)
        with self.lock:
            self.sock.sendall(data)


def _parse(data: bytes, typ: type) -> Any:
    msg = typ()
    msg.ParseFromString(data)
    return msg


class _Server(socketserver.ThreadingTCPServer):
    daemon_threads = True
    allow_reuse_address = True
    request_queue_size = 128

    def __init__(self, address: tuple[str, int], handler: type, app: "KRPCServer") -> None:
        self.app = app
        super().__init__(address, handler)

    def handle_error(self, request: Any, client_address: Any) -> None:  # a dropped client is not news
        pass


class _RPCHandler(socketserver.BaseRequestHandler):
    def handle(self) -> None:
        app: KRPCServer = self.server.app  # type: ignore[attr-defined]
        self.request.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        wire = Wire(self.request)
        session = app.handshake(wire, KRPC.ConnectionRequest.RPC, f"{self.client_address[0]}:{self.client_address[1]}")
        if session is None:
            app.forget(self.request)
            return
        try:
            while True:
                try:
                    data = wire.receive()
                except Unframed as exc:
                    wire.send(KRPC.Response(error=KRPC.Error(description=f"malformed request: {exc}; closing")))
                    return
                try:
                    request = _parse(data, KRPC.Request)
                except DecodeError as exc:
                    wire.send(KRPC.Response(error=KRPC.Error(description=f"malformed request: not a KRPC.Request ({exc})")))
                    continue
                response = KRPC.Response()
                for call in request.calls:
                    response.results.add().CopyFrom(app.services.execute(session, call))
                wire.send(response)
        except (Closed, OSError):
            return
        finally:
            app.services.close_session(session)
            app.forget(self.request)


class _StreamHandler(socketserver.BaseRequestHandler):
    def handle(self) -> None:
        app: KRPCServer = self.server.app  # type: ignore[attr-defined]
        wire = Wire(self.request)
        session = app.handshake(wire, KRPC.ConnectionRequest.STREAM, "")
        if session is None:
            app.forget(self.request)
            return
        try:
            while not app.stopping.is_set() and session.identifier in app.services.sessions:
                started = time.monotonic()
                update = app.services.stream_update(session, started)
                if update is not None:
                    wire.send(update)
                time.sleep(max(0.0, STREAM_PERIOD_S - (time.monotonic() - started)))
        except OSError:
            return
        finally:
            app.forget(self.request)


class KRPCServer:
    """`agent serve`: the RPC and stream servers and the physics ticker over one world.

    `rpc_port=0` / `stream_port=0` take free ports (`rpc_address` / `stream_address` say which).
    """

    def __init__(self, address: str = "127.0.0.1", rpc_port: int = 50000, stream_port: int = 50001,
                 time_scale: float = 1.0) -> None:
        self.world = World(time_scale=time_scale)
        self.services = Services(self.world)
        self.stopping = threading.Event()
        self.rpc = _Server((address, rpc_port), _RPCHandler, self)
        try:
            self.stream = _Server((address, stream_port), _StreamHandler, self)
        except OSError:
            self.rpc.server_close()
            raise
        self._threads: list[threading.Thread] = []
        self._open: set[socket.socket] = set()  # client connections, closed by stop()
        self._open_lock = threading.Lock()

    @property
    def rpc_address(self) -> tuple[str, int]:
        return self.rpc.server_address[:2]  # type: ignore[return-value]

    @property
    def stream_address(self) -> tuple[str, int]:
        return self.stream.server_address[:2]  # type: ignore[return-value]

    def handshake(self, wire: Wire, kind: int, address: str) -> Session | None:
        """Read a ConnectionRequest and answer it; the client's session, or None (answered and refused)."""
        sock = wire.sock
        with self._open_lock:
            self._open.add(sock)
        sock.settimeout(HANDSHAKE_TIMEOUT_S)
        refuse = KRPC.ConnectionResponse
        try:
            try:
                req = _parse(wire.receive(), KRPC.ConnectionRequest)
            except (Unframed, DecodeError) as exc:
                wire.send(refuse(status=refuse.MALFORMED_MESSAGE, message=f"malformed connection request: {exc}"))
                return None
            if req.type != kind:
                want = "RPC" if kind == KRPC.ConnectionRequest.RPC else "STREAM"
                wire.send(refuse(status=refuse.WRONG_TYPE, message=f"this port takes {want} connections"))
                return None
            if req.protocol_version != PROTOCOL_VERSION:
                wire.send(refuse(status=refuse.WRONG_PROTOCOL_VERSION, protocol_version=PROTOCOL_VERSION,
                                 message=f"this server speaks kRPC protocol version {PROTOCOL_VERSION}, the client "
                                         f"{req.protocol_version}: use krpc 0.7.0 (pip install 'krpc==0.7.0')"))
                return None
            if kind == KRPC.ConnectionRequest.RPC:
                session = self.services.open_session(req.client_name, address)
                wire.send(refuse(status=refuse.OK, client_identifier=session.identifier,
                                 protocol_version=PROTOCOL_VERSION))
            else:
                session = self.services.sessions.get(req.client_identifier)
                if session is None:
                    wire.send(refuse(status=refuse.MALFORMED_MESSAGE,
                                     message="no RPC client with that identifier: connect to the RPC port first"))
                    return None
                wire.send(refuse(status=refuse.OK, protocol_version=PROTOCOL_VERSION))
            sock.settimeout(None)
            return session
        except (Closed, OSError):
            return None

    def forget(self, sock: socket.socket) -> None:
        """A connection ended: stop() need not close it."""
        with self._open_lock:
            self._open.discard(sock)

    def _tick_loop(self) -> None:
        """Keep the world at the wall clock even while nobody calls (bots sleep, agents think)."""
        world = self.world
        while not self.stopping.is_set():
            with world.lock:
                world.advance()
                next_at = world.wall0 + (world.ticks + 1) * PHYSICS_TICK / world.time_scale
            time.sleep(max(0.0, min(PHYSICS_TICK, next_at - world.clock())))

    def start(self) -> "KRPCServer":
        for target in (self.rpc.serve_forever, self.stream.serve_forever, self._tick_loop):
            t = threading.Thread(target=target, daemon=True, name=f"kspserver-{target.__name__}")
            t.start()
            self._threads.append(t)
        return self

    def stop(self) -> None:
        """Stop accepting, end the ticker, close the ports and every client's connection (once)."""
        if self.stopping.is_set():
            return
        self.stopping.set()
        self.rpc.shutdown()
        self.stream.shutdown()
        self.rpc.server_close()
        self.stream.server_close()
        with self._open_lock:
            for sock in self._open:
                try:
                    sock.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass
            self._open.clear()

    def __enter__(self) -> "KRPCServer":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
