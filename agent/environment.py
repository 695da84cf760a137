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
import sim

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


def source_root() -> Path:
    """The folder holding this code's checkout (the repository, when it is one)."""
    return Path(__file__).resolve().parents[1]


def uncommitted(root: Path | None = None) -> list[str] | None:
    """The tracked files with uncommitted changes outside DATA_DIRS (`git status` lines), or None
    when `root` is not a git checkout."""
    root = root or source_root()
    try:
        if subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, timeout=10).returncode != 0:
            return None
        status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", ".",
                                 *(f":(exclude){d}" for d in DATA_DIRS)],
                                cwd=root, capture_output=True, text=True, timeout=10).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    return [line.strip() for line in status.splitlines() if line.strip()]


def commit(root: Path | None = None) -> str | None:
    """The source tree's git commit (with "+dirty" when its code has uncommitted changes), or None.

    Changes under DATA_DIRS do not count: otherwise a study's own first record would mark every
    later one dirty."""
    root = root or source_root()
    try:
        head = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], cwd=root, capture_output=True,
                              text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    dirty = uncommitted(root)
    if head.returncode != 0 or dirty is None:
        return None
    return head.stdout.strip() + ("+dirty" if dirty else "")


def dirty_tree_error(out: Path, root: Path | None = None) -> str | None:
    """Why `out` may not be written from this tree, or None: a results folder inside the
    repository (not one git ignores) holds records that name a commit, so they come from a clean
    tree (changes under DATA_DIRS aside)."""
    root = (root or source_root()).resolve()
    where = Path(out).resolve()
    try:
        where.relative_to(root)
    except ValueError:
        return None  # outside the repository: scratch, whatever the tree
    try:  # a folder git ignores (runs/, the default) is scratch too: its records are never committed
        if subprocess.run(["git", "check-ignore", "-q", str(where)], cwd=root, capture_output=True,
                          timeout=10).returncode == 0:
            return None
    except (OSError, subprocess.SubprocessError):
        pass
    changed = uncommitted(root)
    if not changed:
        return None
    shown = ", ".join(line.split(maxsplit=1)[-1] for line in changed[:3]) + (f" and {len(changed) - 3} more"
                                                                               if len(changed) > 3 else "")
    return (f"{out} is inside the repository and its code has uncommitted changes ({shown}): records written there "
            "must come from a commit; commit first, or give --out outside the repository, or --allow-dirty for "
            "scratch work")


def describe() -> dict[str, Any]:
    """The record stored beside every result."""

    return {"host": socket.gethostname(), "cpu": cpu_model(), "cores": os.cpu_count(), "python": platform.python_version(),
            "platform": platform.platform(), "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "packages": versions(),
            "simulator_revision": sim.SIMULATOR_REVISION, "commit": commit()}
