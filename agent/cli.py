"""The `agent` command: run, replay, models, and the subcommands of the packages above agent/
(`compare` from `comparison`, `training`'s, `serve` from `kspserver`), plugged in by entry point.

Every mistake a user can make (unknown scenario, strategy, model or backend, an extra not
installed, a model not fetched) ends in one line naming the fix and exit status 2, never a
traceback; the run's transcript keeps whatever was decided before a failure or Ctrl-C.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from importlib import metadata
from pathlib import Path
from typing import Any

from agent.build import (BASE_MODEL, DEFAULT_INTERVAL, DEFAULT_MODEL, DEFAULT_MODES, DEFAULT_SCENARIO, DEFAULT_STRATEGY,
                         DEFAULT_TEXT_CHARS, MODEL_INTERVALS, MODEL_MODES, MODES, build_operator, default_interval)
from agent.games.base import POLICIES
from agent import games
from agent import transcript as tr
from agent.calibration import for_backend
from agent.transcript import AppendError, append_line, repair
from agent.fewshot import FewShotConfigError
from agent.live import console, results_table, status_line
from agent.loop import DEFAULT_ACTION_DURATION
from agent.latency import Latency
from agent.loop import run_episode
from agent.plots import plot_run, steps_array
from agent.strategies import StrategyError
from backends import BackendError
from backends.secrets import redact
from backends.secrets import secrets
import backends
import sim
from rich.console import Console
from rich.live import Live
from rich.table import Table

COMMANDS_GROUP = "llm_spacecraft_operator.commands"  # entry points adding subcommands (packages above agent/)


class UsageError(Exception):
    """A mistake on the command line or in a file the user gave; printed as one line."""


def _user_errors() -> tuple[type[BaseException], ...]:
    """The exception types that mean "the user asked for something wrong": one line, exit 2.

    Each is raised only where a user's input (flags, study and models files, model files,
    servers) is checked; every other exception is a defect of ours and keeps its traceback.
    """
    plugged = tuple(err for plugin in _plugins() for err in getattr(plugin, "USER_ERRORS", ()))
    return (UsageError, StrategyError, FewShotConfigError, BackendError, *plugged)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="agent", description="Fly KSPDG's games with a language model, offline.")
    sub = p.add_subparsers(dest="command")

    run = sub.add_parser("run", help="fly episodes with a model or a baseline policy")
    run.add_argument("--backend", choices=list(backends.BACKENDS), help="engine (default: the model entry's first)")
    run.add_argument("--model", help=f"models.toml name, GGUF path or API model id (default {DEFAULT_MODEL} "
                                      f"on pe1, {BASE_MODEL} on the other games or with another --strategy)")
    run.add_argument("--policy", choices=list(POLICIES), help="fly a baseline or the mpc expert instead of a model")
    run.add_argument("--scenario", default=DEFAULT_SCENARIO,
                     help="pe1_e{1..4}_i{1..4}, lbg1_lg{0,1,2}_i{1,2} or sb1_e1_i{1..5} (default %(default)s)")
    run.add_argument("--strategy", help=f"parts joined with +: baseline, augmented, compact, fewshot, cot, finetuned, "
                                        f"reasoning, tuned (default: the one a tuned model was trained for, else "
                                        f"{DEFAULT_STRATEGY})")
    run.add_argument("--mode", choices=list(MODES), default=None,
                     help="constrained: the grammar writes the call only; text: a line of free text, then the call "
                          "(still valid); free: free text and the tolerant parser (default: "
                          + ", ".join(f"{m} with {s}" for s, m in DEFAULT_MODES.items())
                          + "".join(f", {m} for {who} with {s} on {g}" for (g, who, s), m in MODEL_MODES.items())
                          + ", else constrained)")
    run.add_argument("--text-chars", type=int, default=DEFAULT_TEXT_CHARS,
                     help="--mode text: longest line of text before the call (default %(default)s)")
    run.add_argument("--episodes", type=int, default=1, help="episodes to fly (default %(default)s)")
    run.add_argument("--seed", type=int, default=0, help="seed of the first episode; episode i uses seed+i")
    run.add_argument("--latency", default="measured",
                     help="measured | calibrated | FIXED_MS | none: mission time charged per decision")
    run.add_argument("--cost-model", metavar="FILE",
                     help="cost model JSON for --latency calibrated (default: the user cache, calibrated once if missing); "
                          "with another --latency it only predicts, and the results say how well")
    run.add_argument("--interval", type=float, help=f"seconds between decisions (default {MODEL_INTERVALS[DEFAULT_MODEL]:g} "
                     f"for {DEFAULT_MODEL}, else {DEFAULT_INTERVAL:g})")
    run.add_argument("--burn", type=float, default=None, help="longest a command fires, seconds (default: until the next)")
    run.add_argument("--action-duration", type=float, default=None,
                     help="seconds each KSPDG step holds a command (burn_vec[3]); KSPDG samples its closest approach "
                          "at every step end (default 0.4, the paper's agent)")
    run.add_argument("--on-failure", choices=["coast", "hold"], default="coast",
                     help="after a failed reply: coast, or hold the last command (default %(default)s)")
    run.add_argument("--threads", type=int, help="CPU threads for a local model (not applicable to a remote one)")
    run.add_argument("--n-ctx", type=int, help="context length (for a remote model: the prompt budget)")
    run.add_argument("--max-tokens", type=int, help="reply token cap")
    run.add_argument("--temperature", type=float, default=0.0, help="sampling temperature (default %(default)s: greedy)")
    run.add_argument("--base-url", help="OpenAI-compatible server, e.g. http://127.0.0.1:8080/v1 (sent no API key "
                     "unless --api-key-env names one)")
    run.add_argument("--api-key-env", metavar="VAR", help="send the key in this environment variable to --base-url")
    run.add_argument("--allow-insecure", action="store_true",
                     help="allow sending that key over plain http to a host other than this machine")
    run.add_argument("--sha256", help="the sha256 a model given as a path must have (default: the one recorded on "
                     "its first use)")
    run.add_argument("--out", help="folder for transcripts, results and plots (default runs/<time>)")
    run.add_argument("--timeout", type=float, help="episode timeout in mission seconds (default KSPDG's 240)")
    run.add_argument("--quiet", action="store_true", help="no live line")

    rep = sub.add_parser("replay", help="print and plot a finished run from its transcript")
    rep.add_argument("transcript")
    rep.add_argument("--out", help="folder for the plots (default: next to the transcript)")

    models = sub.add_parser("models", help="list, fetch and verify the models in models.toml")
    msub = models.add_subparsers(dest="models_command")
    msub.add_parser("list", help="name, backend, installed, size, verified")
    f = msub.add_parser("fetch", help="install and assemble a model (idempotent)")
    f.add_argument("name")
    v = msub.add_parser("verify", help="check installed models against their sha256")
    v.add_argument("names", nargs="*")

    for plugin in _plugins():
        plugin.add_parser(sub)
    return p


def _plugins() -> list[Any]:
    """Subcommand modules of packages layered above `agent` (e.g. `training`), found by entry point.

    Each module has `add_parser(subparsers)`, whose parsers set `func(args) -> int`, and may name
    its user-error types in `USER_ERRORS` (one line, exit status 2); agent never imports those
    packages itself, so the dependency stays one way. Loaded once per process.
    """
    global _PLUGINS
    if _PLUGINS is None:
        _PLUGINS = [ep.load() for ep in sorted(metadata.entry_points(group=COMMANDS_GROUP), key=lambda e: e.name)]
    return _PLUGINS


_PLUGINS: list[Any] | None = None


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `agent` console script."""
    args = _parser().parse_args(argv)
    if args.command is None:
        args = _parser().parse_args(["run", *(argv or [])])
    try:
        if args.command == "run":
            return _run(args)
        if args.command == "replay":
            return _replay(args)
        if args.command == "models":
            return _models(args)
        if hasattr(args, "func"):
            return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted: transcripts and finished results are kept", file=sys.stderr)
        return 130
    except _user_errors() as exc:  # one line for the user's mistakes; tracebacks only for our bugs

        print(f"error: {redact(str(exc))}", file=sys.stderr)
        return 2
    return 0


