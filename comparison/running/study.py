"""Study files: models x strategies x scenarios x seeds under a named compute profile.

A study expands into `Job`s, one per episode, each with a stable `key`, so a rerun can skip what
its results file already holds and a report can group rows without guessing.

    name = "onboard"
    models = ["smollm2-135m", { name = "gpt-4o-mini", backend = "openai" },
              { name = "qwen2.5-coder-1.5b", profile = "onboard_4gib" },   # a model's own profile
              { name = "smollm2-135m-mpc-discrete", strategies = ["tuned+discrete"] },  # its own strategies
              { name = "qwen2.5-coder-0.5b", seeds = 3 },                  # fewer seeds for a slow model
              { name = "smollm2-135m", backend = "openai", base_url = "http://127.0.0.1:8080/v1" }]
    strategies = ["augmented+fewshot"]
    modes = ["constrained", "text", "free"]   # reply modes (default: [run] mode, else constrained)
    skip = [{ model = "smollm2-135m", mode = "free" }]   # cells not worth flying (any fields, lists allowed)
    baselines = ["naive", "predictive", "lambert"]
    scenarios = ["pe1_e1_i3", "pe1_e3_i3"]
    seeds = 5                      # or a list: [0, 1, 2]
    profile = "onboard"            # built in: onboard, ground; or define [profiles.NAME]
    executor = "local"             # or "ray" (agent compare --executor overrides it)
    [env]                          # simulator options, e.g. episode_timeout = 240
    [run]                          # interval, burn, action_duration, mode, on_failure, max_tokens
    [calibration]                  # latency = "calibrated": where cost models are kept, which workload
    dir = "../results/calibration" # relative to this file (default: <results folder>/calibration)
"""
from __future__ import annotations

import os
import tomllib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any
from agent import games
from agent.build import MODES
from agent.calibration import WORKLOADS
from agent.games.base import POLICIES
from agent.loop import MAX_STEP
from agent.latency import Latency
from comparison.running import executors
from comparison.running.profile import Profile, StudyError  # noqa: F401 (re-exported: the study file's types)
from agent.strategies import StrategyError, parse
from backends import BackendError
import backends
import sim

BUILTIN_PROFILES: dict[str, dict[str, Any]] = {
    # 1 thread and 2 GiB: the class of flight computer the paper's future work worries about.
    "onboard": {"threads": 1, "memory_gib": 2.0, "n_ctx": 2048, "latency": "measured"},
    # A ground station: every core, no memory cap.
    "ground": {"threads": 0, "memory_gib": 0.0, "n_ctx": 4096, "latency": "measured"},
}
PROFILE_KEYS = {"threads", "memory_gib", "n_ctx", "latency"}
RUN_KEYS = {"interval", "burn", "action_duration", "mode", "on_failure", "max_tokens", "temperature", "text_chars"}
TOP_KEYS = {"name", "description", "models", "strategies", "modes", "baselines", "scenarios", "seeds", "profile",
            "profiles", "env", "run", "calibration", "skip", "executor"}
SKIP_KEYS = {"model", "strategy", "mode", "scenario", "profile"}
CALIBRATION_KEYS = {"dir", "workload"}
MAX_THREADS = 1024
MIN_MEMORY_GIB = 0.25  # Python, numpy and the simulator alone map about 0.5 GiB
MAX_N_CTX = 1 << 20
MAX_SEEDS = 100_000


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
    mode: str = "constrained"  # reply mode of a model: constrained, text or free
    base_url: str | None = None  # an OpenAI-compatible server for the openai backend
    # the key that server is sent, and over http to another host: the user's flags, never the study file's
    api_key_env: str | None = field(default=None, compare=False)
    allow_insecure: bool = field(default=False, compare=False)
    run: dict[str, Any] = field(default_factory=dict, hash=False, compare=False)
    env: dict[str, Any] = field(default_factory=dict, hash=False, compare=False)
    # "": the cell as the study names it. `agent compare --force` over records flown with other
    # settings gives the changed cell a variant (a digest of its settings), so it flies beside the old.
    variant: str = ""

    @property
    def subject(self) -> str:
        """What flies: `model@backend` or the baseline's name."""
        return self.policy if self.policy else f"{self.model}@{self.backend or 'default'}"

    @property
    def game(self) -> str:
        """The KSPDG game of the scenario (pe1, lbg1, sb1): an operator flies one game."""

        return sim.game_of(self.scenario)

    @property
    def group(self) -> tuple[str, str, str, str]:
        """Episodes that share one loaded model (and one worker process)."""
        strategy = self.strategy if self.mode == "constrained" else f"{self.strategy}/{self.mode}"
        return (self.subject, f"{strategy}~{self.variant}" if self.variant else strategy, self.profile.name, self.game)

    @property
    def key(self) -> str:
        """Unique within a study and stable across reruns: what resume matches on. The default
        mode is left out, so results made before modes were an axis keep their keys (and the game,
        which the scenario names). What else changes a result ([run], [env], the profile's values,
        the model file) is not in the key but checked against the record on resume
        (`runner.changes`), so old records keep their keys."""
        return "|".join([*self.group[:3], self.scenario, str(self.seed)])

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
    calibration_dir: str | None = None  # None: <results folder>/calibration
    calibration_workload: str = "standard"
    executor: str = "local"  # where batches run: this machine's processes, or a Ray cluster

    @property
    def calibrated(self) -> bool:
        """Whether any job's profile charges calibrated latency."""
        return any(j.profile.latency == "calibrated" for j in self.jobs)

    def groups(self) -> dict[tuple[str, str, str, str], list[Job]]:
        out: dict[tuple[str, str, str, str], list[Job]] = {}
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
    # absurd resources: no flight computer or node has them, and each would fail every episode
    _require(merged["threads"] <= MAX_THREADS, where, f"profile {name!r}: threads {merged['threads']} is more than "
                                                      f"{MAX_THREADS}; give the cores one batch runs on (0 = all)")
    _require(not 0 < merged["memory_gib"] < MIN_MEMORY_GIB, where,
             f"profile {name!r}: memory_gib {merged['memory_gib']:g} is below {MIN_MEMORY_GIB:g} GiB, less than a "
             "worker process maps before any model (0 = no cap)")
    _require(merged["n_ctx"] <= MAX_N_CTX, where, f"profile {name!r}: n_ctx {merged['n_ctx']} is more than {MAX_N_CTX:,}")

    try:
        latency = Latency.parse(merged["latency"]).value
    except ValueError as exc:
        raise StudyError(f"{where}: profile {name!r}: {exc}") from None
    latency = merged["latency"] if isinstance(latency, float) else latency
    return Profile(name, int(merged["threads"]), float(merged["memory_gib"]), int(merged["n_ctx"]), str(latency))


