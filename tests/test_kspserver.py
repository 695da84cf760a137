"""`agent serve` with the real `krpc` client from PyPI: what it answers, how it fails, and that a
bad client never takes it down (issue 28). KSPDG's own classes against it: test_kspdg_headless.py."""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

krpc = pytest.importorskip("krpc", reason="krpc is not installed: pip install -e '.[kspdg]'")
import krpc.schema.KRPC_pb2 as KRPC  # noqa: E402
from krpc.decoder import Decoder  # noqa: E402
from krpc.encoder import Encoder  # noqa: E402
from krpc.error import RPCError  # noqa: E402

import sim  # noqa: E402
from kspserver import KRPCServer  # noqa: E402
from kspserver.schema import TYPES  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def server():
    s = KRPCServer(rpc_port=0, stream_port=0).start()
    yield s
    s.stop()


def _connect(server, name="test"):
    return krpc.connect(name=name, address="127.0.0.1", rpc_port=server.rpc_address[1],
                        stream_port=server.stream_address[1], timeout=10)


def _raw(server) -> socket.socket:
    """A socket that has done the RPC handshake by hand (for messages no client would send)."""
    sock = socket.create_connection(server.rpc_address, timeout=10)
    sock.sendall(Encoder.encode_message_with_size(
        KRPC.ConnectionRequest(type=KRPC.ConnectionRequest.RPC, protocol_version=krpc.PROTOCOL_VERSION)))
    resp = _read(sock, KRPC.ConnectionResponse)
    assert resp.status == KRPC.ConnectionResponse.OK
    return sock


def _read(sock: socket.socket, typ):
    buf = b""
    while True:
        try:
            size, pos = Decoder.decode_size_prefix(buf)
            if len(buf) >= pos + size:
                return Decoder.decode_message(buf[pos:pos + size], typ)
        except IndexError:
            pass
        chunk = sock.recv(65536)
        if not chunk:
            raise ConnectionError("closed")
        buf += chunk


def _still_serving(server) -> None:
    """Another client connects and gets real answers after whatever the test did."""
    with _connect(server, "second") as conn:
        assert conn.krpc.get_status().version == krpc.__version__
        conn.space_center.load("pe1_i3_init")
        assert [v.name for v in conn.space_center.vessels] == ["Evader", "Pursuer"]


def test_a_save_starts_where_the_simulator_starts(server):
    with _connect(server) as conn:
        sc = conn.space_center
        sc.load("pe1_i3_init")
        evader, pursuer = sc.vessels
        rf = pursuer.orbit.body.non_rotating_reference_frame
        obs, _ = sim.make("pe1_e1_i3").reset(seed=0)
        # kRPC's frame is left-handed: rhcbci with y and z swapped (KSPDG's convert_lhcbci_to_rhcbci)
        lh = np.array(pursuer.position(rf))
        assert np.allclose(lh[[0, 2, 1]], obs[3:6], atol=0.05)  # within a tick of flight
        assert pursuer.mass == pytest.approx(6685.0)
        assert pursuer.resources.amount("MonoPropellant") == pytest.approx(1200.0)
        # the distance as KSPDG measures it: the evader in the pursuer's body frame
        assert np.linalg.norm(evader.position(pursuer.reference_frame)) == pytest.approx(
            np.linalg.norm(obs[9:12] - obs[3:6]), abs=0.5)


def test_time_follows_the_wall_clock(server):
    with _connect(server) as conn:
        sc = conn.space_center
        sc.load("lbg1_i2_init")
        lady, bandit, guard = sc.vessels
        t0, w0 = bandit.met, time.monotonic()
        time.sleep(1.0)
        t1, w1 = bandit.met, time.monotonic()
        assert t0 == pytest.approx(1.54, abs=0.1)  # the save's clock
        assert t1 - t0 == pytest.approx(w1 - w0, abs=0.05)


def test_rcs_burn_uses_kspdgs_propellant_figures(server):
    """Forward throttle 1 for about 1 s: 8 kN at Isp 240 s burns 0.85 units a second, and the
    impulse (the velocity change less a two-body coast) is the rocket equation's, toward the target."""
    with _connect(server) as conn:
        sc = conn.space_center
        sc.load("pe1_i3_init")
        evader, pursuer = sc.vessels
        rf = pursuer.orbit.body.non_rotating_reference_frame
        c = pursuer.control
        c.rcs = True
        r0, v0 = np.array(pursuer.position(rf))[[0, 2, 1]], np.array(pursuer.velocity(rf))[[0, 2, 1]]
        m0, t0 = pursuer.resources.amount("MonoPropellant"), pursuer.met
        to_evader = np.array(evader.position(rf))[[0, 2, 1]] - r0
        c.forward = 1.0
        time.sleep(1.0)
        c.forward = 0.0
        time.sleep(0.1)
        v1, m1, t1 = np.array(pursuer.velocity(rf))[[0, 2, 1]], pursuer.resources.amount("MonoPropellant"), pursuer.met
        used_units = m0 - m1
        assert 0.95 < used_units / 0.8497 < 1.2  # seconds of full forward thrust
        _, v_coast = sim.kepler.propagate(r0, v0, t1 - t0)
        impulse = v1 - v_coast
        expected = 9.80665 * 240.0 * np.log(6685.0 / (6685.0 - 4.0 * used_units))
        assert np.linalg.norm(impulse) == pytest.approx(expected, abs=0.15)  # the reads are a tick apart at most
        cos = np.dot(impulse, to_evader) / np.linalg.norm(impulse) / np.linalg.norm(to_evader)
        assert cos > 0.99


