"""The committed paper study (results/paper) read and aggregated as its report does, for the tests
that check the README's and the study file's claims against the records."""
from __future__ import annotations

from pathlib import Path

from comparison.reading.cells import cells_of, name
from comparison.reading.report import aggregate
from comparison.running.store import ResultStore

ROOT = Path(__file__).resolve().parents[1]


def paper_cells() -> dict[tuple[str, str, str], dict[str, dict]]:
    """(model, strategy, mode) -> {scenario: row}; the baselines (strategy "-") are left out."""
    records = list(ResultStore(ROOT / "results/paper/results.jsonl").records().values())
    return {(name(subject), strategy, mode): cell
            for (subject, strategy, mode, _), cell in cells_of(aggregate(records)).items() if strategy != "-"}


def screened(cells: dict[tuple[str, str, str], dict[str, dict]]) -> dict[tuple[str, str, str], dict[str, dict]]:
    """The cells flown to every scenario at the screen's 3 seeds: the ones a model's closest is
    chosen from."""
    scenarios = max(len(cell) for cell in cells.values())
    return {k: v for k, v in cells.items()
            if len(v) == scenarios and min(len(row["values"]) for row in v.values()) >= 3}
