"""Study files: models x strategies x scenarios x seeds under a named compute profile.

A study expands into `Job`s, one per episode, each with a stable `key`, so a rerun can skip what
its results file already holds and a report can group rows without guessing.

    name = "onboard"
    models = ["smollm2-135m", { name = "gpt-4o-mini", backend = "openai" },
              { name = "smollm2-135m", backend = "openai", base_url = "http://127.0.0.1:8080/v1" }]
    strategies = ["augmented+fewshot"]
    baselines = ["naive", "predictive", "lambert"]
    scenarios = ["pe1_e1_i3", "pe1_e3_i3"]
    seeds = 5                      # or a list: [0, 1, 2]
    profile = "onboard"            # built in: onboard, ground; or define [profiles.NAME]
    executor = "local"             # or "ray" (agent compare --executor overrides it)
    [env]                          # simulator options, e.g. episode_timeout = 240
    [run]                          # interval, burn, mode, on_failure, max_tokens
"""
from __future__ import annotations

import os
import tomllib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

BUILTIN_PROFILES: dict[str, dict[str, Any]] = {
    # 1 thread and 2 GiB: the class of flight computer the paper's future work worries about.
    "onboard": {"threads": 1, "memory_gib": 2.0, "n_ctx": 2048, "latency": "measured"},
    # A ground station: every core, no memory cap.
    "ground": {"threads": 0, "memory_gib": 0.0, "n_ctx": 4096, "latency": "measured"},
}
PROFILE_KEYS = {"threads", "memory_gib", "n_ctx", "latency"}
RUN_KEYS = {"interval", "burn", "mode", "on_failure", "max_tokens", "temperature"}
TOP_KEYS = {"name", "description", "models", "strategies", "baselines", "scenarios", "seeds", "profile",
            "profiles", "env", "run", "executor"}
EXECUTORS = ("local", "ray")


class StudyError(ValueError):
    """A study file that cannot run; the message names the file, the field and the fix."""


@dataclass(frozen=True)
class Profile:
    """Compute limits applied to each model's worker process."""

    name: str
    threads: int  # 0 = every core
    memory_gib: float  # 0 = no cap
    n_ctx: int
    latency: str

    def resolved_threads(self) -> int:
        return self.threads or (os.cpu_count() or 1)


@dataclass(frozen=True)
class Job:
    """One episode of a study. Models have `model`; baselines have `policy`."""

    scenario: str
    seed: int
    strategy: str
    profile: Profile
    model: str | None = None
    backend: str | None = None
    policy: str | None = None
    base_url: str | None = None  # an OpenAI-compatible server for the openai backend
    run: dict[str, Any] = field(default_factory=dict, hash=False, compare=False)
    env: dict[str, Any] = field(default_factory=dict, hash=False, compare=False)

    @property
    def subject(self) -> str:
        """What flies: `model@backend` or the baseline's name."""
        return self.policy if self.policy else f"{self.model}@{self.backend or 'default'}"

    @property
    def group(self) -> tuple[str, str, str]:
        """Episodes that share one loaded model (and one worker process)."""
        return (self.subject, self.strategy, self.profile.name)

    @property
    def key(self) -> str:
        """Unique within a study and stable across reruns: what resume matches on."""
        return "|".join([self.subject, self.strategy, self.profile.name, self.scenario, str(self.seed)])

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["profile"] = asdict(self.profile)
        d["key"], d["subject"] = self.key, self.subject
        return d


@dataclass
class Study:
    name: str
    path: str
    jobs: list[Job]
    profile: Profile
    description: str = ""
    executor: str = "local"  # where batches run: this machine's processes, or a Ray cluster

    def groups(self) -> dict[tuple[str, str, str], list[Job]]:
        out: dict[tuple[str, str, str], list[Job]] = {}
        for j in self.jobs:
            out.setdefault(j.group, []).append(j)
        return out


def _require(cond: bool, where: str, msg: str) -> None:
    if not cond:
        raise StudyError(f"{where}: {msg}")


def _profile(name: str, table: dict[str, Any], where: str) -> Profile:
    unknown = sorted(set(table) - PROFILE_KEYS)
    _require(not unknown, where, f"unknown key {unknown[0] if unknown else ''!r} in profile {name!r}; allowed: {', '.join(sorted(PROFILE_KEYS))}")
    merged = {**BUILTIN_PROFILES.get(name, BUILTIN_PROFILES["ground"]), **table}
    _require(isinstance(merged["threads"], int) and merged["threads"] >= 0, where, f"profile {name!r}: threads must be an integer >= 0 (0 = all cores)")
    _require(isinstance(merged["memory_gib"], (int, float)) and merged["memory_gib"] >= 0, where, f"profile {name!r}: memory_gib must be a number >= 0 (0 = no cap)")
    _require(isinstance(merged["n_ctx"], int) and merged["n_ctx"] >= 256, where, f"profile {name!r}: n_ctx must be an integer >= 256")
    from agent.loop import parse_latency

    try:
        parse_latency(merged["latency"])
    except ValueError as exc:
        raise StudyError(f"{where}: profile {name!r}: {exc}") from None
    return Profile(name, int(merged["threads"]), float(merged["memory_gib"]), int(merged["n_ctx"]), str(merged["latency"]))


