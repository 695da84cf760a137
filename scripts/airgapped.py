#!/usr/bin/env python3
"""Run a command with no network but loopback, for it and for every process it starts.

    python scripts/airgapped.py .venv/bin/python -m pytest      # what `make test` runs

Where the machine allows it (root, or unprivileged user namespaces), the command runs in a new
network namespace (`unshare -n`, else `unshare -rn`) whose only interface is loopback, brought up
here: the CLI, llama_cpp.server, Ray and pip subprocesses cannot reach anything else either.
Where it does not, the wrapper refuses (exit 2, one line saying why): a suite that passed with
only the pytest process guarded would claim an air gap it did not have. `AIRGAP=socket` accepts
the weaker guard: one line says so and the command runs as it is, the test suite's socket guard
(pytest-socket, loopback only) covering the pytest process alone. The command sees which of the
two it got in $LSO_AIRGAP ("netns" or "socket-guard").
"""
from __future__ import annotations

import errno
import fcntl
import os
import shutil
import socket
import struct
import subprocess
import sys

MARK = "LSO_AIRGAP"
OUTSIDE = ("10.255.255.1", 9)  # any non-loopback address: unreachable in the namespace


def loopback_up() -> None:
    """Bring `lo` up (a new namespace starts with it down): SIOCGIFFLAGS, then SIOCSIFFLAGS | IFF_UP."""
    siocgifflags, siocsifflags, iff_up = 0x8913, 0x8914, 0x1
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        flags = struct.unpack("16sH22x", fcntl.ioctl(s, siocgifflags, struct.pack("16sH22x", b"lo", 0)))[1]
        fcntl.ioctl(s, siocsifflags, struct.pack("16sH22x", b"lo", flags | iff_up))


def sealed() -> str | None:
    """None when loopback works and the outside is unreachable; else what is wrong."""
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen(1)
        try:
            socket.create_connection(server.getsockname(), timeout=2).close()
        except OSError as exc:
            return f"loopback does not work ({exc})"
    try:
        socket.create_connection(OUTSIDE, timeout=2).close()
    except OSError as exc:
        return None if exc.errno in (errno.ENETUNREACH, errno.EHOSTUNREACH) else f"outside not unreachable ({exc})"
    return "the outside is reachable"


def main(argv: list[str]) -> int:
    if argv[:1] == ["--inside"]:  # running in the new namespace
        loopback_up()
        problem = sealed()
        if argv[1:2] == ["--probe"]:
            print(problem or "ok")
            return 0 if problem is None else 1
        os.environ[MARK] = "netns"
        os.execvp(argv[1], argv[1:])
    if not argv:
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    unshare = shutil.which("unshare")
    why = "no unshare command"
    for flags in (["-n"], ["-rn"]) if unshare else ():
        probe = subprocess.run([unshare, *flags, sys.executable, __file__, "--inside", "--probe"],
                               capture_output=True, text=True)
        if probe.returncode == 0:
            os.execv(unshare, [unshare, *flags, sys.executable, __file__, "--inside", *argv])
        why = (probe.stdout.strip() or probe.stderr.strip() or f"exit {probe.returncode}").splitlines()[-1]
    if os.environ.get("AIRGAP") != "socket":
        print(f"air-gap: no network namespace here ({why}); refusing to run without it: "
              "AIRGAP=socket runs with only the test process's socket guard", file=sys.stderr)
        return 2
    print(f"air-gap: no network namespace here ({why}); AIRGAP=socket: only the test process's socket guard applies",
          file=sys.stderr)
    os.environ[MARK] = "socket-guard"
    os.execvp(argv[0], argv)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
