"""Runs a study: resumable, parallel where cores allow, every episode saved the moment it ends.

Jobs already in the results file are skipped; the rest are cut into batches that share a model
and handed to an executor (`comparison.running.executor`: local processes by default). Each record is
appended to the results file as it arrives. A batch that dies (a crash, a kill) turns its
unfinished episodes into `error` rows that say how it died, and the study goes on; a rerun
retries them.

A record is reused only when it was flown with the settings the study has now (`changes`: [run],
[env], the profile's values, the server, the model file, the simulator revision, the cost model);
otherwise the run refuses, naming what changed, unless `force` flies the changed cells beside the
old ones (under keys of their own). One study at a time writes a results folder (a lock naming
its pid). Ctrl-C or SIGTERM stops it cleanly: no new episode starts, each worker stops after its
current decision, what was written stays, and the next run resumes.
"""
from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import signal
import socket
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

from comparison.running import calibration
from comparison.running.executor import Executor, LocalExecutor, max_workers
from comparison.running.store import AppendError, ResultStore
from comparison.running.study import Job, Study, StudyError
from agent.latency import load
from backends import BackendError
from backends.registry import models_toml_path
import backends
import sim
from agent import games

RESULTS = "results.jsonl"
LOCK = ".lock"
STOP_GRACE_S = 120.0  # how long an interrupted study waits for its workers' current decisions


class StudyInterrupted(KeyboardInterrupt):
    """Ctrl-C or SIGTERM stopped the study; `finished` of `total` episodes are in the results."""

    def __init__(self, finished: int, total: int, path: Path) -> None:
        super().__init__(f"interrupted: {finished} of {total} episodes are in {path}; "
                         "run the same command again to resume")
        self.finished, self.total, self.path = finished, total, path


@contextlib.contextmanager
def locked(out: Path) -> Iterator[None]:
    """Hold `out` for this study: a second writer gets a one-line StudyError naming this pid.

    Also the writability check: the folder, its lock and its results file must take writes now,
    before any episode flies."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        (out / "transcripts").mkdir(exist_ok=True)
        f = open(out / LOCK, "a+", encoding="utf-8")
    except OSError as exc:
        raise StudyError(f"{out}: cannot write the results folder ({exc.strerror}); give --out a writable folder") from None
    try:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.seek(0)
            holder = f.read().strip() or "unknown"
            raise StudyError(f"{out} is in use by another agent compare (pid {holder}); wait for it to end, "
                             "or give another --out") from None
        try:
            f.seek(0)
            f.truncate()
            f.write(f"{os.getpid()}\n")
            f.flush()
            with open(out / RESULTS, "a", encoding="utf-8"):
                pass
        except OSError as exc:
            raise StudyError(f"{out}: cannot write the results folder ({exc.strerror}); give --out a writable "
                             "folder") from None
        yield
    finally:
        f.close()  # the lock goes with the file; the pid left in it is stale once unlocked


class _Signals:
    """Ctrl-C and SIGTERM in the driver. While episodes fly, the first only asks the study to stop
    (checked between polls, so never in the middle of reading a record or writing a line); the
    second, or one before the flying starts (a calibration), interrupts at once."""

    def __init__(self) -> None:
        self.count, self.soft = 0, False

    def __call__(self, signum: int, frame: Any) -> None:
        self.count += 1
        if not self.soft or self.count > 1:
            raise KeyboardInterrupt(signal.Signals(signum).name)

    @contextlib.contextmanager
    def installed(self) -> Iterator["_Signals"]:
        if threading.current_thread() is not threading.main_thread():  # only the main thread gets signals
            yield self
            return
        before = {sig: signal.signal(sig, self) for sig in (signal.SIGINT, signal.SIGTERM)}
        try:
            yield self
        finally:
            for sig, handler in before.items():
                signal.signal(sig, handler)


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


_UNSET = "(not set)"


def _engine(job: Job) -> str | None:
    try:
        return backends.engine_for(job.model, job.backend, base_url=job.base_url) if job.model else None
    except BackendError:
        return None


def settings(job: Job) -> dict[str, Any]:
    """What the job's result depends on beyond its key, as `changes` names it: [run], [env], the
    profile's values, the server, the model file's and adapter's sha256 (a local models.toml
    entry's), the simulator revision. The code's commit is not here: every commit would orphan
    every record; what a commit changes in results is kept apart by the simulator revision, and
    `comparison.reading.diff` shows what moved between two commits' folders."""

    out: dict[str, Any] = {f"[run] {k}": v for k, v in sorted(job.run.items())}
    out.update({f"[env] {k}": v for k, v in sorted(job.env.items())})
    for k in ("threads", "memory_gib", "n_ctx", "latency"):
        out[f"profile {job.profile.name!r} {k}"] = getattr(job.profile, k)
    out["base_url"] = job.base_url
    out["simulator revision"] = sim.SIMULATOR_REVISION
    if job.model and _engine(job) == "llamacpp":
        entry = backends.load_registry().get(job.model)
        if entry is not None and entry.sha256:
            out["model sha256"] = entry.sha256
            if entry.adapter:
                out["adapter sha256"] = entry.adapter_sha256
    return out