def build(data: dict[str, Any], where: str = "<study>") -> Study:
    """Validate a parsed study and expand it into jobs."""
    import sim
    from agent.policies import POLICIES
    from agent.strategies import StrategyError, parse

    unknown = sorted(set(data) - TOP_KEYS)
    _require(not unknown, where, f"unknown key {unknown[0] if unknown else ''!r}; allowed: {', '.join(sorted(TOP_KEYS))}")
    profiles = {n: _profile(n, {}, where) for n in BUILTIN_PROFILES}
    for n, table in data.get("profiles", {}).items():
        _require(isinstance(table, dict), where, f"profiles.{n} must be a table")
        profiles[n] = _profile(n, table, where)
    pname = data.get("profile", "ground")
    _require(pname in profiles, where, f"profile {pname!r} is not defined; choose from {', '.join(profiles)} or add [profiles.{pname}]")
    profile = profiles[pname]

    scenarios = data.get("scenarios")
    _require(isinstance(scenarios, list) and scenarios, where, "scenarios must be a non-empty list, e.g. [\"pe1_e3_i3\"]")
    for s in scenarios:
        _require(s in sim.SCENARIOS, where, f"unknown scenario {s!r}; valid: {', '.join(sim.SCENARIOS)}")
    seeds = data.get("seeds", 1)
    if isinstance(seeds, int) and not isinstance(seeds, bool):
        _require(seeds >= 1, where, "seeds must be >= 1 (a count) or a list of integers")
        seeds = list(range(seeds))
    _require(isinstance(seeds, list) and seeds and all(isinstance(s, int) for s in seeds), where, "seeds must be a count or a list of integers")

    strategies = data.get("strategies", ["augmented+fewshot"])
    _require(isinstance(strategies, list) and strategies, where, "strategies must be a non-empty list")
    for s in strategies:
        try:
            parse(s)
        except StrategyError as exc:
            raise StudyError(f"{where}: {exc}") from None
    run = data.get("run", {})
    _require(isinstance(run, dict) and not (set(run) - RUN_KEYS), where, f"[run] allows only {', '.join(sorted(RUN_KEYS))}")
    env = data.get("env", {})
    _require(isinstance(env, dict), where, "[env] must be a table of simulator options")

    models = []
    for m in data.get("models", []):
        if isinstance(m, str):
            models.append((m, None, None))
        else:
            _require(isinstance(m, dict) and "name" in m and set(m) <= {"name", "backend", "base_url"}, where,
                     "each model is a name or { name = ..., backend = ..., base_url = ... }")
            _require(m.get("base_url") is None or m.get("backend") == "openai", where,
                     f"model {m['name']!r}: base_url needs backend = \"openai\" (an OpenAI-compatible server)")
            models.append((m["name"], m.get("backend"), m.get("base_url")))
    baselines = data.get("baselines", [])
    for b in baselines:
        _require(b in POLICIES, where, f"unknown baseline {b!r}; choose from {', '.join(POLICIES)}")
    _require(models or baselines, where, "give at least one model or baseline")
    executor = data.get("executor", "local")
    _require(executor in EXECUTORS, where, f"executor {executor!r}: choose from {', '.join(EXECUTORS)}")

    jobs = []
    for model, backend, base_url in models:
        for strat in strategies:
            for sc in scenarios:
                for seed in seeds:
                    jobs.append(Job(sc, seed, parse(strat).name, profile, model=model, backend=backend,
                                    base_url=base_url, run=run, env=env))
    for b in baselines:
        for sc in scenarios:
            for seed in seeds:
                jobs.append(Job(sc, seed, "-", profile, policy=b, run=run, env=env))
    return Study(str(data.get("name", Path(where).stem)), where, jobs, profile, str(data.get("description", "")),
                 executor)


def read(path: str | Path) -> dict[str, Any]:
    """The parsed TOML of a study file; a missing or malformed file is a StudyError naming it."""
    p = Path(path)
    if not p.is_file():
        raise StudyError(f"{p}: no such study file; see studies/ for examples")
    try:
        return tomllib.loads(p.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise StudyError(f"{p}: not valid TOML ({exc})") from None


def load(path: str | Path) -> Study:
    """Read and validate a study TOML file."""
    return build(read(path), str(path))
