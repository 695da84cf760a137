"""`agent compare`: run a study (resuming what is done) and write its report, or only the report.

Plugged into the `agent` command by entry point (`llm_spacecraft_operator.commands`: `compare`), as
`training`'s subcommands are: `add_parser` adds it, `USER_ERRORS` are the one-line errors it raises.
"""
from __future__ import annotations

import argparse
from typing import Any

from agent.environment import dirty_tree_error
from comparison.reading.cells import ranked_cells
from comparison.reading.report import aggregate, write_report
from comparison.running import calibration
from comparison.running import executors
from comparison.running.executor import max_workers
from comparison.running.limits import usable_cores
from comparison.running.runner import errors, run_study
from comparison.running.store import ResultStore
from comparison.running.study import StudyError, build, read
from pathlib import Path
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
import dataclasses
import sys

USER_ERRORS = (StudyError,)


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Add `compare` to `agent`; it sets `func(args) -> int`."""
    p = subparsers.add_parser("compare", help="run a study (models x strategies x scenarios x seeds) and report")
    add_arguments(p)
    p.set_defaults(func=run)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The compare subcommand's flags."""
    p.add_argument("study", nargs="?", help="study TOML file, e.g. studies/onboard.toml")
    p.add_argument("--out", help="results folder (default runs/<study name>); rerunning resumes there")
    p.add_argument("--report", metavar="DIR", help="only regenerate report.md, results.csv and plots from DIR")
    p.add_argument("--workers", type=int, help="parallel worker processes (default: cores / profile threads)")
    p.add_argument("--batch-size", type=int, default=5, help="episodes per worker process (one model load)")
    p.add_argument("--models", help="comma-separated: replace the study's models")
    p.add_argument("--strategies", help="comma-separated: replace the study's strategies")
    p.add_argument("--modes", help="comma-separated: replace the study's reply modes (constrained, text, free)")
    p.add_argument("--scenarios", help="comma-separated: replace the study's scenarios")
    p.add_argument("--seeds", type=int, help="replace the study's seeds by range(N)")
    p.add_argument("--top", type=int, metavar="N",
                   help="only each model's N best cells (strategy and mode, by average CA in --out's results so far) "
                        "and the baselines: with --seeds, a second stage that adds seeds where they separate rows")
    p.add_argument("--baselines", help="comma-separated: replace the study's baselines ('' for none)")
    p.add_argument("--profile", help="replace the study's compute profile (onboard, ground, ...)")
    p.add_argument("--calibrate-only", action="store_true",
                   help="latency = \"calibrated\": measure the missing cost models (on a quiet machine) and stop")
    p.add_argument("--metric", default="closest_approach", choices=["closest_approach", "closest_approach_continuous"],
                   help="the report's CA: KSPDG's sampled figure (default) or the continuous minimum")
    p.add_argument("--executor", choices=tuple(executors.EXECUTORS),
                   help="where batches run: this machine's processes (default) or a Ray cluster; overrides the study's")
    p.add_argument("--force", action="store_true",
                   help="resume into --out although the study changed since its records: the changed cells fly "
                        "beside the old ones, under keys of their own")
    p.add_argument("--allow-dirty", action="store_true",
                   help="write a results folder inside the repository from uncommitted code (scratch work; its "
                        "records say +dirty)")
    p.add_argument("--address", help="the Ray cluster to use, as `ray start --head` prints it (e.g. 10.0.0.1:6379, "
                                     "or auto); implies --executor ray; without it Ray starts a private local cluster")
    p.add_argument("--api-key-env", metavar="VAR", help="send the key in this environment variable to the study's "
                                                         "base_url servers (without it they get none)")
    p.add_argument("--allow-insecure", action="store_true",
                   help="allow sending that key over plain http to a host other than this machine")


def make_executor(kind: str, *, address: str | None, workers: int | None) -> Any:
    """The executor a study runs on (`comparison.running.executors`); Ray is imported only when asked
    for (it is an optional extra)."""
    return executors.make(kind, address=address, workers=workers)


def _chosen_models(in_file: list[Any], names: list[str]) -> list[Any]:
    """--models NAMES over a study file: a model the file configures keeps its table (its own
    strategies, seeds, profile: a tuned model must not fly the study's untuned prompt), in the
    file's order; other names fly as plain entries."""
    name = lambda m: m if isinstance(m, str) else m.get("name") if isinstance(m, dict) else None
    kept = [m for m in in_file if name(m) in names]
    return kept + [n for n in names if n not in {name(m) for m in kept}]


