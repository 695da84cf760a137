"""The README's tables of "The paper's ablations on open models" (studies/paper.toml), from the records.

1. `paper`: every model cell of results/paper (one model, strategy and reply mode over the PE1
   scenarios), then a line with the baselines. The figures are the ones results/paper/report.md
   prints in its "Strategies and reply modes, per model" section, from the same code:
   `comparison.reading.report.aggregate` makes each scenario's row (seeds in order) and
   `comparison.reading.findings.cell_summary` sums a cell over its scenarios.
   - seeds: episodes a scenario; a cell that did not fly every scenario of the study says which it
     flew ("1 (E1 only)").
   - best: the cell's closest episode; avg: the mean of the scenarios' means with its bootstrap 95%
     interval (`records.interval`, none with one seed a scenario). **Bold**: each model's closest
     cell, `comparison.reading.cells.best_cells` (the lowest average among the cells that flew
     every scenario), the cell report.md bolds.
   - failed replies: replies without a valid action / model decisions (the few-shot example
     decisions are not asked); charged / decision: mission time charged per model decision (mean
     over the scenarios), seconds; decisions / episode: every decision, the few-shot ones too
     (mean over the scenarios); new prompt and completion tokens per model decision.
   Rows: the study's models in its order, their strategies alphabetically, modes free, text,
   constrained. Models are named as the records name them (`smollm2-135m`).
2. `paper-sign-bug`: the cells flown with the minus-sign bug (results/paper-sign-bug, restored from
   commit 41e8e60; all 188 records flown from clean commits) at 3 seeds in every scenario, beside
   the same cell with the fix (results/paper, the same seeds): the average of each, and fix - bug
   (`records.difference`: bootstrap interval, permutation p, scenarios as strata). **Bold**: the
   fix's value where the cell is its model's closest cell with the fix (as in table 1). Rows:
   strategies in the study's order, then models in its order, then modes. Models by their display
   name: the models.toml description's text before its quantisation, less "-Instruct" and " base"
   ("SmolLM2-135M-Instruct Q4_1 (...)" -> "SmolLM2-135M", "Gemma 3 270M base Q4_K_M" -> "Gemma 3
   270M"). How many calls had a negative component is counted from the episodes' transcripts,
   which results/ does not keep, so it is not a column here.

The baselines line: each baseline's average over the scenarios, closest first, with the seeds they
flew. Every figure is computed; the fixed text is the headers and the rules above.

Closest approach as KSPDG samples it, metres.
"""
from __future__ import annotations

from collections.abc import Callable

from .records import difference, interval, records, registry, study  # first: puts the repository on sys.path

from comparison.reading.cells import Cell, best_cells, cells_of, name  # noqa: E402
from comparison.reading.findings import cell_summary  # noqa: E402
from comparison.reading.report import aggregate  # noqa: E402

FIXED, BUGGY = "paper", "paper-sign-bug"
MODES = ("free", "text", "constrained")

HEAD = ("| model | strategy | mode | seeds | best [m] | avg [m] (95% CI) | failed replies | charged / decision | "
        "decisions / episode | new prompt tok / dec | completion tok / dec |\n|---|---|---|---|---|---|---|---|---|---|---|")
SIGN_HEAD = ("| model | strategy | mode | with the bug (`results/paper-sign-bug/`) | with the fix (`results/paper/`) | "
             "fix minus bug (95% CI, p) |\n|---|---|---|---|---|---|")


def _cells(folder: str) -> dict[Cell, dict[str, dict]]:
    """(subject, strategy, mode, profile) -> {scenario: the report's row}, scenarios in the study's order."""
    tables = aggregate(records(folder))
    order = study("paper")["scenarios"]
    return {k: {s: c[s] for s in order if s in c} for k, c in cells_of({s: tables[s] for s in order if s in tables}).items()}


def _values(cell: dict[str, dict]) -> dict[str, list[float]]:
    """{scenario: closest approach of each seed, in seed order}."""
    return {s: row["values"] for s, row in cell.items()}


