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

`calibrate(backend, ...)` measures and fits; `for_backend` is `agent run --latency calibrated`'s
(a user cache, calibrating once). A study's calibrations, one per model and profile, stored with
the study and handed to its workers, are `comparison.running.calibration`'s: a stored file is
reused, never re-measured, so a committed study reruns identically on any machine.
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
from agent import environment
from agent.loop import run_episode
from agent.operator import LLMOperator
import backends
from backends import engines
import sim

__all__ = ["Leg", "WORKLOADS", "legs_for", "calibrate", "checked", "own_strategy", "profile_facts", "for_backend", "user_cache"]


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


def profile_facts(profile: dict[str, Any]) -> dict[str, Any]:
    """A profile's facts a cost model is checked against (threads resolved: 0 is every core)."""
    threads = int(profile.get("threads") or 0) or (os.cpu_count() or 1)
    return {"name": profile.get("name"), "threads": threads, "n_ctx": int(profile["n_ctx"]),
            "memory_gib": float(profile.get("memory_gib") or 0)}


def checked(cm: CostModel, path: Path, model: str, facts: dict[str, Any]) -> CostModel:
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
    return "thread_cpu" if threads == 1 and engines.is_local(backend) else "wall"


def calibrate(backend: Any, *, model: str, profile: dict[str, Any], workload: str = "standard",
              on_leg: Callable[[int, Leg], None] | None = None, own_strategy: str | None = None) -> CostModel:
    """Fly the workload's legs (`legs_for`) on `backend` and fit the cost model of its decisions."""

    legs = legs_for(workload, own_strategy)
    facts = profile_facts(profile)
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


def own_strategy(model: str) -> str | None:
    """The strategy a tuned models.toml entry was trained for (None for anything else)."""

    entry = backends.load_registry().get(model)
    return entry.strategy if entry is not None else None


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
            calibrate(backend, model=model, profile=facts, workload=workload, own_strategy=own_strategy(model)).save(p)
    return checked(load(p), p, model, facts)
