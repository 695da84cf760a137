"""The training subcommands of the `agent` command (registered through an entry point):
`demos` (expert demonstrations and DAgger labels), `record` (a person flies in the terminal) and
`dataset build` (transcripts to chat JSONL)."""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from training.holdout import TRAINING_SEED_BASE
from agent.build import build_operator
from agent.games.base import POLICIES
from agent.latency import Latency
from training.dataset import build
from training.demos import generate
from training.record import record
import backends


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Add this package's subcommands to `agent`; each sets `func(args) -> int`."""

    d = subparsers.add_parser("demos", help="fly expert demonstrations (or DAgger episodes) from randomised starts")
    d.add_argument("--policy", default="mpc", choices=list(POLICIES), help="the expert (default %(default)s)")
    d.add_argument("--episodes", type=int, required=True, help="how many; 128 give about 3,500 examples (27 an episode)")
    d.add_argument("--out", required=True, help="folder: episodes/*.jsonl transcripts, demos.jsonl index (resumable)")
    d.add_argument("--seed", type=int, default=TRAINING_SEED_BASE,
                   help=f"seed of the first episode (>= {TRAINING_SEED_BASE}; lower seeds are evaluation seeds)")
    d.add_argument("--action-format", choices=["apply_throttle", "perform_action"],
                   help="the expert's actions: inertial throttles (default), or the paper's discrete vessel-frame "
                        "keys (the default with a --student that replies with keys)")
    d.add_argument("--student", help="DAgger: a model (models.toml name or GGUF) flies, the expert labels its states")
    d.add_argument("--strategy", help="the student's strategy (default: what its models.toml entry was trained on, else tuned)")
    d.add_argument("--backend", choices=list(backends.BACKENDS), help="the student's engine")
    d.add_argument("--threads", type=int, help="CPU threads for the student")
    d.add_argument("--latency", help="measured | FIXED_MS | none (default: a fixed latency drawn per episode, "
                                     "500-1500 ms; a student's measured latency with --student)")
    d.add_argument("--timeout", type=float, help="episode timeout in mission seconds (default KSPDG's 240)")
    d.add_argument("--quiet", action="store_true")
    d.set_defaults(func=_demos)

    r = subparsers.add_parser("record", help="fly the pursuer yourself from the terminal, recorded as you go")
    r.add_argument("--scenario", default="pe1_e3_i3", help="evader rules and base orbits (default %(default)s)")
    r.add_argument("--out", default="recordings", help="folder for the transcript (default %(default)s)")
    r.add_argument("--seed", type=int, help=f"seed of the start and of E2's draws (>= {TRAINING_SEED_BASE}; default: a new one)")
    r.add_argument("--exact", action="store_true", help="fly the scenario's own orbits (an evaluation case: not training data)")
    r.add_argument("--step", type=float, default=0.5, help="mission seconds between recorded steps (default %(default)s)")
    r.add_argument("--speed", type=float, default=1.0, help="mission seconds per wall second (default %(default)s)")
    r.add_argument("--timeout", type=float, help="episode timeout in mission seconds (default KSPDG's 240)")
    r.set_defaults(func=_record)

    ds = subparsers.add_parser("dataset", help="build chat JSONL fine-tuning data from transcripts")
    dsub = ds.add_subparsers(dest="dataset_command", required=True)
    b = dsub.add_parser("build", help="transcripts (demos, recordings, DAgger) -> train/validation JSONL + manifest")
    b.add_argument("sources", nargs="+", help="transcript files or folders (searched recursively)")
    b.add_argument("--out", required=True, help="folder for train.jsonl, validation.jsonl, manifest.json")
    b.add_argument("--format", dest="format_name", choices=["apply_throttle", "perform_action"],
                   help="reply format: the tuned strategy's throttles or tuned+discrete's keys "
                        "(default: what the recordings hold; keys only -> perform_action)")
    b.add_argument("--validation", type=float, default=0.1, help="fraction of episodes held out (default %(default)s)")
    b.add_argument("--seed", type=int, default=0, help="seed of the episode split")
    b.set_defaults(func=_dataset)


