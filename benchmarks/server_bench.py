"""`agent serve` on this machine: what a kRPC call costs on loopback, and how late the physics
ticks run while KSPDG-like clients hammer it (its environment, bot and termination threads poll
as fast as they can).

* RPC round trip: `vessel.met` from the real `krpc` client, p50 and p99 over 2,000 calls;
* tick lateness: three clients (own connections, own threads) each read positions in a loop for
  5 s while the pursuer burns; how long after its scheduled wall time each 0.02 s tick was
  computed, p50 and p99.

    python -m benchmarks server
"""
from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np


def _client(server: Any):
    import krpc

    return krpc.connect(name="bench", rpc_port=server.rpc_address[1], stream_port=server.stream_address[1])


def run() -> list[dict[str, Any]]:
    """One row per figure: name, measured, unit, target, better, ok."""
    from kspserver import KRPCServer

    rows: list[dict[str, Any]] = []

    def row(name: str, measured: float, unit: str, target: float, better: str = "lower") -> None:
        ok = measured >= target if better == "higher" else measured <= target
        rows.append({"name": name, "measured": measured, "unit": unit, "target": target, "better": better, "ok": ok})

    with KRPCServer(rpc_port=0, stream_port=0) as server:
        conn = _client(server)
        conn.space_center.load("pe1_i3_init")
        pursuer = conn.space_center.vessels[1]
        for _ in range(200):
            pursuer.met  # warm-up
        rtt = []
        for _ in range(2000):
            t0 = time.perf_counter()
            pursuer.met
            rtt.append(time.perf_counter() - t0)
        row("RPC round trip on loopback (vessel.met), p50", float(np.percentile(rtt, 50)) * 1e6, "us", 200.0)
        row("RPC round trip on loopback (vessel.met), p99", float(np.percentile(rtt, 99)) * 1e6, "us", 5000.0)

        pursuer.control.rcs = True
        pursuer.control.forward = 1.0
        stop = threading.Event()
        counts = [0, 0, 0]

        def hammer(i: int) -> None:
            c = _client(server)
            evader, p = c.space_center.vessels
            rf = p.orbit.body.non_rotating_reference_frame
            while not stop.is_set():
                evader.position(p.reference_frame)
                p.position(rf)
                counts[i] += 2
            c.close()

        threads = [threading.Thread(target=hammer, args=(i,)) for i in range(3)]
        for t in threads:
            t.start()
        time.sleep(0.5)
        server.world.lateness = late = []
        time.sleep(5.0)
        server.world.lateness = None
        stop.set()
        for t in threads:
            t.join()
        conn.close()
    late_ms = np.array(late) * 1e3
    row(f"tick lateness under 3 clients ({sum(counts) / 5.5:,.0f} calls/s), p50", float(np.percentile(late_ms, 50)), "ms", 1.0)
    row(f"tick lateness under 3 clients, p99 ({len(late_ms)} ticks)", float(np.percentile(late_ms, 99)), "ms", 5.0)
    return rows


def format_table(rows: list[dict[str, Any]]) -> str:
    from benchmarks.sim_bench import format_table as fmt

    return fmt(rows)


if __name__ == "__main__":
    print(format_table(run()))