def _seeds(value: Any, where: str, what: str) -> list[int]:
    """A seed count (0..N-1) or an explicit list."""
    if isinstance(value, int) and not isinstance(value, bool):
        _require(value >= 1, where, f"{what} must be >= 1 (a count) or a list of integers")
        _require(value <= MAX_SEEDS, where, f"{what} {value:,} is more than {MAX_SEEDS:,} episodes a cell")
        return list(range(value))
    _require(isinstance(value, list) and value and all(isinstance(s, int) and not isinstance(s, bool) for s in value),
             where, f"{what} must be a count or a list of integers")
    return list(value)


def _check_run(run: dict[str, Any], where: str) -> None:
    """[run]'s values, checked before anything flies (a worker would fail every episode on them)."""

    def number(key: str, ok: Any, what: str) -> None:
        v = run.get(key)
        if v is not None:
            _require(isinstance(v, (int, float)) and not isinstance(v, bool) and ok(v), where, f"[run] {key} = {v!r}: {what}")

    number("interval", lambda v: 0 < v < float("inf"), "must be a positive number of seconds")
    number("burn", lambda v: 0 < v < float("inf"), "must be a positive number of seconds (leave it out for no limit)")
    number("action_duration", lambda v: 0 < v <= MAX_STEP, f"must be seconds in (0, {MAX_STEP:g}]")
    number("temperature", lambda v: v >= 0, "must be >= 0")
    for key in ("max_tokens", "text_chars"):
        number(key, lambda v: isinstance(v, int) and v >= 1, "must be an integer >= 1")
    _require(run.get("on_failure", "coast") in ("coast", "hold"), where,
             f"[run] on_failure = {run.get('on_failure')!r}: choose coast or hold")
    _require(run.get("mode", "constrained") in MODES, where, f"[run] mode = {run.get('mode')!r}: choose from {', '.join(MODES)}")


def _check_model(name: Any, backend: str | None, base_url: str | None, where: str) -> None:
    """A model the registry knows (on a backend it runs on), or a path or id with its backend named."""

    _require(isinstance(name, str) and name, where, f"model {name!r}: give a models.toml name, a GGUF path or an id")
    try:
        backends.engine_for(name, backend, base_url=base_url)
    except BackendError as exc:
        raise StudyError(f"{where}: model {name!r}: {exc}") from None


