"""Air-gapped for real: under `make test` a process the suite starts cannot reach any address but
loopback, and where no namespace can be had the wrapper says so in one line and still runs."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
WRAPPER = ROOT / "scripts" / "airgapped.py"
PROBE = """
import socket, sys
for host, port in (("10.255.255.1", 9), ("1.1.1.1", 443)):
    try:
        socket.create_connection((host, port), timeout=3).close()
        print("REACHED", host)
        sys.exit(1)
    except OSError as exc:
        print(host, exc.errno)
srv = socket.socket(); srv.bind(("127.0.0.1", 0)); srv.listen(1)
socket.create_connection(srv.getsockname(), timeout=3).close()
print("loopback ok")
"""


@pytest.mark.skipif(os.environ.get("LSO_AIRGAP") != "netns",
                    reason="not inside the network namespace (run through `make test` / scripts/airgapped.py)")
def test_a_subprocess_cannot_reach_a_non_loopback_address():
    proc = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, timeout=30)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.splitlines() == ["10.255.255.1 101", "1.1.1.1 101", "loopback ok"]  # 101 = ENETUNREACH


def test_the_wrapper_gives_a_namespace_or_says_in_one_line_that_it_cannot(tmp_path):
    """No `unshare` on PATH: one line on stderr, and the command still runs, told which guard it has."""
    show = [sys.executable, "-c", "import os; print(os.environ['LSO_AIRGAP'])"]
    proc = subprocess.run([sys.executable, str(WRAPPER), *show], capture_output=True, text=True, timeout=60,
                          env={**os.environ, "PATH": str(tmp_path)})
    assert proc.returncode == 0 and proc.stdout == "socket-guard\n"
    assert proc.stderr == ("air-gap: no network namespace here (no unshare command); "
                           "only the test process's socket guard applies\n")
    proc = subprocess.run([sys.executable, str(WRAPPER), *show], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and proc.stdout in ("netns\n", "socket-guard\n")
    assert proc.stderr == "" if proc.stdout == "netns\n" else proc.stderr.startswith("air-gap: no network namespace")