def test_streams_send_new_values(server):
    with _connect(server) as conn:
        sc = conn.space_center
        sc.load("sb1_i5_init")
        ut = conn.add_stream(getattr, sc, "ut")
        first = ut()
        time.sleep(0.3)
        assert ut() - first == pytest.approx(0.3, abs=0.1)
        ut.remove()


def test_a_procedure_kspdg_never_calls_says_so(server):
    with _connect(server) as conn:
        conn.space_center.load("pe1_i1_init")
        with pytest.raises(RPCError, match="Parts_get_RCS is not emulated"):
            conn.space_center.vessels[1].parts.rcs
        with pytest.raises(RPCError, match="no save named 'nope'"):
            conn.space_center.load("nope")
        _still_serving(server)


def test_unknown_service_procedure_and_object_get_errors(server):
    with _connect(server) as conn:
        with pytest.raises(RPCError, match="no service named 'Nope'"):
            conn._invoke("Nope", "X", [], [], None)
        with pytest.raises(RPCError, match="has no procedure named 'Frobnicate'"):
            conn._invoke("SpaceCenter", "Frobnicate", [], [], None)

        conn.space_center.load("pe1_i2_init")
        frame_id = conn.space_center.vessels[0].reference_frame._object_id
    sock = _raw(server)  # the client checks classes itself: these come from a client that does not
    for oid, message in ((987654321, "no object with id 987654321"), (frame_id, "is a ReferenceFrame, not a Vessel")):
        call = KRPC.ProcedureCall(service="SpaceCenter", procedure="Vessel_get_Name")
        call.arguments.add(position=0, value=Encoder.encode(oid, TYPES.uint64_type))
        sock.sendall(Encoder.encode_message_with_size(KRPC.Request(calls=[call])))
        assert message in _read(sock, KRPC.Response).results[0].error.description
    sock.close()
    _still_serving(server)


def test_a_wrong_argument_type_is_an_error_for_that_call(server):
    sock = _raw(server)
    call = KRPC.ProcedureCall(service="SpaceCenter", procedure="Load")
    call.arguments.add(position=0, value=Encoder.encode(2.5, TYPES.double_type))  # a double, not a string
    sock.sendall(Encoder.encode_message_with_size(KRPC.Request(calls=[call])))
    resp = _read(sock, KRPC.Response)
    assert "wrong type, expected string" in resp.results[0].error.description
    good = KRPC.ProcedureCall(service="KRPC", procedure="GetStatus")
    sock.sendall(Encoder.encode_message_with_size(KRPC.Request(calls=[good])))
    assert not _read(sock, KRPC.Response).results[0].HasField("error")  # the same connection goes on
    sock.close()
    _still_serving(server)


def test_a_malformed_message_is_answered_and_the_connection_goes_on(server):
    sock = _raw(server)
    garbage = b"\xff\xff\xff\x01\x02"
    sock.sendall(bytes([len(garbage)]) + garbage)
    resp = _read(sock, KRPC.Response)
    assert "malformed request" in resp.error.description
    sock.sendall(Encoder.encode_message_with_size(KRPC.Request(calls=[KRPC.ProcedureCall(service="KRPC", procedure="GetStatus")])))
    assert Decoder.decode_message(_read(sock, KRPC.Response).results[0].value, KRPC.Status).protocol_version == 1
    sock.close()
    _still_serving(server)


def test_a_broken_size_prefix_ends_only_that_connection(server):
    sock = _raw(server)
    sock.sendall(b"\xff" * 12)  # no varint ends: nothing after it can be framed
    resp = _read(sock, KRPC.Response)
    assert "size prefix" in resp.error.description
    assert sock.recv(10) == b""  # closed by the server
    sock.close()
    _still_serving(server)


def test_a_huge_announced_message_is_refused(server):
    sock = _raw(server)
    sock.sendall(Encoder.encode_message_with_size(KRPC.Request())[:0] + bytes([0x80, 0x80, 0x80, 0x80, 0x08]))
    assert "limit" in _read(sock, KRPC.Response).error.description
    sock.close()
    _still_serving(server)