def _closest(folder: str) -> set[Cell]:
    """Each model's closest cell (the report's best cell)."""
    tables = aggregate(records(folder))
    return set(best_cells({s: rows for s, rows in tables.items() if s.startswith("pe1")}).values())


def _models() -> list[str]:
    return [m if isinstance(m, str) else m["name"] for m in study("paper")["models"]]


def _order(key: Cell) -> tuple:
    subject, strategy, mode, _ = key
    return (_models().index(name(subject)), strategy, MODES.index(mode))


def _seeds(cell: dict[str, dict]) -> str:
    counts = sorted({row["episodes"] for row in cell.values()})
    text = str(counts[0]) if len(counts) == 1 else f"{counts[0]}-{counts[-1]}"
    scenarios = study("paper")["scenarios"]
    if len(cell) < len(scenarios):
        text += f" ({', '.join(s.split('_')[1].upper() for s in cell)} only)"
    return text


def _row(key: Cell, cell: dict[str, dict], bold: bool) -> str:
    m = cell_summary(cell)
    rows = list(cell.values())
    avg = interval(_values(cell))
    failed = f"{sum(r['failed'] for r in rows)} / {sum(r['asked'] for r in rows)}"
    decisions = sum(r["decisions"] for r in rows) / len(rows)
    return (f"| {name(key[0])} | {key[1]} | {key[2]} | {_seeds(cell)} | {m['best']:.1f} | "
            f"{f'**{avg}**' if bold else avg} | {failed} | {m['charged'] / 1000:.1f} s | {decisions:.0f} | "
            f"{m['prompt_new']:.0f} | {m['completion']:.0f} |")


def paper() -> str:
    """The study's model cells, then the baselines on the same episodes."""
    found = _cells(FIXED)
    closest = _closest(FIXED)
    models = sorted((k for k in found if k[1] != "-"), key=_order)
    lines = [HEAD] + [_row(k, found[k], k in closest) for k in models]
    baselines = sorted((k for k in found if k[1] == "-"), key=lambda k: cell_summary(found[k])["avg"])
    if baselines:
        seeds = sorted({row["episodes"] for k in baselines for row in found[k].values()})
        listed = ", ".join(f"{name(k[0])} {cell_summary(found[k])['avg']:.1f} m" for k in baselines)
        lines += ["", f"Baselines on the same episodes ({'-'.join(map(str, seeds))} seeds): {listed}."]
    return "\n".join(lines)


def display_name(model: str) -> str:
    """A model's name in prose: its models.toml description before the quantisation, less
    "-Instruct" and " base"."""
    entry = registry()[model]
    text = entry["description"].split(f" {entry['quantisation']}")[0]
    return text.replace("-Instruct", "").replace(" base", "")


def sign_bug() -> str:
    """The cells flown at 3 seeds with the bug, against the same cells and seeds with the fix."""
    bug, fix = _cells(BUGGY), _cells(FIXED)
    closest = _closest(FIXED)
    scenarios = study("paper")["scenarios"]
    strategies = study("paper")["strategies"]

    def same(k: Cell) -> bool:
        return (k in fix and len(bug[k]) == len(scenarios) and all(row["episodes"] == 3 for row in bug[k].values())
                and {s: r["seeds"] for s, r in bug[k].items()} == {s: r["seeds"] for s, r in fix[k].items()})

    keys = sorted((k for k in bug if k[1] != "-" and same(k)), key=lambda k: (strategies.index(k[1]), _order(k)))
    lines = [SIGN_HEAD]
    for k in keys:
        after = f"{cell_summary(fix[k])['avg']:.1f} m"
        lines.append(f"| {display_name(name(k[0]))} | {k[1]} | {k[2]} | {cell_summary(bug[k])['avg']:.1f} m | "
                     f"{f'**{after}**' if k in closest else after} | "
                     f"{difference(_values(fix[k]), _values(bug[k]))} |")
    return "\n".join(lines)


TABLES: dict[str, Callable[[], str]] = {"paper": paper, "paper-sign-bug": sign_bug}