def recorded_settings(record: dict[str, Any]) -> dict[str, Any]:
    """`settings` as a record holds them (old records included: each fact they lack is unknown)."""
    job = record["job"]
    out: dict[str, Any] = {f"[run] {k}": v for k, v in sorted((job.get("run") or {}).items())}
    out.update({f"[env] {k}": v for k, v in sorted((job.get("env") or {}).items())})
    profile = job.get("profile") or {}
    for k in ("threads", "memory_gib", "n_ctx", "latency"):
        out[f"profile {profile.get('name')!r} {k}"] = profile.get(k)
    out["base_url"] = job.get("base_url")
    if isinstance(record.get("environment"), dict):  # before revisions were recorded: revision 1
        out["simulator revision"] = record["environment"].get("simulator_revision", 1)
    op = record.get("operator") or {}
    if op.get("backend") == "llamacpp" and op.get("sha256"):
        out["model sha256"] = op["sha256"]
        if op.get("adapter"):
            out["adapter sha256"] = op.get("adapter_sha256")
    if isinstance(record.get("cost_model"), dict) and record["cost_model"].get("digest"):
        out["cost model"] = record["cost_model"]["digest"]
    return out


class _CostDigests:
    """The digest of each stored cost model a job would be charged with (None: none stored yet)."""

    def __init__(self, study: Study, out: Path) -> None:
        self.costs = calibration.StudyCostModels(study, out)
        self._seen: dict[Path, str | None] = {}

    def __call__(self, job: Job) -> str | None:
        if not (self.costs.on and job.model and job.profile.latency == "calibrated"):
            return None
        path = self.costs.dir / calibration.file_name(job.to_dict())
        if path not in self._seen:
            try:
                self._seen[path] = load(path).digest()
            except ValueError:
                self._seen[path] = None
        return self._seen[path]


def changes(record: dict[str, Any], job: Job, cost_digest: str | None = None) -> list[str]:
    """How `job` would fly otherwise than `record` was flown: ["[run] interval: 5.0 -> 2.0", ...].

    A fact only one side knows (an old record without the model's sha256) is not a change, nor a
    memory cap raised or lifted (an episode that flew under a cap flies the same without it)."""
    now = settings(job)
    if cost_digest is not None:
        now["cost model"] = cost_digest
    then = recorded_settings(record)
    out = []
    for k in [*now, *(k for k in then if k not in now)]:
        if k.startswith(("[run]", "[env]")):
            a, b = then.get(k, _UNSET), now.get(k, _UNSET)
        elif k in now and k in then:
            a, b = then[k], now[k]
        else:
            continue
        if k.endswith(" memory_gib") and isinstance(a, (int, float)) and isinstance(b, (int, float)):
            # a cap only bounds an episode: one that flew under it flies the same under a larger cap or
            # none; under a smaller one it might not fit
            a, b = (a, b) if b and (not a or b < a) else (a, a)
        if a != b:
            show = lambda v: v if v is _UNSET else json.dumps(v)
            out.append(f"{k}: {show(a)} -> {show(b)}")
    return out


def variant_of(job: Job) -> Job:
    """The job under a key of its own, named by a digest of its settings (`--force`)."""
    text = json.dumps(settings(job), sort_keys=True, default=str)
    return replace(job, variant=hashlib.sha256(text.encode()).hexdigest()[:8])


def resume_plan(study: Study, records: dict[str, dict[str, Any]], out: Path, *, force: bool = False) -> list[Job]:
    """The study's jobs as this run flies them: each whose finished record was flown with other
    settings refused (a StudyError naming what changed), or with `force` given a variant key to fly
    beside the old one; a variant flown before is found again without `force`."""
    digest = _CostDigests(study, out)
    plan: list[Job] = []
    changed: dict[str, int] = {}
    for job in study.jobs:
        rec = records.get(job.key)
        if rec is None or rec.get("status") != "ok" or not (diff := changes(rec, job, digest(job))):
            plan.append(job)
            continue
        variant = variant_of(job)
        vrec = records.get(variant.key)
        vdiff = changes(vrec, variant, digest(job)) if vrec is not None and vrec.get("status") == "ok" else []
        if (force or vrec is not None) and not vdiff:
            plan.append(variant)
            continue
        for d in vdiff or diff:
            changed[d] = changed.get(d, 0) + 1
    if changed:
        items = sorted(changed.items(), key=lambda kv: -kv[1])
        said = "; ".join(f"{what} ({n} episode{'s' * (n != 1)})" for what, n in items[:3])
        more = f"; and {len(items) - 3} more" if len(items) > 3 else ""
        fix = ("give another --out (the changed cells were forced before with other settings)" if force
               else "give another --out, or add --force to fly the changed cells beside the old ones")
        raise StudyError(f"{out / RESULTS}: the study changed since these records were flown: {said}{more}; {fix}")
    return plan