def _checked(what: str, fn: Any, *args: Any, **kwargs: Any) -> Any:
    """Call a validator on user input, turning its ValueError into a one-line UsageError."""
    try:
        return fn(*args, **kwargs)
    except ValueError as exc:
        raise UsageError(f"{what}: {exc}") from None


def _bound(flag: str, value: float | None, least: float, *, strict: bool = False) -> None:
    """A numeric flag at least `least` (or above it, `strict`); None means "not given"."""
    if value is not None and (value < least or (strict and value == least)):
        raise UsageError(f"{flag} {value:g}: must be {'greater than' if strict else 'at least'} {least:g}")


def _out_folder(path: Path) -> Path:
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"--out {path}: cannot create the folder ({exc.strerror}); give a writable folder") from None
    return path


def _run(args: argparse.Namespace) -> int:
    if args.episodes < 1:
        raise UsageError(f"--episodes {args.episodes}: give at least 1")
    if args.policy and args.model:
        raise UsageError("give --policy or --model, not both")
    latency = _checked("--latency", Latency.parse, args.latency)
    for flag, value in (("--interval", args.interval), ("--burn", args.burn), ("--timeout", args.timeout),
                        ("--action-duration", args.action_duration)):
        _bound(flag, value, 0, strict=True)
    interval_given = args.interval
    for flag, value, least in (("--temperature", args.temperature, 0), ("--threads", args.threads, 1),
                               ("--n-ctx", args.n_ctx, 256), ("--max-tokens", args.max_tokens, 1)):
        _bound(flag, value, least)
    env_options = {"episode_timeout": args.timeout} if args.timeout else {}
    env = _checked("--scenario", sim.make, args.scenario, **env_options)
    operator = build_operator(policy=args.policy, model=args.model, backend=args.backend, strategy=args.strategy,
                              mode=args.mode, threads=args.threads, n_ctx=args.n_ctx, max_tokens=args.max_tokens,
                              temperature=args.temperature, base_url=args.base_url,
                              episode_timeout=args.timeout or 240.0, scenario=args.scenario,
                              text_chars=args.text_chars, api_key_env=args.api_key_env,
                              allow_insecure=args.allow_insecure, sha256=args.sha256)
    out = _out_folder(Path(args.out or f"runs/{time.strftime('%Y%m%d-%H%M%S')}"))
    repair(out / "results.jsonl")  # a line cut by a killed run: the next one must not glue onto it
    con = console()
    for option in getattr(getattr(operator, "backend", None), "not_applicable", ()):
        con.print(f"note: --{option.replace('_', '-')} does not apply to a remote model (it runs on the server's "
                  "compute); ignored", style="yellow")
    cost_model = None
    if args.policy and latency.without_model() != latency:
        con.print("a baseline asks no model: under --latency calibrated its decisions cost no mission time")
        latency = latency.without_model()
    elif latency.mode == "calibrated" or args.cost_model:
        def announce(path: Path) -> None:
            con.print(f"[yellow]no cost model yet for {operator.backend.model_name} with "
                      f"{operator.backend.threads} thread(s) on this machine: calibrating once (a few minutes; "
                      f"keep the machine quiet), saved to {path}[/]", soft_wrap=True)

        cost_model = _checked("--cost-model", for_backend, operator.backend, path=args.cost_model, on_calibrate=announce)
        con.print(f"cost model: {cost_model.describe()}", soft_wrap=True)
    results = []
    if interval_given is None:
        args.interval = default_interval(None if args.policy else getattr(operator.backend, "model_name", None))

    duration = DEFAULT_ACTION_DURATION if args.action_duration is None else args.action_duration
    for i in range(args.episodes):
        seed = args.seed + i
        folder = _fresh_folder(out / f"{args.scenario}_seed{seed}")
        transcript = folder / "transcript.jsonl"
        con.print(f"[bold]{operator.name}[/] on {args.scenario}, seed {seed}, latency {latency.value} -> {folder}")
        if args.quiet:
            result = run_episode(env, operator, seed=seed, interval=args.interval, burn=args.burn,
                                 latency=latency, on_failure=args.on_failure, transcript=transcript,
                                 scenario=args.scenario, cost_model=cost_model, action_duration=duration)
        else:
            with Live(console=con, refresh_per_second=8, transient=False) as live:
                result = run_episode(env, operator, seed=seed, interval=args.interval, burn=args.burn,
                                     latency=latency, on_failure=args.on_failure, transcript=transcript,
                                     scenario=args.scenario, on_update=lambda u: live.update(status_line(u)),
                                     cost_model=cost_model, action_duration=duration)
        (folder / "result.json").write_text(json.dumps(tr.plain(result.to_dict(), secrets()), indent=2))
        try:
            append_line(out / "results.jsonl", tr.to_json_line(result.to_dict()))  # whole, or not at all
        except AppendError as exc:
            raise UsageError(f"{exc}; the transcript {transcript} is kept") from None
        plot_run(steps_array(tr.read(transcript)), folder, title=f"{operator.name} - {args.scenario} seed {seed}",
                 target=games.for_scenario(args.scenario).target)
        results.append(result)
        if result.latency_fit:
            con.print("cost model vs measured latency: " + _fit_line(result.latency_fit))
    con.print(results_table(results, title=f"{operator.name} on {args.scenario}"))
    con.print(f"results, transcripts and plots in {out}")
    return 0


