"""A compute profile made real on one process: threads, an address-space cap and cores of its own.

Every executor runs a batch in a fresh process that applies these before the model loads, so a
1-thread profile means one thread on one dedicated core wherever the batch runs. Cores are leased
through lock files (one per core, `flock`ed for the process's life): two workers on one machine,
from one study or two, never pin the same core, and a dead worker's lease ends with it.
"""
from __future__ import annotations

import fcntl
import os
import resource
import tempfile
import time
from pathlib import Path
from typing import IO

THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")
_held: list[IO[bytes]] = []  # open lock files: the leases last as long as this process


def thread_env(threads: int) -> dict[str, str]:
    """Environment for a child that must run `threads` threads (read by OpenMP and BLAS at import)."""
    return {**{k: str(threads) for k in THREAD_VARS}, "MALLOC_ARENA_MAX": "2"}


def limit_memory(gib: float) -> None:
    """Cap this process's address space (0 = no cap). Only the soft limit: see `lift_memory_cap`."""
    if gib and gib > 0:
        _, hard = resource.getrlimit(resource.RLIMIT_AS)
        resource.setrlimit(resource.RLIMIT_AS, (int(gib * 2**30), hard))


def lift_memory_cap() -> None:
    """Back to the hard limit, to tell "too big for the cap" from "broken" by loading again."""
    _, hard = resource.getrlimit(resource.RLIMIT_AS)
    resource.setrlimit(resource.RLIMIT_AS, (hard, hard))


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far, MB (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def peak_address_space() -> int | None:
    """The most address space this process has mapped so far, bytes (Linux's VmPeak; None elsewhere).

    What RLIMIT_AS caps: under a cap it never exceeds the cap, so a peak above it after the cap is
    lifted was mapped since, by whatever ran uncapped."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmPeak:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def lock_dir() -> Path:
    """Where core leases live on this machine ($LSO_CORE_LOCKS, else the temp folder)."""
    return Path(os.environ.get("LSO_CORE_LOCKS") or Path(tempfile.gettempdir()) / "llm-spacecraft-operator-cores")


def usable_cores() -> list[int]:
    """The cores this process may run on (the container's or the user's affinity, not the machine's)."""
    try:
        return sorted(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return list(range(os.cpu_count() or 1))


def _try_lease(core: int) -> IO[bytes] | None:
    folder = lock_dir()
    folder.mkdir(parents=True, exist_ok=True)
    f = open(folder / f"core-{core}.lock", "wb")
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        f.close()
        return None
    return f


def claim_cores(n: int, *, wait_s: float = 30.0) -> tuple[list[int], bool]:
    """Pin this process to `n` cores no other worker holds; returns (cores, dedicated).

    Waits up to `wait_s` for a worker that is finishing to free its cores. When there still are
    not enough (another study holds them), the process is pinned to free cores first, then shared
    ones, and `dedicated` is False, so the record can say its latencies were measured on shared cores.
    """
    cores = usable_cores()
    n = max(1, min(n, len(cores)))
    got: list[int] = []
    deadline = time.monotonic() + wait_s
    while True:
        for c in cores:
            if c in got:
                continue
            lease = _try_lease(c)
            if lease is not None:
                _held.append(lease)
                got.append(c)
                if len(got) == n:
                    break
        if len(got) == n or time.monotonic() > deadline:
            break
        time.sleep(0.1)
    dedicated = len(got) == n
    chosen = got + [c for c in cores if c not in got][: n - len(got)]
    try:
        os.sched_setaffinity(0, chosen)
    except AttributeError:  # not Linux: no pinning
        dedicated = False
    return sorted(chosen), dedicated
