"""The record a benchmark writes beside its printed table: the rows its `format_table` formats,
and when and where they were measured, so a README table is `format_table(record["rows"])`.

    rec = Recorder("decision", {"n": 12})   # the load average and the date, before measuring
    rows = run(...)
    rec.save(path, rows)                       # results/bench/decision.json by default

A record is one indented JSON object, written atomically (a temporary file beside it, then a
rename), so `git diff results/bench/` shows what moved:

    {"suite": "decision", "command": "python -m benchmarks.decision_bench --n 12",
     "date": "2026-12-21T17:47:03+00:00", "finished": "...", "wall_s": 1234.5,
     "load_average": {"before": [1.6, 1.7, 1.5], "after": [2.1, 1.9, 1.7]},
     "commit": "5f3b78c1a2b3", "args": {"n": 12},
     "environment": {"host": ..., "cpu": ..., "cores": 2, "commit": ..., "packages": {...}, ...},
     "rows": [...]}

`environment` is agent.environment.describe(), what every comparison record stores: the commit
there ends in "+dirty" when tracked code outside results/ and runs/ has uncommitted changes.
"""
from __future__ import annotations

import json
import os
import shlex
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
BENCH_DIR = ROOT / "results" / "bench"


def default_path(suite: str) -> Path:
    """Where `make bench` keeps a suite's record: results/bench/<suite>.json."""
    return BENCH_DIR / f"{suite}.json"


def add_argument(parser: Any, suite: str) -> None:
    """The bench's `--record PATH` option ("" writes none)."""
    default = default_path(suite)
    shown = default.relative_to(ROOT) if default.is_relative_to(ROOT) else default
    parser.add_argument("--record", default=str(default), metavar="PATH",
                        help=f"write the rows and where they were measured as JSON (default: {shown}; '' for none)")


def _utc_now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def _load() -> list[float]:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:  # no load average on this platform
        return []


def _plain(value: Any) -> Any:
    """numpy scalars and arrays, paths and sets as JSON has them."""
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, (set, frozenset)):
        return sorted(value)
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def write(path: str | os.PathLike, record: dict[str, Any]) -> Path:
    """Write `record` to `path` as indented JSON, atomically (a reader sees the old file or the new)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(record, indent=2, ensure_ascii=False, default=_plain) + "\n"
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes it 0600; a record is meant to be read (and committed)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def read(path: str | os.PathLike) -> dict[str, Any]:
    return json.loads(Path(path).read_text(encoding="utf-8"))


class Recorder:
    """Notes the date and the load average when made (before measuring); `save` adds the rows,
    the load after, the commit and the host, and writes the record."""

    def __init__(self, suite: str, args: dict[str, Any], argv: list[str] | None = None) -> None:
        self.suite, self.args = suite, dict(args)
        argv = sys.argv[1:] if argv is None else argv
        self.command = shlex.join(["python", "-m", f"benchmarks.{suite}_bench", *argv])
        self.date, self.load_before, self._t0 = _utc_now(), _load(), time.perf_counter()

    def record(self, rows: list[dict[str, Any]], **extra: Any) -> dict[str, Any]:
        """The record of `rows` (and any `extra` fields the bench keeps), measured since this was made."""
        from agent.environment import describe

        load_after, finished, wall = _load(), _utc_now(), time.perf_counter() - self._t0
        env = describe()
        return {"suite": self.suite, "command": self.command, "date": self.date, "finished": finished,
                "wall_s": round(wall, 1), "load_average": {"before": self.load_before, "after": load_after},
                "commit": env.get("commit"), "args": self.args, **extra, "environment": env, "rows": rows}

    def save(self, path: str | os.PathLike | None, rows: list[dict[str, Any]], say: Any = print,
             **extra: Any) -> Path | None:
        """Write the record to `path` (None or "": none) and say where; the path written, or None."""
        if not path:
            return None
        out = write(path, self.record(rows, **extra))
        shown = out.resolve().relative_to(ROOT) if out.resolve().is_relative_to(ROOT) else out
        say(f"record: {shown}")
        return out
