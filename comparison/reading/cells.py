"""Cells of a study: one (model or baseline, strategy, reply mode, profile) over its scenarios.

The report's tables, its findings and `agent compare --top` all name, order and rank cells the
same way; the functions here read the rows `report.aggregate` makes.
"""
from __future__ import annotations

import math
from collections import defaultdict
from typing import Any

import numpy as np

Tables = dict[str, list[dict[str, Any]]]  # scenario -> rows, as report.aggregate returns them


def name(subject: str) -> str:
    """`smollm2-135m@default` -> `smollm2-135m` (the backend is named only when it was chosen)."""
    return subject.removesuffix("@default")


def fmt(v: Any, key: str) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if key == "ci":
        return "-" if any(math.isnan(x) for x in v) else f"{v[0]:.1f}-{v[1]:.1f}"
    if key == "captured":
        k, n, lo, hi = v
        return f"{k}/{n} ({lo:.0%}-{hi:.0%})"
    if key == "failure_rate":
        return f"{v:.1%}"
    if key == "params":
        return f"{v / 1e6:.0f}M" if isinstance(v, (int, float)) and v else "-"
    if isinstance(v, float):
        return f"{v:.1f}" if abs(v) >= 10 or key in ("p50", "p95", "charged", "charged_p50", "peak_mb", "size_mb") else f"{v:.2f}"
    return str(v)


def avg_ci(avg: float, ci: tuple[float, float]) -> str:
    """`65.9 (60.1-71.8)`; with one seed a scenario there is no interval: `65.9 (1 seed)`."""
    if any(math.isnan(x) for x in ci):
        return f"{avg:.1f} (1 seed)"
    return f"{avg:.1f} ({ci[0]:.1f}-{ci[1]:.1f})"


def job_mode(job: dict[str, Any]) -> str:
    """A model's reply mode (records made before modes were an axis have it in `run`); baselines: -."""
    if job.get("policy"):
        return "-"
    return job.get("mode") or (job.get("run") or {}).get("mode", "constrained")


Cell = tuple[str, str, str, str]  # (subject, strategy, mode, profile)


def cells_of(tables: Tables) -> dict[Cell, dict[str, dict[str, Any]]]:
    """(subject, strategy, mode, profile) -> {scenario: row}, for the rows that flew."""
    cells: dict[Cell, dict[str, dict[str, Any]]] = defaultdict(dict)
    for scenario, rows in tables.items():
        for row in rows:
            if row["status"] == "ok":
                cells[(row["subject"], row["strategy"], row["mode"], row["profile"])][scenario] = row
    return dict(cells)


def several_profiles(tables: Tables) -> bool:
    return len({row["profile"] for rows in tables.values() for row in rows}) > 1


def several_modes(tables: Tables) -> bool:
    return len({row["mode"] for rows in tables.values() for row in rows if row["mode"] != "-"}) > 1


def overall(cell: dict[str, dict[str, Any]]) -> float:
    return float(np.mean([row["avg"] for row in cell.values()]))


def label(key: Cell, show_profile: bool = False, show_mode: bool = False) -> str:
    subject, strategy, mode, profile = key
    text = name(subject) if strategy == "-" else f"{name(subject)} {strategy}"
    return text + (f" {mode}" if show_mode and mode != "-" else "") + (f" [{profile}]" if show_profile else "")


def ranked_cells(tables: Tables) -> dict[tuple[str, str], list[Cell]]:
    """Each model's (and profile's) cells, best first: lowest average over the scenarios, cells that
    flew every scenario of the study before the others."""
    cells = cells_of(tables)
    n = len(tables)
    out: dict[tuple[str, str], list[Cell]] = defaultdict(list)
    for key in cells:
        if key[1] != "-":
            out[(key[0], key[3])].append(key)
    return {m: sorted(keys, key=lambda k: (len(cells[k]) < n, overall(cells[k]), k)) for m, keys in out.items()}


def best_cells(tables: Tables) -> dict[tuple[str, str], Cell]:
    """Each model's (and profile's) best cell: the strategy and mode with the lowest average over
    the scenarios, among its cells that flew every scenario the study has (where there are any)."""
    return {m: keys[0] for m, keys in ranked_cells(tables).items()}