def errors(study: Study, store: ResultStore) -> int:
    """How many of the study's episodes ended as `error` rows (a rerun retries them)."""
    records = store.records()
    return sum(1 for j in study.jobs if (records.get(j.key) or {}).get("status") == "error")


def batch_spec(jobs: list[Job], out: Path, study: Study, prepare: str | None,
               costs: "calibration.StudyCostModels | None" = None) -> dict[str, Any]:
    """What a worker needs to fly a batch anywhere: the jobs (each with its cost model when latency
    is calibrated), the driver's models.toml and files, and the games registered at run time."""

    reg_path = models_toml_path()
    try:
        registry = {"path": str(reg_path), "text": reg_path.read_text(encoding="utf-8")}
    except OSError:
        registry = None
    files = sorted({j.model for j in jobs if j.model and os.path.isfile(os.path.expanduser(j.model))})
    dicts = [j.to_dict() for j in jobs]
    if costs is not None:
        dicts = [costs.attach(d) for d in dicts]
    spec = {"jobs": dicts, "out_dir": str(out.resolve()), "study": study.name,
            "prepare": prepare, "registry": registry,
            "driver": {"host": socket.gethostname(), "files": files, "cwd": os.getcwd()}}
    added = {"sim": sim.games.added(), "agent": games.added()}
    if any(added.values()):  # games registered at run time: the worker registers them too
        spec["games"] = added
    return spec


def run_study(study: Study, out_dir: str | Path, *, workers: int | None = None, batch_size: int = 5,
              on_progress: Callable[[int, int, dict[str, Any] | None], None] | None = None,
              executor: Executor | None = None, prepare: str | None = None, force: bool = False) -> ResultStore:
    """Run what is not yet done; returns the store holding every finished episode.

    `prepare` is a `module:function(operator, job) -> dict` each batch runs after its model
    loads and before its episodes (its result is stored in every record of the batch).
    `study.jobs` becomes the jobs as flown (`resume_plan`: with `force`, changed cells under
    variant keys). Raises StudyError (another writer holds `out_dir`, it cannot be written, the
    study changed since its records) before anything flies, and StudyInterrupted after Ctrl-C.
    """
    out = Path(out_dir)
    try:
        with locked(out), _Signals().installed() as signals:
            return _run_locked(study, out, workers=workers, batch_size=batch_size, on_progress=on_progress,
                               executor=executor, prepare=prepare, force=force, signals=signals)
    finally:
        if executor:
            executor.close()


def _run_locked(study: Study, out: Path, *, workers: int | None, batch_size: int,
                on_progress: Callable[[int, int, dict[str, Any] | None], None] | None,
                executor: Executor | None, prepare: str | None, force: bool, signals: _Signals) -> ResultStore:
    store = ResultStore(out / RESULTS)
    store.repair()  # a line cut by a kill: that episode flies again
    records = store.records()
    study.jobs = resume_plan(study, records, out, force=force)
    pending = [j for j in study.jobs if not is_done(records.get(j.key), j)]
    total = len(study.jobs)
    finished = total - len(pending)
    if on_progress:
        on_progress(finished, total, None)
    if not pending:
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
        try:
            store.append(record)
        except AppendError as exc:  # a full disk, say: stop with the records so far, whole
            raise StudyError(f"{exc}; the {finished} episodes before it are kept: make room and rerun to "
                             "resume") from None
        finished += 1
        if on_progress:
            on_progress(finished, total, record)

    def interrupted() -> StudyInterrupted:
        now = store.records()
        return StudyInterrupted(sum(is_done(now.get(j.key), j) for j in study.jobs), total, store.path)

    signals.soft = True
    try:
        while (todo or running) and not signals.count:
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
                if signals.count:  # it stopped because the study is stopping: its rest is for the rerun
                    continue
                for job in list(keys.values()):  # ended with work left: record it, do not lose the study
                    accept(keys, {"key": job["key"], "status": "error", "job": job,
                                  "error": f"{why or 'the batch ended'} before finishing this episode",
                                  "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S")})
        if signals.count:
            # Ctrl-C or SIGTERM: no new batch; each worker stops after its current decision. What
            # they finished is written, what they did not is left for the rerun (no error rows:
            # nothing went wrong). A second Ctrl-C ends the wait at once.
            executor.stop()
            deadline = time.monotonic() + STOP_GRACE_S
            while running and time.monotonic() < deadline:
                for batch_id, record, _ in executor.poll(0.5):
                    if record is not None:
                        accept(running.get(batch_id, {}), record)
                    else:
                        running.pop(batch_id, None)
            raise interrupted()
    except StudyInterrupted:
        raise
    except KeyboardInterrupt:  # the second Ctrl-C: stop now, the records written so far are whole
        raise interrupted() from None
    finally:
        signals.soft = False
        executor.close()
    return store
