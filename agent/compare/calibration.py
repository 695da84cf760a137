"""Calibration: measure once what a model's decisions cost here, and fit its `CostModel`.

A calibration flies a few short real episodes ("legs") with the model under the profile's
threads and context, each leg chosen to spread one feature of the cost model: short and long new
prompts (compact and verbose observations, context trims), many sampled tokens (a reasoning
string, free text), forced grammar text (JSON keys, discrete words) and contexts up to the
profile's budget. Legs fly with no latency charged, so each has a fixed number of decisions
whatever the model's speed; what is measured is every model call's wall time and, for a
1-thread profile, the deciding thread's CPU time, which other processes on a shared machine
barely disturb (on a dedicated flight computer the two agree). The first leg is a whole episode
of the studies' usual strategy (a tuned model's own prompt, for a tuned model: its short prompt is
nothing like the others'), and the fit says how well the other legs predict it.

`calibrate_job(job, path)` is the executor step (any executor: a local process, a Ray task):
it applies the profile's limits, loads the model, calibrates and writes the file. A stored file
is reused, never re-measured, so a committed study reruns identically on any machine.
"""
from __future__ import annotations

import os
import tempfile
import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

from agent.latency import CostModel, fit, load
from agent import transcript as tr
from agent.build import build_operator
from agent.compare import environment
from agent.compare.worker import die_with_parent, limit_memory
from agent.loop import run_episode
from agent.operator import LLMOperator
from backends.secrets import redact
import backends
import sim

__all__ = ["Leg", "WORKLOADS", "legs_for", "calibrate", "calibrate_job", "file_name", "load_for", "for_backend", "user_cache",
           "prepare", "StudyCostModels"]


@dataclass(frozen=True)
class Leg:
    strategy: str
    mode: str  # "constrained" or "free"
    scenario: str
    seconds: float  # mission time flown; decisions every 5 s
    max_tokens: int | None = None  # free text is capped so a leg stays short on a slow model

    @property
    def name(self) -> str:
        return f"{self.strategy} {self.mode} {self.scenario} {self.seconds:g}s"


WORKLOADS: dict[str, tuple[Leg, ...]] = {
    "standard": (
        Leg("compact+fewshot", "constrained", "pe1_e1_i3", 240.0),  # a whole episode: the held-out check
        Leg("augmented", "constrained", "pe1_e1_i3", 90.0),  # ~450-token observations, full-context trims
        Leg("compact+reasoning", "constrained", "pe1_e3_i3", 60.0),  # up to 160 sampled characters
        Leg("compact", "free", "pe1_e1_i3", 30.0, max_tokens=96),  # free text, no grammar
        Leg("cot", "constrained", "pe1_e1_i3", 45.0),  # long system prompt, discrete words forced
    ),
    # Seconds, for tests and smoke runs: too few decisions for a cost model worth committing.
    "quick": (
        Leg("compact", "constrained", "pe1_e1_i3", 30.0),
        Leg("compact+reasoning", "constrained", "pe1_e3_i3", 20.0),
    ),
}


def legs_for(workload: str, own_strategy: str | None = None) -> tuple[Leg, ...]:
    """The workload's legs; a tuned model's own strategy flies first, a whole episode, so that the
    fit sees the decisions the model makes in a study (a cost model fitted only on the untuned
    prompts overcharged the tuned SmolLM2 by 32%: 431 ms predicted, 325 ms measured)."""
    if workload not in WORKLOADS:
        raise ValueError(f"unknown calibration workload {workload!r}; choose from {', '.join(WORKLOADS)}")
    legs = WORKLOADS[workload]
    if own_strategy is None:
        return legs
    return (Leg(own_strategy, "constrained", legs[0].scenario, legs[0].seconds),) + legs


def file_name(job: dict[str, Any]) -> str:
    """`smollm2-135m@onboard.json`: one cost model per model (and chosen backend) and profile."""
    subject = job["subject"].removesuffix("@default")
    return f"{subject}@{job['profile']['name']}.json".replace("/", "_")


def _profile_facts(profile: dict[str, Any]) -> dict[str, Any]:
    threads = int(profile.get("threads") or 0) or (os.cpu_count() or 1)
    return {"name": profile.get("name"), "threads": threads, "n_ctx": int(profile["n_ctx"]),
            "memory_gib": float(profile.get("memory_gib") or 0)}


def load_for(job: dict[str, Any], directory: str | Path) -> CostModel:
    """The stored cost model of the job's model and profile; a mismatch names the file and the fix."""
    path = Path(directory) / file_name(job)
    return _checked(load(path), path, job["model"], _profile_facts(job["profile"]))