def _fit_line(fit: dict[str, Any]) -> str:
    parts = []
    for clock, label in (("wall", "wall"), ("thread_cpu", "thread CPU")):
        e = fit.get(clock) or {}
        if e.get("n"):
            parts.append(f"{label}: median error {e['median_abs_error_ms']:.0f} ms ({e['median_rel_error']:.0%}), "
                         f"worst {e['worst_abs_error_ms']:.0f} ms ({e['worst_rel_error']:.0%})")
    return "; ".join(parts) or "no model decisions"


def _fresh_folder(base: Path) -> Path:
    """`base`, or `base-2`, `base-3`... if an earlier run's files are there: never overwrite them."""
    folder, n = base, 1
    while folder.exists() and any(folder.iterdir()):
        n += 1
        folder = base.with_name(f"{base.name}-{n}")
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def _replay(args: argparse.Namespace) -> int:
    path = Path(args.transcript)
    if not path.is_file():
        raise UsageError(f"no transcript at {path}; give the transcript.jsonl that `agent run` wrote")
    records = _checked(str(path), lambda: list(tr.read(path)))
    con = Console()
    header = next((r for r in records if r.get("type") == "header"), {})
    con.print(f"[bold]{header.get('operator', {}).get('strategy', header.get('operator', ''))}[/] "
              f"on {header.get('scenario', '?')} seed {header.get('seed')}")
    table = Table(title="decisions")
    for col in ("#", "t [s]", "source", "action", "error", "latency [ms]", "tokens in/cached/out"):
        table.add_column(col)
    for r in records:
        if r.get("type") != "decision":
            continue
        action = json.dumps(r.get("action")) if r.get("action") else "-"
        table.add_row(str(r["index"]), f"{r['t']:.1f}", r["source"], action[:60], (r.get("error") or "")[:40],
                      f"{r['latency_s'] * 1000:.0f}", f"{r['prompt_tokens']}/{r['cached_tokens']}/{r['completion_tokens']}")
    con.print(table)
    result = next((r for r in records if r.get("type") == "result"), None)
    if result:
        if games.for_scenario(header.get("scenario")).name == "pe1":
            con.print({k: result.get(k) for k in ("closest_approach", "closest_approach_time", "closest_approach_speed",
                                                  "closest_approach_continuous", "pursuer_fuel_usage", "weighted_score",
                                                  "decisions", "failures")})
        else:
            con.print({**result.get("metrics", {}), "decisions": result["decisions"], "failures": result["failures"]})
    else:
        con.print("[yellow]no result record: the run was cut short; decisions above are all it made[/]")
    paths = plot_run(steps_array(records), args.out or path.parent, title=f"replay of {path.name}",
                     target=games.for_scenario(header.get("scenario")).target)
    con.print("plots: " + ", ".join(str(p) for p in paths))
    return 0


