"""Runs a study: resumable, parallel where cores allow, every episode saved the moment it ends.

Jobs already in the results file are skipped; the rest are cut into batches that share a model
and handed to an executor (`agent.compare.executor`: local processes by default). Each record is
appended to the results file as it arrives. A batch that dies (a crash, a kill) turns its
unfinished episodes into `error` rows that say how it died, and the study goes on; a rerun
retries them.
"""
from __future__ import annotations

import os
import socket
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

from agent.compare import calibration
from agent.compare.executor import Executor, LocalExecutor, max_workers
from agent.compare.store import ResultStore
from agent.compare.study import Job, Study

RESULTS = "results.jsonl"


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
    """As many workers as usable cores divided by the profile's threads, at least one."""
    return max_workers(study.profile)


def is_done(record: dict[str, Any] | None, job: Job) -> bool:
    """Whether a rerun skips `job`: finished, or out of memory under this very profile.

    An out-of-memory row is evidence about one cap; change the profile and the job runs again.
    """
    if record is None:
        return False
    if record.get("status") == "ok":
        return True
    return record.get("status") == "out_of_memory" and record["job"].get("profile") == asdict(job.profile)


def batch_spec(jobs: list[Job], out: Path, study: Study, prepare: str | None,
               costs: "calibration.StudyCostModels | None" = None) -> dict[str, Any]:
    """What a worker needs to fly a batch anywhere: the jobs (each with its cost model when latency
    is calibrated), the driver's models.toml and files."""
    from backends.registry import models_toml_path

    reg_path = models_toml_path()
    try:
        registry = {"path": str(reg_path), "text": reg_path.read_text(encoding="utf-8")}
    except OSError:
        registry = None
    files = sorted({j.model for j in jobs if j.model and os.path.isfile(os.path.expanduser(j.model))})
    dicts = [j.to_dict() for j in jobs]
    if costs is not None:
        dicts = [costs.attach(d) for d in dicts]
    return {"jobs": dicts, "out_dir": str(out.resolve()), "study": study.name,
            "prepare": prepare, "registry": registry,
            "driver": {"host": socket.gethostname(), "files": files, "cwd": os.getcwd()}}


def run_study(study: Study, out_dir: str | Path, *, workers: int | None = None, batch_size: int = 5,
              on_progress: Callable[[int, int, dict[str, Any] | None], None] | None = None,
              executor: Executor | None = None, prepare: str | None = None) -> ResultStore:
    """Run what is not yet done; returns the store holding every finished episode.

    `prepare` is a `module:function(operator, job) -> dict` each batch runs after its model
    loads and before its episodes (its result is stored in every record of the batch).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    store = ResultStore(out / RESULTS)
    records = store.records()
    pending = [j for j in study.jobs if not is_done(records.get(j.key), j)]
    total = len(study.jobs)
    finished = total - len(pending)
    if on_progress:
        on_progress(finished, total, None)
    if not pending:
        if executor:
            executor.close()
        return store
    def calibrating(name: str) -> None:
        if on_progress:
            on_progress(finished, total, {"key": name, "status": "calibrating (once)"})

    # latency = "calibrated": the cost models first, measured here, handed to every executor in the jobs
    costs = calibration.prepare(study, out, pending, calibrating)
    todo = [batch_spec(b, out, study, prepare, costs) for b in batches(pending, batch_size)]
    executor = executor or LocalExecutor(workers)
    limit = executor.slots(study.profile)
    where = executor.describe()
    running: dict[int, dict[str, dict[str, Any]]] = {}  # batch id -> unfinished job key -> job
    next_id = 0

    def accept(keys: dict[str, dict[str, Any]], record: dict[str, Any]) -> None:
        nonlocal finished
        if record["key"] not in keys:  # not (or no longer) expected: never write an episode twice
            return
        del keys[record["key"]]
        record["study"] = study.name
        record["executor"] = where
        store.append(record)
        finished += 1
        if on_progress:
            on_progress(finished, total, record)

    try:
        while todo or running:
            while todo and len(running) < limit:
                spec = todo.pop(0)
                running[next_id] = {j["key"]: j for j in spec["jobs"]}
                executor.start(next_id, spec)
                next_id += 1
            for batch_id, record, why in executor.poll(0.5):
                keys = running.get(batch_id, {})
                if record is not None:
                    accept(keys, record)
                    continue
                running.pop(batch_id, None)
                for job in list(keys.values()):  # ended with work left: record it, do not lose the study
                    accept(keys, {"key": job["key"], "status": "error", "job": job,
                                  "error": f"{why or 'the batch ended'} before finishing this episode",
                                  "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S")})
    finally:
        executor.close()
    return store
