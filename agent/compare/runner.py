"""Runs a study: resumable, parallel where cores allow, every episode saved the moment it ends.

Jobs already in the results file are skipped; the rest are cut into batches that share a model
and run in spawned worker processes (as many at once as the profile's threads leave cores for).
A worker that dies (a cap hit in native code, a crash) turns its unfinished episodes into rows
(`out_of_memory` under a cap, `error` otherwise) and the study goes on.
"""
from __future__ import annotations

import multiprocessing as mp
import os
import queue as queue_mod
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agent.compare import calibration, environment
from agent.compare.store import ResultStore
from agent.compare.study import Job, Study

RESULTS = "results.jsonl"


@dataclass
class _Running:
    process: Any
    keys: dict[str, dict[str, Any]]  # unfinished job key -> job dict


def batches(jobs: list[Job], size: int) -> list[list[Job]]:
    """Jobs grouped by shared model, each group cut into batches of at most `size` episodes."""
    groups: dict[tuple[str, ...], list[Job]] = {}
    for j in jobs:
        groups.setdefault(j.group, []).append(j)
    out = []
    for g in groups.values():
        out.extend(g[i:i + size] for i in range(0, len(g), size))
    return out


def default_workers(study: Study) -> int:
    """As many workers as cores divided by the profile's threads, at least one."""
    return max(1, (os.cpu_count() or 1) // study.profile.resolved_threads())


def run_study(study: Study, out_dir: str | Path, *, workers: int | None = None, batch_size: int = 5,
              on_progress: Callable[[int, int, dict[str, Any] | None], None] | None = None) -> ResultStore:
    """Run what is not yet done; returns the store holding every finished episode."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    store = ResultStore(out / RESULTS)
    done = store.done_keys()
    pending = [j for j in study.jobs if j.key not in done]
    total = len(study.jobs)
    finished = total - len(pending)
    if on_progress:
        on_progress(finished, total, None)
    if not pending:
        return store
    env_record = environment.describe()
    todo = batches(pending, batch_size)
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    running: list[_Running] = []
    limit = workers or default_workers(study)
    threads = str(study.profile.resolved_threads())
    def calibrating(name: str) -> None:
        if on_progress:
            on_progress(finished, total, {"key": name, "status": "calibrating (once)"})

    costs = calibration.prepare(study, out, pending, calibrating)  # latency = "calibrated": cost models first

    def accept(record: dict[str, Any]) -> None:
        nonlocal finished
        if "key" not in record:  # a worker's hello
            return
        record["study"] = study.name
        record["environment"] = env_record
        store.append(record)
        finished += 1
        for r in running:
            r.keys.pop(record["key"], None)
        if on_progress:
            on_progress(finished, total, record)

    try:
        while todo or running:
            while todo and len(running) < limit:
                batch = [costs.attach(j.to_dict()) for j in todo.pop(0)]
                saved = {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "MALLOC_ARENA_MAX")}
                os.environ.update(OMP_NUM_THREADS=threads, OPENBLAS_NUM_THREADS=threads, MKL_NUM_THREADS=threads, MALLOC_ARENA_MAX="2")
                try:
                    from agent.compare.worker import work

                    p = ctx.Process(target=work, args=(batch, q, str(out), os.getpid()), daemon=True)
                    p.start()
                finally:
                    for k, v in saved.items():
                        if v is None:
                            os.environ.pop(k, None)
                        else:
                            os.environ[k] = v
                running.append(_Running(p, {b["key"]: b for b in batch}))
            try:
                accept(q.get(timeout=0.5))
            except queue_mod.Empty:
                pass
            for r in list(running):
                if r.process.is_alive():
                    continue
                r.process.join()
                _drain(q, accept)
                if r.keys:  # died with work left: record it, do not lose the study
                    code = r.process.exitcode
                    capped = study.profile.memory_gib > 0
                    status = "out_of_memory" if capped and code not in (0, None) else "error"
                    for job in list(r.keys.values()):
                        accept({"key": job["key"], "status": status, "job": job,
                                "error": f"worker exited with code {code} before finishing this episode",
                                "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S")})
                running.remove(r)
    finally:
        for r in running:
            if r.process.is_alive():
                r.process.terminate()
    return store


def _drain(q: Any, accept: Callable[[dict[str, Any]], None]) -> None:
    while True:
        try:
            accept(q.get(timeout=0.2))
        except queue_mod.Empty:
            return