def _checked(cm: CostModel, path: Path, model: str, facts: dict[str, Any]) -> CostModel:
    for key in ("threads", "n_ctx"):
        if cm.profile.get(key) != facts[key]:
            raise ValueError(f"{path} was calibrated with {key}={cm.profile.get(key)}, this run has {facts[key]}; "
                             "delete the file to recalibrate, or use the threads and context it was measured with")
    if cm.model != model:
        raise ValueError(f"{path} is the cost model of {cm.model!r}, not {model!r}; delete it to recalibrate")
    return cm


@contextmanager
def _mode(backend: Any, mode: str) -> Iterator[None]:
    """Fly one leg in another reply mode on the loaded model (the mode is read per call)."""
    before = backend.mode
    backend.mode = mode
    try:
        yield
    finally:
        backend.mode = before


def _clock(threads: int, backend: str | None) -> str:
    """What to fit: a local 1-thread model computes in the deciding thread, so its CPU time is its
    latency without other processes' share of the machine; anything else is timed by the wall."""
    return "thread_cpu" if threads == 1 and backend in ("llamacpp", "hf") else "wall"


def calibrate(backend: Any, *, model: str, profile: dict[str, Any], workload: str = "standard",
              on_leg: Callable[[int, Leg], None] | None = None, own_strategy: str | None = None) -> CostModel:
    """Fly the workload's legs (`legs_for`) on `backend` and fit the cost model of its decisions."""

    legs = legs_for(workload, own_strategy)
    facts = _profile_facts(profile)
    load_before = os.getloadavg()
    start = time.perf_counter()
    samples: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="calibration-") as tmp:
        for i, leg in enumerate(legs):
            if on_leg:
                on_leg(i, leg)
            with _mode(backend, leg.mode):
                operator = LLMOperator(backend, leg.strategy, max_tokens=leg.max_tokens)
                env = sim.make(leg.scenario, episode_timeout=leg.seconds)
                obs, _ = env.reset(seed=0)
                operator.decide(obs)  # warm-up: grammar masks and the cold prompt, not measured
                path = Path(tmp) / f"leg{i}.jsonl"
                run_episode(env, operator, seed=0, latency="none", transcript=path, scenario=leg.scenario)
            for r in tr.read(path):
                if r.get("type") == "decision" and r.get("source") == "model":
                    samples.append({"leg": i, "prompt_tokens": r["prompt_tokens"], "cached_tokens": r["cached_tokens"],
                                    "completion_tokens": r["completion_tokens"],
                                    "forced_tokens": r.get("forced_tokens", 0),
                                    "wall_s": round(r["latency_s"], 6), "cpu_s": round(r.get("cpu_s") or 0.0, 6)})
    info = backend.describe() if hasattr(backend, "describe") else {}
    return fit(samples, model=model, clock=_clock(facts["threads"], info.get("backend")),
               groups=[legs[s["leg"]].name for s in samples],
               profile=facts, machine=environment.describe(),
               meta={"workload": workload, "legs": [leg.name for leg in legs], "backend": info.get("backend"),
                     "sha256": info.get("sha256"), "load_average_before": list(load_before),
                     "load_average_after": list(os.getloadavg()), "seconds": round(time.perf_counter() - start, 1)})


def _error_note(path: Path) -> Path:
    return path.with_name(path.name + ".error")


def _own_strategy(model: str) -> str | None:
    """The strategy a tuned models.toml entry was trained for (None for anything else)."""

    entry = backends.load_registry().get(model)
    return entry.strategy if entry is not None else None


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
                           own_strategy=_own_strategy(job["model"]))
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
    import multiprocessing as mp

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


def user_cache() -> Path:
    """Where `agent run --latency calibrated` keeps cost models: $LSO_CALIBRATION_CACHE or ~/.cache/..."""
    env = os.environ.get("LSO_CALIBRATION_CACHE")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "llm-spacecraft-operator" / "calibration"


def for_backend(backend: Any, *, path: str | Path | None = None, workload: str = "standard",
                on_calibrate: Callable[[Path], None] | None = None) -> CostModel:
    """The cost model of a loaded backend: from `path`, else the user cache, calibrating once if absent.

    A file for another model, thread count or context length is refused (the message names it).
    """
    model = getattr(backend, "model_name", None) or "model"
    facts = {"name": "run", "threads": int(getattr(backend, "threads", 0) or 0) or (os.cpu_count() or 1),
             "n_ctx": int(backend.context_length), "memory_gib": 0.0}
    if path is not None:
        p = Path(path)
    else:
        engine = getattr(backend, "name", "engine")
        p = user_cache() / f"{model}@{engine}-{facts['threads']}t-{facts['n_ctx']}ctx.json".replace("/", "_")
        if not p.exists():
            if on_calibrate:
                on_calibrate(p)
            calibrate(backend, model=model, profile=facts, workload=workload, own_strategy=_own_strategy(model)).save(p)
    return _checked(load(p), p, model, facts)
