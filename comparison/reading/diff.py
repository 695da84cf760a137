"""Whether two studies' results are the same episodes: every column of results.csv but the timings.

    python -m comparison.reading.diff results/baselines /tmp/ray-baselines [--rtol 1e-6]

Why: an executor (local, Ray), a machine or a code change must not change what a study measured.
Timings (wall time, decision latency, when it finished), the machine's load and the peak memory of
the process differ on every run and are left out; every other column both files have is compared
row by row, by job key, exactly unless `rtol` allows a relative difference for numbers (a column
only one file has, from an older version of the results, is named once). Exit status 0 when the
same, 1 when not.
"""
from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

MEASURED = ("finished_at", "wall_time", "latency_mean", "latency_p50", "latency_p95", "latency_max",
            "charged_latency_total", "peak_memory_mb", "load_average")


def rows(folder: str | Path) -> dict[str, dict[str, str]]:
    """results.csv of a results folder (as `agent compare` writes it), by job key."""
    with open(Path(folder) / "results.csv", newline="", encoding="utf-8") as f:
        return {r["key"]: r for r in csv.DictReader(f)}


def _same(a: str, b: str, rtol: float) -> bool:
    if a == b:
        return True
    try:
        x, y = float(a), float(b)
    except ValueError:
        return False
    return math.isclose(x, y, rel_tol=rtol, abs_tol=0.0)


def differences(a: str | Path, b: str | Path, *, rtol: float = 0.0, ignore: tuple[str, ...] = MEASURED) -> list[str]:
    """What differs between two results folders, one line each (empty: the same episodes)."""
    ra, rb = rows(a), rows(b)
    out = [f"only in {a}: {k}" for k in ra if k not in rb] + [f"only in {b}: {k}" for k in rb if k not in ra]
    cols = sorted((columns(ra) & columns(rb)) - set(ignore))
    for key in ra.keys() & rb.keys():
        for col in cols:
            if not _same(ra[key][col], rb[key][col], rtol):
                out.append(f"{key}: {col} {ra[key][col]} != {rb[key][col]}")
    return sorted(out)


def columns(table: dict[str, dict[str, str]]) -> set[str]:
    """The columns of a results table (an empty table has none)."""
    return set(next(iter(table.values()), {}))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m comparison.reading.diff", description=__doc__.split("\n\n")[0])
    p.add_argument("a")
    p.add_argument("b")
    p.add_argument("--rtol", type=float, default=0.0, help="relative difference allowed for numbers (default exact)")
    args = p.parse_args(argv)
    found = differences(args.a, args.b, rtol=args.rtol)
    ra, rb = rows(args.a), rows(args.b)
    for folder, only in ((args.a, columns(ra) - columns(rb) - set(MEASURED)), (args.b, columns(rb) - columns(ra) - set(MEASURED))):
        if only:
            print(f"note: columns only in {folder}, not compared: {', '.join(sorted(only))}")
    print("\n".join(found) if found else f"same: {len(ra)} rows, every shared column but {', '.join(MEASURED)}"
          + (f" (numbers within rtol {args.rtol:g})" if args.rtol else ""))
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main())
