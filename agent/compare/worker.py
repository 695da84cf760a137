"""A study worker: one process per batch of episodes that share a model, under the profile's limits.

The memory cap is RLIMIT_AS on this process, set before the model loads, so a model too big for
the profile fails here, in its own process, and comes back as `out_of_memory` rows instead of
taking the study down. Threads are set through the environment by the parent before the spawn,
so OpenMP and BLAS see them at import.
"""
from __future__ import annotations

import os
import resource
import time
import traceback
from pathlib import Path
from typing import Any

OOM_WORDS = ("memory", "alloc", "mmap", "failed to load", "cannot allocate", "bad_alloc")


def die_with_parent() -> None:
    """Linux: have the kernel kill this worker when the study process dies (kill -9 included)."""
    try:
        import ctypes
        import signal

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # not Linux: the getppid() check between episodes remains
        pass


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


def looks_like_oom(exc: BaseException, capped: bool) -> bool:
    """Under a cap, a failed allocation shows up as MemoryError or a load error about memory."""
    if isinstance(exc, MemoryError):
        return True
    text = f"{type(exc).__name__}: {exc}".lower()
    return capped and any(w in text for w in OOM_WORDS)


def _operator(job: dict[str, Any]) -> Any:
    from agent.build import build_operator

    run = job["run"]
    if job["policy"]:
        return build_operator(policy=job["policy"], episode_timeout=float(job["env"].get("episode_timeout", 240.0)),
                              scenario=job["scenario"])
    options = {"text_chars": int(run["text_chars"])} if "text_chars" in run else {}
    return build_operator(model=job["model"], backend=job["backend"], strategy=job["strategy"], scenario=job["scenario"],
                          mode=job.get("mode") or run.get("mode", "constrained"),
                          threads=job["profile"]["threads"] or os.cpu_count(),
                          n_ctx=job["profile"]["n_ctx"], max_tokens=run.get("max_tokens"),
                          temperature=float(run.get("temperature", 0.0)), **options)


def distance_series(transcript: Path, spacing: float = 1.0) -> dict[str, list[float]]:
    """Mission time and distance about every `spacing` seconds of the steps (the closest and the last
    step always kept), so reports can plot without the transcripts and records stay small."""
    import numpy as np

    from agent import transcript as tr
    from agent.plots import steps_array

    obs = steps_array(tr.read(transcript))
    d = np.linalg.norm(obs[:, 9:12] - obs[:, 3:6], axis=1)
    keep, last = [], -np.inf
    for i, t in enumerate(obs[:, 0]):
        if t - last >= spacing - 1e-9 or i == len(d) - 1 or i == int(d.argmin()):
            keep.append(i)
            last = t
    return {"t": [round(float(obs[i, 0]), 2) for i in keep], "distance": [round(float(d[i]), 2) for i in keep]}


def _loads_uncapped(job: dict[str, Any]) -> bool:
    """True when the operator that failed under the cap builds without it: the cap was the cause."""
    lift_memory_cap()
    try:
        _operator(job)
    except BaseException:  # noqa: BLE001
        return False
    return True


def work(jobs: list[dict[str, Any]], queue: Any, out_dir: str, parent_pid: int) -> None:
    """Fly `jobs` (same model, same profile) and put one record per episode on `queue`."""
    gib = float(jobs[0]["profile"]["memory_gib"])
    capped = gib > 0
    base: dict[str, Any] = {"worker_pid": os.getpid()}
    # latency = "calibrated": the runner hands the stored cost model over inside the jobs; the
    # records keep only its identity
    cost_data, cost_error = jobs[0].get("cost_model"), jobs[0].get("cost_model_error")
    for job in jobs:
        job.pop("cost_model", None)
        job.pop("cost_model_error", None)

    def send(job: dict[str, Any], status: str, **fields: Any) -> None:
        queue.put({"key": job["key"], "status": status, "job": job, "peak_memory_mb": peak_rss_mb(),
                   "load_average": os.getloadavg()[0],
                   "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S"), **base, **fields})

    die_with_parent()
    if os.getppid() != parent_pid:  # the parent died before the death signal was armed
        return
    # Start the queue's feeder thread (and its stack) before the cap, so a worker over its cap
    # can still say why.
    queue.put({"hello": os.getpid()})
    try:
        limit_memory(gib)
        import sim
        from agent.loop import DEFAULT_ACTION_DURATION, run_episode

        load_start = time.perf_counter()
        operator = _operator(jobs[0])
        load_s = time.perf_counter() - load_start
        info = operator.describe()
    except BaseException as exc:  # noqa: BLE001 - every failure becomes a row, the study goes on
        status = "out_of_memory" if looks_like_oom(exc, capped) or (capped and _loads_uncapped(jobs[0])) else "error"
        error = f"{type(exc).__name__}: {exc}"[:500]
        if status == "out_of_memory":
            error = f"does not fit in {gib:g} GiB (it loads without the cap): {error}"
        for job in jobs:
            send(job, status, error=error)
        return
    cost_model = None
    if jobs[0]["profile"]["latency"] == "calibrated" and jobs[0].get("model"):
        if cost_data is None:
            for job in jobs:
                send(job, "error", error=f"no cost model for latency 'calibrated': {cost_error or 'none was given'}")
            return
        from agent.latency import CostModel

        cost_model = CostModel.from_dict(cost_data)
        base["cost_model"] = {"file": cost_data.get("file"), "dir": cost_data.get("dir"), "digest": cost_model.digest()}

    for i, job in enumerate(jobs):
        if os.getppid() != parent_pid:  # the study was killed: stop, do not orphan work
            return
        transcript = Path(out_dir) / "transcripts" / (job["key"].replace("|", "__").replace("/", "_").replace("@", "_at_") + ".jsonl")
        transcript.parent.mkdir(parents=True, exist_ok=True)
        transcript.unlink(missing_ok=True)
        try:
            env = sim.make(job["scenario"], **job["env"])
            run = job["run"]
            latency = job["profile"]["latency"]
            if latency == "calibrated" and cost_model is None:  # a baseline: its decisions cost no model time
                latency = "none"
            result = run_episode(env, operator, seed=job["seed"], interval=float(run.get("interval", 5.0)),
                                 action_duration=float(run.get("action_duration", DEFAULT_ACTION_DURATION)),
                                 burn=run.get("burn"), latency=latency,
                                 on_failure=run.get("on_failure", "coast"), transcript=transcript,
                                 scenario=job["scenario"], cost_model=cost_model)
        except BaseException as exc:  # noqa: BLE001
            oom = looks_like_oom(exc, capped)
            send(job, "out_of_memory" if oom else "error", error=f"{type(exc).__name__}: {exc}"[:500],
                 traceback=traceback.format_exc()[-2000:])
            if oom:  # the model does not fit: the rest of this batch would fail the same way
                for rest in jobs[i + 1:]:
                    send(rest, "out_of_memory", error="an earlier episode of this model ran out of memory")
                return
            continue
        send(job, "ok", result=result.to_dict(), operator=info, load_seconds=load_s,
             transcript=str(transcript.relative_to(out_dir)), series=distance_series(transcript))