def test_wrong_protocol_version_and_wrong_port_kind_are_refused(server):
    for port, req, status in (
        (server.rpc_address, KRPC.ConnectionRequest(type=KRPC.ConnectionRequest.RPC, protocol_version=99),
         KRPC.ConnectionResponse.WRONG_PROTOCOL_VERSION),
        (server.rpc_address, KRPC.ConnectionRequest(type=KRPC.ConnectionRequest.STREAM, protocol_version=1),
         KRPC.ConnectionResponse.WRONG_TYPE),
        (server.stream_address, KRPC.ConnectionRequest(type=KRPC.ConnectionRequest.STREAM, protocol_version=1,
                                                       client_identifier=b"x" * 16),
         KRPC.ConnectionResponse.MALFORMED_MESSAGE),
    ):
        sock = socket.create_connection(port, timeout=10)
        sock.sendall(Encoder.encode_message_with_size(req))
        resp = _read(sock, KRPC.ConnectionResponse)
        assert resp.status == status and resp.message
        sock.close()
    _still_serving(server)


def test_a_truncated_message_and_a_client_killed_mid_call(server):
    sock = _raw(server)
    request = Encoder.encode_message_with_size(KRPC.Request(calls=[KRPC.ProcedureCall(service="KRPC", procedure="GetStatus")]))
    sock.sendall(request[: len(request) // 2])
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, b"\x01\x00\x00\x00\x00\x00\x00\x00")  # RST on close
    sock.close()
    # a process that dies holding a connection in the middle of a call
    code = ("import krpc, os, threading, time\n"
            "c = krpc.connect(rpc_port=%d, stream_port=%d)\n"
            "def busy():\n"
            "    while True: c.space_center.load('pe1_i1_init')\n"
            "threading.Thread(target=busy, daemon=True).start()\n"
            "time.sleep(0.3); os.kill(os.getpid(), 9)\n") % (server.rpc_address[1], server.stream_address[1])
    proc = subprocess.run([sys.executable, "-c", code], timeout=60)
    assert proc.returncode == -9
    _still_serving(server)


def test_many_clients_at_once(server):
    errors: list[BaseException] = []

    def one() -> None:
        try:
            with _connect(server, "crowd") as conn:
                assert conn.krpc.get_status().protocol_version == 1
                conn.space_center.ut
        except BaseException as exc:  # noqa: BLE001 (reported below)
            errors.append(exc)

    threads = [threading.Thread(target=one) for _ in range(32)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert errors == []
    _still_serving(server)


def test_stop_closes_every_client_connection():
    s = KRPCServer(rpc_port=0, stream_port=0).start()
    conn = _connect(s)
    conn.space_center.load("pe1_i4_init")
    s.stop()
    with pytest.raises(OSError):
        conn.space_center.ut
    s.stop()  # twice is fine


def test_time_scale_runs_mission_time_faster():
    with KRPCServer(rpc_port=0, stream_port=0, time_scale=10.0) as fast:
        with _connect(fast) as conn:
            conn.space_center.load("pe1_i3_init")
            t0, w0 = conn.space_center.ut, time.monotonic()
            time.sleep(0.5)
            assert conn.space_center.ut - t0 == pytest.approx(10.0 * (time.monotonic() - w0), abs=0.3)


def test_agent_serve_starts_says_ready_and_stops_on_sigterm():
    with socket.socket() as a, socket.socket() as b:
        a.bind(("127.0.0.1", 0))
        b.bind(("127.0.0.1", 0))
        rpc, stream = a.getsockname()[1], b.getsockname()[1]
    agent = Path(sys.executable).with_name("agent")
    proc = subprocess.Popen([str(agent), "serve", "--rpc-port", str(rpc), "--stream-port", str(stream)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        line = proc.stdout.readline()
        assert f"ready on 127.0.0.1 (rpc {rpc}, stream {stream})" in line
        with krpc.connect(rpc_port=rpc, stream_port=stream, timeout=10) as conn:
            conn.space_center.load("sb1_i1_init")
            assert conn.space_center.ut == pytest.approx(0.02, abs=0.5)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
        assert proc.returncode == 0, err
        assert "stopped" in out
    finally:
        if proc.poll() is None:
            proc.kill()


def test_agent_serve_names_a_busy_port():
    with socket.socket() as a:
        a.bind(("127.0.0.1", 0))
        a.listen()
        busy = a.getsockname()[1]
        agent = Path(sys.executable).with_name("agent")
        proc = subprocess.run([str(agent), "serve", "--rpc-port", str(busy), "--stream-port", "0"],
                              capture_output=True, text=True, timeout=60, cwd=ROOT, env={**os.environ})
    assert proc.returncode == 1
    assert f"cannot listen on 127.0.0.1 ports {busy}/0" in proc.stderr and "--rpc-port" in proc.stderr
