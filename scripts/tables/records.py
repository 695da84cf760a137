"""What every README table reads: the committed records of a results folder, grouped into cells,
and the few ways a figure is printed (a mean with its interval, a latency, a difference).

A table module builds its rows from these and nothing else, so a figure in the README is one
function of `results/<folder>/results.jsonl` and the figure's format is decided once.
"""
from __future__ import annotations

import json
import math
import statistics
import sys
import tomllib
from collections import defaultdict
from collections.abc import Callable, Iterable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from comparison.reading.stats import compare, mean_interval  # noqa: E402

RESULTS = ROOT / "results"


def records(folder: str | Path) -> list[dict]:
    """Every record of results/<folder> (or of a path), in file order."""
    path = Path(folder) if Path(folder).is_absolute() else RESULTS / folder
    return [json.loads(line) for line in (path / "results.jsonl").read_text().splitlines() if line.strip()]


def subject(r: dict) -> str:
    """The model or baseline a record flew."""
    return r["job"]["model"] or r["job"]["policy"]


def memory_gib(r: dict) -> float:
    return float(r["job"]["profile"]["memory_gib"] or 0)


def cells(recs: Iterable[dict], key: Callable[[dict], object] = subject) -> dict[object, list[dict]]:
    """Records grouped by `key` (default: the model or baseline), in first-seen order."""
    out: dict[object, list[dict]] = defaultdict(list)
    for r in recs:
        out[key(r)].append(r)
    return dict(out)


def ok(rs: Iterable[dict]) -> list[dict]:
    """The results of the records that flew."""
    return [r["result"] for r in rs if r["status"] == "ok"]


def by_scenario(rs: Iterable[dict], field: str = "closest_approach",
                scenarios: Iterable[str] | None = None) -> dict[str, list[float]]:
    """{scenario: [field of each flown episode]}, in `scenarios`' order where given."""
    by: dict[str, list[float]] = defaultdict(list)
    for x in ok(rs):
        by[x["scenario"]].append(x[field] if field in x else x["metrics"][field])
    order = list(scenarios) if scenarios is not None else list(by)
    return {s: by[s] for s in order if by.get(s)}


def interval(values: list[float] | dict[str, list[float]], digits: int = 1) -> str:
    """The mean, with its bootstrap 95% interval where the seeds differ at the digits shown ("5.0"
    when they do not)."""
    m, lo, hi = mean_interval(values)
    if math.isnan(lo) or f"{lo:.{digits}f}" == f"{hi:.{digits}f}":
        return f"{m:.{digits}f}"
    return f"{m:.{digits}f} ({lo:.{digits}f}-{hi:.{digits}f})"


def ms(seconds: float) -> str:
    """A latency in milliseconds, with the digits its size needs."""
    v = seconds * 1000
    return f"{v:.0f} ms" if v >= 10 else f"{v:.1f} ms" if v >= 0.1 else f"{v:.2f} ms"


def median(xs: Iterable[float]) -> float:
    return statistics.median(list(xs))


def difference(a: dict[str, list[float]], b: dict[str, list[float]], unit: str = "m") -> str:
    """a - b over the strata both have: the difference, its bootstrap interval and permutation p."""
    common = [s for s in a if s in b]
    d = compare({s: a[s] for s in common}, {s: b[s] for s in common})
    p = "p < 0.001" if d.p_value < 0.001 else f"p = {d.p_value:.2g}"
    return f"{d.difference:+.1f} {unit} ({d.low:+.1f} to {d.high:+.1f}, {p})"


def registry() -> dict[str, dict]:
    """models.toml's entries."""
    return tomllib.loads((ROOT / "models.toml").read_text())["models"]


def study(name: str) -> dict:
    """studies/<name>.toml, parsed."""
    return tomllib.loads((ROOT / "studies" / f"{name}.toml").read_text())


def rows(table: str) -> list[str]:
    """The lines of a made table that the README must hold verbatim: table rows and bullets."""
    return [ln for ln in table.splitlines() if ln.startswith(("| ", "- "))]