def _demos(args: argparse.Namespace) -> int:
    if args.episodes < 1:
        raise ValueError(f"--episodes {args.episodes}: give at least 1")
    if args.seed < TRAINING_SEED_BASE:
        raise ValueError(f"--seed {args.seed} is an evaluation seed; training episodes use seeds >= {TRAINING_SEED_BASE}")
    latency = args.latency or ("measured" if args.student else None)
    if latency is not None:
        Latency.parse(latency)
    timeout = args.timeout or 240.0
    student = None
    if args.student:
        strategy = args.strategy or _trained_strategy(args.student)
        student = build_operator(model=args.student, backend=args.backend, strategy=strategy, threads=args.threads,
                                 episode_timeout=timeout)
    action_format = args.action_format or (student.strategy.action_name if student is not None else "apply_throttle")
    options: dict[str, Any] = {"discrete": True} if action_format == "perform_action" else {}
    if args.policy != "mpc" and options:
        raise ValueError(f"--action-format perform_action needs the mpc expert, not {args.policy}")
    expert = build_operator(policy=args.policy, policy_options=options, episode_timeout=timeout)
    started = time.perf_counter()

    def progress(row: dict[str, Any]) -> None:
        if not args.quiet:
            done = row["episode"] + 1
            rate = (time.perf_counter() - started) / max(done, 1)
            print(f"episode {done}/{args.episodes} {row['scenario']} seed {row['seed']}: closest approach "
                  f"{row['closest_approach']:.1f} m in {row['mission_time']:.0f} s, {row['decisions']} decisions "
                  f"({rate:.1f} s an episode)", flush=True)

    summary = generate(args.out, args.episodes, expert=expert, student=student, first_seed=args.seed,
                       latency=latency, episode_timeout=args.timeout, on_episode=progress)
    print(json.dumps(summary), file=sys.stderr if args.quiet else sys.stdout)
    print(f"transcripts in {Path(args.out) / 'episodes'}; next: agent dataset build {args.out} --out DATA")
    return 0


def _trained_strategy(model: str) -> str:
    """A student's strategy: the one its models.toml entry was tuned for, else `tuned`."""

    entry = backends.load_registry().get(model)
    return (getattr(entry, "strategy", None) if entry else None) or "tuned"


def _dataset(args: argparse.Namespace) -> int:
    m = build(args.sources, args.out, format_name=args.format_name, validation=args.validation, seed=args.seed)
    print(f"{m['strategy']} / {m['action_format']}: {m['examples']['train']} training and "
          f"{m['examples']['validation']} validation examples from {m['episodes']['train']} + "
          f"{m['episodes']['validation']} episodes -> {args.out}")
    return 0


def _record(args: argparse.Namespace) -> int:
    seed = args.seed if args.seed is not None else TRAINING_SEED_BASE + time.time_ns() // 1000 % 10**9
    if seed < TRAINING_SEED_BASE and not args.exact:
        raise ValueError(f"--seed {seed} is an evaluation seed; recordings use seeds >= {TRAINING_SEED_BASE}")
    if not sys.stdin.isatty():
        raise ValueError("agent record reads keys from a terminal; run it in one (stdin is not a terminal)")
    out = Path(args.out) / f"recording_{args.scenario}_{seed}{'_exact' if args.exact else ''}.jsonl"
    if out.exists():
        raise ValueError(f"{out} exists; give another --seed or --out")
    print(f"recording to {out}")
    result = record(args.scenario, out, seed=seed, exact=args.exact, step=args.step, speed=args.speed,
                    timeout=args.timeout)
    print(f"closest approach {result.closest_approach:.1f} m at t {result.closest_approach_time:.0f} s, "
          f"{result.decisions} steps recorded in {out}")
    return 0
