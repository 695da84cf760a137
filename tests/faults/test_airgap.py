"""Air-gapped for real: under `make test` a process the suite starts cannot reach any address but
loopback, and where no namespace can be had the wrapper refuses in one line, unless AIRGAP=socket
accepts the pytest process's socket guard alone (said in one line)."""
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


def test_without_a_namespace_the_wrapper_refuses_unless_told_airgap_socket(tmp_path):
    """No `unshare` on PATH: exit 2 with one line and the command never runs; with AIRGAP=socket, one
    line on stderr and the command runs, told which guard it has. Here (root, as in CI) it gets the namespace."""
    show = [sys.executable, "-c", "import os; print(os.environ['LSO_AIRGAP'])"]
    bare = {k: v for k, v in os.environ.items() if k != "AIRGAP"}
    proc = subprocess.run([sys.executable, str(WRAPPER), *show], capture_output=True, text=True, timeout=60,
                          env={**bare, "PATH": str(tmp_path)})
    assert (proc.returncode, proc.stdout) == (2, "")
    assert proc.stderr == ("air-gap: no network namespace here (no unshare command); refusing to run without it: "
                           "AIRGAP=socket runs with only the test process's socket guard\n")
    proc = subprocess.run([sys.executable, str(WRAPPER), *show], capture_output=True, text=True, timeout=60,
                          env={**bare, "PATH": str(tmp_path), "AIRGAP": "socket"})
    assert proc.returncode == 0 and proc.stdout == "socket-guard\n"
    assert proc.stderr == ("air-gap: no network namespace here (no unshare command); AIRGAP=socket: "
                           "only the test process's socket guard applies\n")
    proc = subprocess.run([sys.executable, str(WRAPPER), *show], capture_output=True, text=True, timeout=60, env=bare)
    if os.geteuid() == 0:  # CI's machines and this one: root can always make the namespace
        assert (proc.returncode, proc.stdout, proc.stderr) == (0, "netns\n", "")
    else:
        assert proc.stdout in ("netns\n", "") and (proc.stdout == "netns\n") == (proc.returncode == 0)
