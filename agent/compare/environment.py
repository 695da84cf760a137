"""What a result was measured on: the machine (host, CPU model, cores), package versions, simulator
revision and commit, date."""
from __future__ import annotations

import os
import platform
import socket
import subprocess
import time
from pathlib import Path
from importlib import metadata
from typing import Any

PACKAGES = ("llm-spacecraft-operator", "numpy", "scipy", "gymnasium", "llama-cpp-python", "transformers",
            "torch", "outlines", "openai", "lamberthub")


def cpu_model() -> str:
    """The CPU's marketing name from /proc/cpuinfo, or the platform's guess."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def versions() -> dict[str, str | None]:
    """Installed versions of the packages that shape a result (None: not installed)."""
    out: dict[str, str | None] = {}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


# A study writes its records into the tree (results/, runs/): that is data, not a change of code.
DATA_DIRS = ("results", "runs")


def commit(root: Path | None = None) -> str | None:
    """The source tree's git commit (with "+dirty" when its code has uncommitted changes), or None.

    Changes under DATA_DIRS do not count: otherwise a study's own first record would mark every
    later one dirty."""
    root = root or Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], cwd=root, capture_output=True,
                              text=True, timeout=10)
        if head.returncode != 0:
            return None
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", ".",
                                *(f":(exclude){d}" for d in DATA_DIRS)],
                               cwd=root, capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return head.stdout.strip() + ("+dirty" if dirty else "")


def describe() -> dict[str, Any]:
    """The record stored beside every result."""
    import sim

    return {"host": socket.gethostname(), "cpu": cpu_model(), "cores": os.cpu_count(), "python": platform.python_version(),
            "platform": platform.platform(), "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "packages": versions(),
            "simulator_revision": sim.SIMULATOR_REVISION, "commit": commit()}
