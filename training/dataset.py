"""Transcripts (demonstrations, recordings, DAgger episodes) to chat JSONL for fine-tuning.

Each decision becomes one example, `{"messages": [system, user, assistant]}` (the OpenAI chat
fine-tuning format, loadable with `datasets.load_dataset("json", ...)`): the system prompt and the
observation exactly as the `tuned` strategy renders them at inference (this module calls the
strategy's own functions), and the reply exactly as the grammar emits the label
(`ActionFormat.serialise`). The label is the decision's `label` when an expert labelled a student
(DAgger), else the action flown by the expert or the person. Conversions between action forms:

- an inertial throttle for `perform_action`: its body-frame components (forward, right, down) at
  that observation, each axis on in its direction when the component's magnitude is at least
  `DISCRETE_THRESHOLD` (1/3), off otherwise;
- keys (`ft`/`rt`/`dt`) or a body-frame throttle for `apply_throttle`: the body vector in the
  inertial frame, each component clipped to [-1, 1].

Consecutive coasts are collapsed as the paper's team did: in a run of identical coast replies only
the first is kept. Episodes (one transcript each) are split between train and validation, never
rows. Transcripts that start from an exact evaluation case or use an evaluation seed are refused
(`training.holdout`).
"""
from __future__ import annotations

import hashlib
import json
import subprocess
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from agent.games.pe1 import prompts as pe1_prompts
from training.holdout import held_out, training_problem
from agent import transcript as tr
from agent.games.pe1.features import DEFAULT_HORIZON, observe
from agent.strategies import parse
from backends.secrets import redact, secrets
from grammars import DiscreteAction, ThrottleAction
from grammars import DiscreteAction, ThrottleAction, action_format
from sim import frames
from importlib import metadata

DISCRETE_THRESHOLD = 1.0 / 3.0
COLLAPSE_RULE = "in each episode, a run of consecutive identical coast replies keeps only its first"
FORMATS = {"apply_throttle": "tuned", "perform_action": "tuned+discrete"}
_WORDS = (("backward", "none", "forward"), ("left", "none", "right"), ("up", "none", "down"))


class DatasetError(ValueError):
    """An input that cannot become training data; the message names the file and the fix."""


def transcripts(paths: Iterable[str | Path]) -> list[Path]:
    """The transcript files among `paths` (files, or folders searched recursively), sorted."""
    found: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            found += [f for f in sorted(p.rglob("*.jsonl")) if _is_transcript(f)]
        elif p.is_file():
            if not _is_transcript(p):
                raise DatasetError(f"{p} is not a transcript (its first line is not a header record)")
            found.append(p)
        else:
            raise DatasetError(f"{p}: no such file or folder; give transcripts or the folders `agent demos` wrote")
    if not found:
        raise DatasetError(f"no transcripts in {', '.join(map(str, paths))}")
    return sorted(set(found))


def _is_transcript(path: Path) -> bool:
    try:
        with open(path, encoding="utf-8") as f:
            return json.loads(f.readline() or "{}").get("type") == "header"
    except (OSError, json.JSONDecodeError, AttributeError):
        return False


def _body(action: dict[str, Any]) -> np.ndarray | None:
    """Keys as a body-frame throttle vector (forward, right, down), or None for a throttle action."""
    if "ft" not in action:
        return None
    return np.array([float(w.index(action[k]) - 1) for k, w in zip(("ft", "rt", "dt"), _WORDS)])


def convert(action: dict[str, Any], axes: np.ndarray, format_name: str) -> Any:
    """A recorded action (throttle, body throttle or keys) as an action of `format_name`."""

    keys = _body(action)
    if format_name == "perform_action":
        if keys is None:
            t = np.asarray(action["throttle"], dtype=float)
            keys = t if action.get("frame") == "body" else frames.to_body(t, axes)
            keys = np.where(np.abs(keys) >= DISCRETE_THRESHOLD, np.sign(keys), 0.0)
        return DiscreteAction(*(w[int(k) + 1] for k, w in zip(keys, _WORDS)))
    if keys is None and action.get("frame") != "body":
        return ThrottleAction(tuple(float(x) for x in action["throttle"]))
    body = keys if keys is not None else np.asarray(action["throttle"], dtype=float)
    inertial = np.clip(frames.from_body(body, axes), -1.0, 1.0)
    return ThrottleAction(tuple(float(x) for x in inertial))


