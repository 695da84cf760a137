"""`agent serve`: the kRPC server in the foreground, until Ctrl-C or SIGTERM."""
from __future__ import annotations

import argparse
import signal
import sys
import threading
from typing import Any

__all__ = ["add_parser"]


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Add `serve` to the `agent` command."""
    p = subparsers.add_parser(
        "serve", help="a kRPC server over the simulator: KSPDG's own environments and runner, headless",
        description="Answers kRPC clients as Kerbal Space Program would, from the simulator: run KSPDG's "
                    "environments, runner and agents unchanged against it (docs/kspdg-server.md).")
    p.add_argument("--address", default="127.0.0.1",
                   help="address to listen on (default %(default)s: this machine only; 0.0.0.0 exposes it)")
    p.add_argument("--rpc-port", type=int, default=50000, help="RPC port (default %(default)s, kRPC's)")
    p.add_argument("--stream-port", type=int, default=50001, help="stream port (default %(default)s, kRPC's)")
    p.add_argument("--time-scale", type=float, default=1.0,
                   help="mission seconds per wall second (default 1, as the game; KSPDG's envs time burns "
                        "and sleeps on the wall clock, so other values change what they fly: see the docs)")
    p.set_defaults(func=_serve)


def _serve(args: Any) -> int:
    from kspserver.server import KRPCServer

    if not args.time_scale > 0.0:
        print(f"agent serve: --time-scale must be a positive number, got {args.time_scale}", file=sys.stderr)
        return 2
    for name in ("rpc_port", "stream_port"):
        port = getattr(args, name)
        if not 0 <= port <= 65535:
            print(f"agent serve: --{name.replace('_', '-')} must be a port number 0-65535, got {port}", file=sys.stderr)
            return 2
    try:
        server = KRPCServer(args.address, args.rpc_port, args.stream_port, time_scale=args.time_scale)
    except OSError as exc:
        print(f"agent serve: cannot listen on {args.address} ports {args.rpc_port}/{args.stream_port}: {exc} "
              "(is another server running? choose other ports with --rpc-port/--stream-port)", file=sys.stderr)
        return 1
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    server.start()
    (host, rpc), (_, stream) = server.rpc_address, server.stream_address
    print(f"agent serve: kRPC server ready on {host} (rpc {rpc}, stream {stream}); "
          f"time scale {args.time_scale:g}; Ctrl-C to stop", flush=True)
    try:
        while not done.wait(0.5):
            pass
    except KeyboardInterrupt:
        pass
    server.stop()
    print("agent serve: stopped", flush=True)
    return 0