def _models(args: argparse.Namespace) -> int:
    con = Console()
    if args.models_command in (None, "list"):
        table = Table(title="models.toml")
        for col in ("name", "backend", "installed", "size", "verified"):
            table.add_column(col)
        for row in backends.list_models():
            size = row.get("size")
            table.add_row(row["name"], ", ".join(row["backends"]) if isinstance(row["backends"], (list, tuple)) else str(row["backends"]),
                          "yes" if row.get("installed") else "no",
                          f"{size / 1e6:.0f} MB" if isinstance(size, (int, float)) and size else "-",
                          {True: "yes", False: "NO", None: "-"}.get(row.get("verified"), str(row.get("verified"))))
        con.print(table)
        return 0
    if args.models_command == "fetch":
        row = backends.fetch_model(args.name)
        what = "fetched and verified" if row.get("fetched") else "already installed, verified"
        con.print(f"{row['name']}: {what}: {row.get('path')}", soft_wrap=True)
        return 0
    if args.models_command == "verify":
        rows = backends.verify_models(args.names or None)
        for row in rows:
            status = "ok" if row["ok"] else f"FAILED: {row.get('error')}"
            detail = row.get("note") or row.get("path") or ""
            con.print(f"{row['name']}: {status}" + (f" ({detail})" if detail and row["ok"] else ""), soft_wrap=True)
        return 0 if all(r["ok"] for r in rows) else 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