def episode_examples(path: Path, format_name: str) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The header and the chat examples of one transcript (coasts collapsed)."""

    records = list(tr.read(path))
    header = records[0]
    problem = training_problem(header)
    if problem:
        raise DatasetError(f"{path} cannot be training data: {problem}")
    strategy = parse(FORMATS[format_name])
    fmt = action_format(strategy.action_name)
    system = pe1_prompts.system_prompt(strategy, None)
    coast = fmt.serialise(ThrottleAction((0.0, 0.0, 0.0)) if format_name == "apply_throttle"
                          else DiscreteAction("none", "none", "none"))
    # body-frame conversions at the roll the episode flew (its header says, where the loop records it)
    roll = {} if header.get("roll_deg") is None else {"roll_deg": float(header["roll_deg"])}
    examples: list[dict[str, Any]] = []
    previous = None
    for r in records:
        if r.get("type") != "decision":
            continue
        action = r.get("label") or (r.get("action") if r.get("source") in ("policy", "human") else None)
        if not action:
            if r.get("source") == "model":
                raise DatasetError(f"{path}: decision {r.get('index')} was flown by a model with no expert label; "
                                   "label a student's episodes with `agent demos --student MODEL`")
            continue  # a failed reply, nothing to learn
        features = observe(np.asarray(r["observation"], dtype=float), DEFAULT_HORIZON, **roll)
        reply = fmt.serialise(convert(action, features.body_axes, format_name))
        if reply == coast and previous == coast:
            previous = reply
            continue
        previous = reply
        examples.append({"messages": [{"role": "system", "content": system},
                                      {"role": "user", "content": pe1_prompts.user_message(strategy, features, first=r.get("index") == 1)},
                                      {"role": "assistant", "content": reply}]})
    return header, examples


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _commit() -> dict[str, Any]:
    root = Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}
    return {"commit": head.stdout.strip() or None, "dirty": bool(dirty.stdout.strip()) if dirty.returncode == 0 else None}


def _version() -> str | None:
    try:
        return metadata.version("llm-spacecraft-operator")
    except metadata.PackageNotFoundError:
        return None


def recorded_format(paths: Iterable[Path]) -> str:
    """The reply format the recordings themselves speak: perform_action when every labelled decision
    is keys (a discrete expert, a person at the keyboard), else apply_throttle. Keys convert to
    throttles exactly; throttles to keys only by thresholding, so a mix becomes throttles."""

    keys = throttles = 0
    for path in paths:
        for r in tr.read(path):
            if r.get("type") != "decision":
                continue
            action = r.get("label") or (r.get("action") if r.get("source") in ("policy", "human") else None)
            if isinstance(action, dict):
                keys += "ft" in action
                throttles += "throttle" in action
    return "perform_action" if keys and not throttles else "apply_throttle"


def build(sources: Iterable[str | Path], out: str | Path, *, format_name: str | None = None,
          validation: float = 0.1, seed: int = 0) -> dict[str, Any]:
    """Write `out/train.jsonl`, `out/validation.jsonl` and `out/manifest.json`; returns the manifest.

    `format_name` None: the format the recordings speak (`recorded_format`)."""
    sources = list(sources)
    if format_name is None:
        format_name = recorded_format(transcripts(sources))
    if format_name not in FORMATS:
        raise DatasetError(f"unknown format {format_name!r}; choose from {', '.join(FORMATS)}")
    if not 0.0 <= validation < 1.0:
        raise DatasetError(f"validation fraction {validation} must be in [0, 1)")
    out = Path(out)
    if (out / "train.jsonl").exists():
        raise DatasetError(f"{out} already holds a dataset; choose another --out or delete it first")
    episodes = []
    for path in transcripts(sources):
        header, examples = episode_examples(path, format_name)
        episodes.append((path, header, examples))
    order = np.random.default_rng(seed).permutation(len(episodes))
    n_val = 0 if validation == 0 or len(episodes) < 2 else min(len(episodes) - 1, max(1, round(validation * len(episodes))))
    split = {int(k): ("validation" if j < n_val else "train") for j, k in enumerate(order)}
    out.mkdir(parents=True, exist_ok=True)
    counts = {"train": 0, "validation": 0}
    files = {name: open(out / f"{name}.jsonl", "w", encoding="utf-8") for name in counts}
    rows = []

    keys = secrets()  # the prompts and replies come from transcripts (redacted already); nothing written holds a key
    try:
        for k, (path, header, examples) in enumerate(episodes):
            for ex in examples:
                files[split[k]].write(redact(json.dumps(ex), keys) + "\n")
            counts[split[k]] += len(examples)
            rows.append({"path": str(path), "sha256": _sha256(path), "split": split[k], "examples": len(examples),
                         "kind": header.get("purpose", "demo"), "scenario": header.get("scenario"),
                         "seed": header.get("seed")})
    finally:
        for f in files.values():
            f.close()

    manifest = {
        "strategy": parse(FORMATS[format_name]).name, "action_format": format_name,
        "sources": rows, "inputs": [str(s) for s in sources],
        "episodes": {name: sum(r["split"] == name for r in rows) for name in counts},
        "examples": counts, "validation_fraction": validation, "seed": seed,
        "collapse": COLLAPSE_RULE, "discrete_threshold": DISCRETE_THRESHOLD,
        "code": _commit(), "sim_version": _version(), "held_out": held_out(),
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    (out / "manifest.json").write_text(redact(json.dumps(manifest, indent=2), keys))
    return manifest