def _study(args: argparse.Namespace) -> Any:
    data: dict[str, Any] = {}
    where = "<flags>"
    if args.study:
        data = read(args.study)
        where = str(args.study)
    for flag, key in (("models", "models"), ("strategies", "strategies"), ("modes", "modes"), ("scenarios", "scenarios"),
                      ("baselines", "baselines")):
        value = getattr(args, flag)
        if value is not None:
            data[key] = [v.strip() for v in value.split(",") if v.strip()]
    if args.models is not None and args.study:
        data["models"] = _chosen_models(read(args.study).get("models", []), data["models"])
    if args.seeds is not None:
        data["seeds"] = args.seeds
    if args.profile:
        data["profile"] = args.profile
    if not data:
        raise StudyError("give a study file (e.g. studies/onboard.toml) or --models/--scenarios flags, or --report DIR")
    study = build(data, where)
    if getattr(args, "api_key_env", None) or getattr(args, "allow_insecure", False):  # the user's consent, not the file's

        study.jobs = [dataclasses.replace(j, api_key_env=args.api_key_env, allow_insecure=args.allow_insecure)
                      if j.base_url else j for j in study.jobs]
    return study


def _top_cells(study: Any, out: Any, n: int) -> Any:
    """The study cut to each model's `n` best cells in the results so far, and its baselines."""

    if n < 1:
        raise StudyError(f"--top {n}: give at least 1")
    records = list(ResultStore(out / "results.jsonl").records().values())
    if not records:
        raise StudyError(f"--top needs results to rank: {out}/results.jsonl is empty; run the study first")
    keep = {cell for cells in ranked_cells(aggregate(records)).values() for cell in cells[:n]}
    study.jobs = [j for j in study.jobs if j.policy or (j.subject, j.strategy, j.mode, j.profile.name) in keep]
    return study


def run(args: argparse.Namespace) -> int:
    """Run (or resume) the study, then write the report."""



    for flag, value in (("--workers", args.workers), ("--batch-size", args.batch_size)):
        if value is not None and value < 1:
            raise StudyError(f"{flag} {value}: must be at least 1")
    if args.report:
        path = write_report(args.report, metric=args.metric)
        print(f"report: {path}")
        return 0
    study = _study(args)
    out = Path(args.out or f"runs/{study.name}")

    why = None if args.allow_dirty else dirty_tree_error(out)
    if why:
        raise StudyError(why)
    if args.top is not None:
        study = _top_cells(study, out, args.top)
    if args.calibrate_only:
        if not study.calibrated:
            print(f"{study.name}: profile {study.profile.name!r} does not use latency 'calibrated'; nothing to calibrate")
            return 0
        costs = calibration.prepare(study, out, on_start=lambda name: print(f"calibrating {name} ...", flush=True))
        for name, why in costs.errors.items():
            print(f"{name}: {why}")
        print(f"cost models in {costs.dir}")
        return 0
    kind = args.executor or ("ray" if args.address else study.executor)
    if args.address and kind != "ray":
        raise StudyError(f"--address {args.address} is for the Ray executor; drop --executor local or the address")

    if kind == "local":  # a batch pinned to more cores than this machine has would not run as its profile says
        cores = len(usable_cores())
        for profile in {j.profile for j in study.jobs}:
            if profile.threads > cores:
                raise StudyError(f"{study.path}: profile {profile.name!r} asks {profile.threads} threads a batch; this machine has "
                                 f"{cores} usable cores: give fewer threads (0 = all), or --executor ray on bigger nodes")
    executor = make_executor(kind, address=args.address, workers=args.workers)

    if kind == "local" and args.workers and args.workers > max_workers(study.profile):
        print(f"note: --workers {args.workers} is more than this machine's cores allow at "
              f"{study.profile.resolved_threads()} thread(s) each; running {max_workers(study.profile)}")

    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  TextColumn("ETA"), TimeRemainingColumn(), TextColumn("{task.fields[last]}")) as progress:
        task = progress.add_task(study.name, total=len(study.jobs), last="")

        def on_progress(done: int, total: int, record: dict[str, Any] | None) -> None:
            last = ""
            if record:
                res = record.get("result") or {}
                ca = res.get("closest_approach")
                score = (res.get("metrics") or {}).get("weighted_score")
                last = f"{record['key']}: {record['status']}"
                if ca is not None and ca == ca:  # pe1; the other games have no closest_approach (NaN)
                    last += f", CA {ca:.1f} m"
                elif score is not None:
                    last += f", score {score:,.1f}"
            progress.update(task, completed=done, total=total, last=last)

        try:
            store = run_study(study, out, workers=args.workers, batch_size=args.batch_size, on_progress=on_progress,
                              executor=executor, force=args.force)
        except KeyboardInterrupt as exc:  # Ctrl-C or SIGTERM: the workers stopped, the records are whole

            progress.stop()
            print(exc if str(exc).startswith("interrupted") else "interrupted: the records written so far are kept; "
                  "run the same command again to resume", file=sys.stderr)
            return 130
    path = write_report(out, title=study.name, metric=args.metric)
    print(f"results: {out / 'results.jsonl'}\nreport: {path}")

    failed = errors(study, store)
    if failed:
        print(f"{failed} of {len(study.jobs)} episodes ended in error (the error column of {out / 'results.csv'} "
              "says why); a rerun retries them", file=sys.stderr)
        return 1
    return 0
