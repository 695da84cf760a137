"""A study's cost models (`latency = "calibrated"`): measured once per model and profile, before any
episode, stored with the study, and handed to the workers inside their jobs.

`calibrate_job(job, path)` is the executor step (any executor: a local process, a Ray task): it
applies the profile's limits, loads the model, calibrates (`agent.calibration.calibrate`) and writes
the file. `StudyCostModels.attach(job)` puts the stored model into the job dict (`job["cost_model"]`)
that a worker reads, so any executor can run calibrated jobs. A stored file is reused, never
re-measured, so a committed study reruns identically on any machine.
"""
from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from agent.build import build_operator
from agent.calibration import calibrate, checked, own_strategy, profile_facts
from agent.latency import CostModel, load
from backends.secrets import redact
from comparison.running.limits import limit_memory
from comparison.running.worker import die_with_parent
import multiprocessing as mp

__all__ = ["calibrate_job", "file_name", "load_for", "prepare", "StudyCostModels"]


def file_name(job: dict[str, Any]) -> str:
    """`smollm2-135m@onboard.json`: one cost model per model (and chosen backend) and profile."""
    subject = job["subject"].removesuffix("@default")
    return f"{subject}@{job['profile']['name']}.json".replace("/", "_")


def load_for(job: dict[str, Any], directory: str | Path) -> CostModel:
    """The stored cost model of the job's model and profile; a mismatch names the file and the fix."""
    path = Path(directory) / file_name(job)
    return checked(load(path), path, job["model"], profile_facts(job["profile"]))


def _error_note(path: Path) -> Path:
    return path.with_name(path.name + ".error")


def calibrate_job(job: dict[str, Any], path: str, workload: str = "standard") -> None:
    """Executor step: under the job's profile limits, load its model, calibrate, write `path`.

    A failure (the model does not fit the cap, say) writes no cost model but a note beside it
    saying why, which `StudyCostModels.failed` reads; the study's episodes then say so.
    """
    die_with_parent()
    profile = job["profile"]
    threads = int(profile["threads"] or 0) or (os.cpu_count() or 1)
    # as the study's workers get them (set before the engines are imported, which read them once)
    os.environ.update(OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads), MALLOC_ARENA_MAX="2")
    try:
        limit_memory(float(profile["memory_gib"]))
        operator = build_operator(model=job["model"], backend=job["backend"], strategy="compact", threads=threads,
                                  n_ctx=int(profile["n_ctx"]))
        try:
            cm = calibrate(operator.backend, model=job["model"], profile=profile, workload=workload,
                           own_strategy=own_strategy(job["model"]))
        finally:
            operator.backend.close()
        cm.save(path)
    except BaseException as exc:  # noqa: BLE001 - reported through the note, the study goes on
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        _error_note(Path(path)).write_text(redact(f"{type(exc).__name__}: {exc}")[:500])
        raise SystemExit(1) from None


def prepare(study: Any, out: str | Path, jobs: list[Any] | None = None,
            on_start: Callable[[str], Any] | None = None) -> "StudyCostModels":
    """Calibrate, one model at a time and before any episode, every cost model `jobs` (default: the
    study's) need and the store lacks; each in its own process under the profile's limits."""

    costs = StudyCostModels(study, Path(out))
    ctx = mp.get_context("spawn")
    for job, path in costs.missing(study.jobs if jobs is None else jobs):
        if on_start:
            on_start(path.name)
        proc = ctx.Process(target=calibrate_job, args=(job, str(path), study.calibration_workload), daemon=True)
        proc.start()
        proc.join()
        costs.failed(path, proc.exitcode)
    return costs


class StudyCostModels:
    """The study's stored cost models (latency = "calibrated"), handed to workers inside the jobs."""

    def __init__(self, study: Any, out: Path) -> None:
        self.on, self.out = study.calibrated, out
        self.dir = Path(study.calibration_dir) if study.calibration_dir else out / "calibration"
        self.errors: dict[str, str] = {}

    def missing(self, pending: list[Any]) -> list[tuple[dict[str, Any], Path]]:
        """One job per model whose cost model is not stored yet."""
        if not self.on:
            return []
        out: dict[Path, dict[str, Any]] = {}
        for job in pending:
            if job.model and job.profile.latency == "calibrated":
                d = job.to_dict()
                path = self.dir / file_name(d)
                if not path.exists():
                    out.setdefault(path, d)
        return [(d, p) for p, d in out.items()]

    def failed(self, path: Path, exitcode: int | None) -> None:
        """After a calibration step: remember why no file was written, for the episodes' rows."""
        note = _error_note(path)
        if not path.exists():
            why = note.read_text().strip() if note.exists() else f"exited with code {exitcode}"
            self.errors[path.name] = f"calibration of {path.name} failed: {why}"
        note.unlink(missing_ok=True)

    def attach(self, job: dict[str, Any]) -> dict[str, Any]:
        """The job with its cost model (or why there is none) for the worker."""
        if not (job.get("model") and job["profile"]["latency"] == "calibrated"):
            return job
        try:
            job["cost_model"] = load_for(job, self.dir).to_dict(samples=False)
            job["cost_model"].update(file=file_name(job), dir=os.path.relpath(self.dir, self.out))
        except ValueError as exc:
            job["cost_model_error"] = self.errors.get(file_name(job), str(exc))
        return job