def build(data: dict[str, Any], where: str = "<study>") -> Study:
    """Validate a parsed study and expand it into jobs."""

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
        known = sim.games.scenarios()  # every registered game's (a user's too)
        _require(s in known, where, f"unknown scenario {s!r}; valid: {', '.join(known)}")
    seeds = _seeds(data.get("seeds", 1), where, "seeds")

    run_mode = data.get("run", {}).get("mode", "constrained") if isinstance(data.get("run"), dict) else "constrained"
    modes = data.get("modes", [run_mode])
    _require(isinstance(modes, list) and modes and all(m in MODES for m in modes), where,
             f"modes must be a non-empty list of {', '.join(MODES)}")
    skip = data.get("skip", [])
    _require(isinstance(skip, list) and all(isinstance(x, dict) and x and set(x) <= SKIP_KEYS for x in skip), where,
             f"skip must be a list of tables matching on {', '.join(sorted(SKIP_KEYS))}, "
             'e.g. skip = [{ model = "smollm2-135m", mode = "free" }]')
    strategies = data.get("strategies", ["augmented+fewshot"])
    _require(isinstance(strategies, list) and strategies, where, "strategies must be a non-empty list")

    for s in strategies:
        try:
            strat = parse(s)
            for game in sorted({sim.game_of(sc) for sc in scenarios}) if data.get("models") else ():
                games.check_strategy(strat, game)  # e.g. cot is the pe1 paper's
        except StrategyError as exc:
            raise StudyError(f"{where}: {exc}") from None
    run = data.get("run", {})
    _require(isinstance(run, dict) and not (set(run) - RUN_KEYS), where, f"[run] allows only {', '.join(sorted(RUN_KEYS))}")
    _check_run(run, where)
    env = data.get("env", {})
    _require(isinstance(env, dict), where, "[env] must be a table of simulator options")
    for sc in scenarios:  # each game takes its own options: build the env once, as a worker will
        try:
            sim.make(sc, **env)
        except (TypeError, ValueError) as exc:
            raise StudyError(f"{where}: [env] for {sc}: {exc}") from None
    calibration = data.get("calibration", {})
    _require(isinstance(calibration, dict) and not (set(calibration) - CALIBRATION_KEYS), where,
             f"[calibration] allows only {', '.join(sorted(CALIBRATION_KEYS))}")

    workload = calibration.get("workload", "standard")
    _require(workload in WORKLOADS, where, f"[calibration] workload {workload!r} is unknown; choose from {', '.join(WORKLOADS)}")
    cal_dir = calibration.get("dir")
    if cal_dir is not None:
        _require(isinstance(cal_dir, str) and cal_dir, where, "[calibration] dir must be a folder path")
        base = Path(where).parent if Path(where).suffix == ".toml" else Path.cwd()
        cal_dir = str((base / Path(cal_dir).expanduser()).resolve())

    models = []
    for m in data.get("models", []):
        if isinstance(m, str):
            models.append((m, None, profile, strategies, None, seeds))
        else:
            _require(isinstance(m, dict) and "name" in m and set(m) <= {"name", "backend", "profile", "strategies", "base_url",
                                                                        "seeds"},
                     where, "each model is a name or { name = ..., backend = ..., profile = ..., strategies = [...], "
                            "base_url = ..., seeds = ... }")
            _require(m.get("base_url") is None or m.get("backend") == "openai", where,
                     f"model {m['name']!r}: base_url needs backend = \"openai\" (an OpenAI-compatible server)")
            _require(m.get("backend") is None or m.get("backend") in backends.BACKENDS, where,
                     f"model {m['name']!r}: unknown backend {m.get('backend')!r}; choose from {', '.join(backends.BACKENDS)}")
            mp = m.get("profile", pname)
            _require(mp in profiles, where, f"model {m['name']!r}: profile {mp!r} is not defined; add [profiles.{mp}]")
            # a model's own strategies (a tuned model flies the prompt it was trained on)
            own = m.get("strategies", strategies)
            _require(isinstance(own, list) and own and all(isinstance(x, str) for x in own), where,
                     f"model {m['name']!r}: strategies must be a non-empty list, e.g. [\"tuned\"]")
            for x in own:
                try:
                    parse(x)
                except StrategyError as exc:
                    raise StudyError(f"{where}: model {m['name']!r}: {exc}") from None
            own_seeds = _seeds(m["seeds"], where, f"model {m['name']!r}: seeds") if "seeds" in m else seeds
            models.append((m["name"], m.get("backend"), profiles[mp], own, m.get("base_url"), own_seeds))
    for name, backend, _, _, base_url, _ in models:
        _check_model(name, backend, base_url, where)
    baselines = data.get("baselines", [])
    for b in baselines:
        _require(b in POLICIES, where, f"unknown baseline {b!r}; choose from {', '.join(POLICIES)}")
    _require(models or baselines, where, "give at least one model or baseline")
    executor = data.get("executor", "local")
    _require(executor in executors.EXECUTORS, where, f"executor {executor!r}: choose from {', '.join(executors.EXECUTORS)}")

    jobs = []
    def skipped(**fields: str) -> bool:
        return any(all(fields[k] in (v if isinstance(v, list) else [v]) for k, v in rule.items()) for rule in skip)

    for model, backend, model_profile, model_strategies, base_url, model_seeds in models:
        for strat in model_strategies:
            name = parse(strat).name
            for mode in modes:
                for sc in scenarios:
                    if skipped(model=model, strategy=name, mode=mode, scenario=sc, profile=model_profile.name):
                        continue
                    for seed in model_seeds:
                        jobs.append(Job(sc, seed, name, model_profile, model=model, backend=backend, mode=mode,
                                        base_url=base_url, run=run, env=env))
    for b in baselines:
        for sc in scenarios:
            for seed in seeds:
                jobs.append(Job(sc, seed, "-", profile, policy=b, run=run, env=env))
    return Study(str(data.get("name", Path(where).stem)), where, jobs, profile, str(data.get("description", "")),
                 calibration_dir=cal_dir, calibration_workload=workload, executor=executor)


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
