"""Where a study's batches run: one interface, the local process pool being one implementation.

An executor starts batches (`worker.run_batch` specs) and reports, as they happen, each record a
batch emits and the end of each batch (with why, if it died). The runner does everything else
(what is pending, the results file, rows for work a dead batch left), so every executor resumes,
streams and fails the same way. Whatever runs before a batch's episodes (a calibration, say) is
part of the spec (`prepare`), so it runs under any executor without the executor knowing.
"""
from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import queue as queue_mod
import signal
import sys
import types
from abc import ABC, abstractmethod
from collections.abc import Iterator
from typing import Any

from comparison.running.limits import thread_env, usable_cores
from comparison.running.profile import Profile
from comparison.running.worker import STOPPED_EXIT
from comparison.running.worker import batch_main

# (batch id, record or None, None or why the batch ended abnormally); record None = the batch ended
Event = tuple[int, "dict[str, Any] | None", "str | None"]


def max_workers(profile: Profile) -> int:
    """Batches one machine can run at once: its usable cores over the profile's threads, at least one."""
    return max(1, len(usable_cores()) // profile.resolved_threads())


def exit_reason(code: int | None) -> str:
    """A dead process's exit code in words (negative codes are signals)."""
    if code is not None and code < 0:
        if -code == signal.SIGILL:  # the one signal with a known fix
            return ("killed by SIGILL (an instruction this CPU lacks: llama.cpp was compiled for another CPU; "
                    "run ./scripts/setup.sh on this machine, which builds it for the flags this CPU reports)")
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"

    if code == STOPPED_EXIT:
        return "stopped by Ctrl-C or SIGTERM"
    return f"exited with code {code}"


@contextlib.contextmanager
def bare_main() -> Iterator[None]:
    """Spawn without the parent's `__main__` (the agent script, pytest, a Ray worker's loop).

    A spawned child re-runs its parent's main script unless told otherwise; a batch needs nothing
    from it (its target is importable), and a Ray worker's main would import Ray into the child
    and inflate the memory it starts with under the cap. So every batch starts the same lean way.
    """
    main = sys.modules["__main__"]
    sys.modules["__main__"] = types.ModuleType("__main__")
    try:
        yield
    finally:
        sys.modules["__main__"] = main


class Executor(ABC):
    """Runs batch specs somewhere and streams back what they emit."""

    name = "executor"

    @abstractmethod
    def slots(self, profile: Profile) -> int:
        """How many batches may run at once."""

    @abstractmethod
    def start(self, batch_id: int, spec: dict[str, Any]) -> None:
        """Start one batch; its records and end come back from `poll`."""

    @abstractmethod
    def poll(self, timeout: float) -> list[Event]:
        """What happened since the last call, waiting up to `timeout` seconds for something."""

    def describe(self) -> dict[str, Any]:
        """For the results: which executor ran the episodes."""
        return {"executor": self.name}

    def stop(self) -> None:
        """Ask what runs to end after its current decision (Ctrl-C); `poll` then reports the ends.
        An executor that cannot ask stops it now."""
        self.close()

    def close(self) -> None:
        """Stop whatever still runs (idempotent)."""


class LocalExecutor(Executor):
    """Spawned processes on this machine, each pinned to cores of its own."""

    name = "local"

    def __init__(self, workers: int | None = None, *, address: str | None = None) -> None:
        # address: the executors' common signature (`executors.make`); this machine joins no cluster
        self.workers = workers
        self._ctx = mp.get_context("spawn")
        self._queue = self._ctx.Queue()
        self._procs: dict[int, Any] = {}
        self._keys: dict[str, int] = {}

    def slots(self, profile: Profile) -> int:
        most = max_workers(profile)
        return min(self.workers, most) if self.workers else most

    def start(self, batch_id: int, spec: dict[str, Any]) -> None:
        env = thread_env(spec["jobs"][0]["profile"]["threads"] or len(usable_cores()))
        saved = {k: os.environ.get(k) for k in env}
        os.environ.update(env)  # a spawned child reads them before OpenMP and BLAS start
        try:
            p = self._ctx.Process(target=batch_main, args=(spec, self._queue, os.getpid()), daemon=True)
            with bare_main():
                p.start()
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
        self._procs[batch_id] = p
        for job in spec["jobs"]:
            self._keys[job["key"]] = batch_id

    def _record(self, rec: dict[str, Any]) -> Event | None:
        if "key" not in rec:  # a batch's hello
            return None
        return (self._keys.get(rec["key"], -1), rec, None)

    def poll(self, timeout: float) -> list[Event]:
        events: list[Event] = []
        try:
            ev = self._record(self._queue.get(timeout=timeout))
            if ev:
                events.append(ev)
        except queue_mod.Empty:
            pass
        for batch_id, p in list(self._procs.items()):
            if p.is_alive():
                continue
            p.join()
            events += self._drain()
            events.append((batch_id, None, None if p.exitcode == 0 else f"worker {exit_reason(p.exitcode)}"))
            del self._procs[batch_id]
        return events

    def _drain(self) -> list[Event]:
        out = []
        while True:
            try:
                ev = self._record(self._queue.get(timeout=0.2))
            except queue_mod.Empty:
                return out
            if ev:
                out.append(ev)

    def stop(self) -> None:
        for p in self._procs.values():
            if p.is_alive():
                p.terminate()  # SIGTERM: the worker stops after its current decision (worker.Stopped)

    def close(self) -> None:
        for p in self._procs.values():
            if p.is_alive():
                p.kill()  # a worker takes SIGTERM as "stop soon"; closing means now
                p.join(timeout=5)
        self._procs.clear()
