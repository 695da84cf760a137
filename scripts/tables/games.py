"""The README's tables of the models on the other two games (studies/lbg1.toml, studies/sb1.toml):
every local model of the on-board study beside the study's own baselines, per case the mean over
seeds of KSPDG's score with its bootstrap 95% interval, and what makes the score: on
lady-bandit-guard the closest approaches to the Lady and to the Guard (means, metres), on
sun-blocking the pursuer's fuel (mean, kg). Models carry their charged decision latency (median of
the episodes' p50) and failed replies. A cell that did not fly says why.
"""
from __future__ import annotations

import statistics
from collections.abc import Callable

from .baselines import captures, column
from .records import by_scenario, cells, mean_interval, memory_gib, ms, ok, records, study, subject

BASELINES = {"naive": "naive", "predictive": "predictive (the few-shot rules, no model)", "lambert": "Lambert-MPC"}


def _score(values: list[float]) -> str:
    """A score with thousands separators: 34,298 (30,112 to 38,004); one decimal below 1,000."""
    m, lo, hi = mean_interval(values)
    digits = 0 if abs(m) >= 1000 else 1
    if lo != lo or f"{lo:,.{digits}f}" == f"{hi:,.{digits}f}":
        return f"{m:,.{digits}f}"
    return f"{m:,.{digits}f} ({lo:,.{digits}f} to {hi:,.{digits}f})"


def _mean(rs: list[dict], scenario: str, field: str) -> float:
    return statistics.mean(by_scenario(rs, field, [scenario])[scenario])


def _table(name: str, head: str, what: Callable[[list[dict], str], str]) -> str:
    spec = study(name)
    found = cells(records(name), key=lambda r: (subject(r), memory_gib(r)))
    scenarios = spec["scenarios"]
    cols = len(scenarios)
    lines = [head, "|---" * (cols + 4) + "|"]
    for subject_, gib in found:
        rs = found[(subject_, gib)]
        label = BASELINES.get(subject_, f"`{subject_}`")
        res = ok(rs)
        if not res:
            why = (f"does not load under the {gib:g} GiB cap" if rs[0]["status"] == "out_of_memory"
                   else rs[0]["status"].replace("_", " "))
            lines.append(f"| {label} | - | **{why}** |" + " |" * (cols + 1))
            continue
        seeds = min(len(v) for v in by_scenario(rs, "weighted_score").values())
        per = " | ".join(f"{_score(by_scenario(rs, 'weighted_score', [s])[s])}, {what(rs, s)}" for s in scenarios)
        model = subject_ not in BASELINES
        charged = ms(statistics.median(x["charged_latency_p50"] for x in res)) if model else "-"
        failed = f"{sum(x['failures'] for x in res):,} / {sum(x['decisions'] for x in res):,}" if model else "-"
        lines.append(f"| {label} | {seeds} | {per} | {charged} | {failed} |")
    return "\n".join(lines)


def _lbg1(rs: list[dict], s: str) -> str:
    """Lady / Guard closest approach (means), with L / G where the Lady / the Bandit was captured."""
    return (f"{_mean(rs, s, 'closest_lady_bandit_approach'):.0f} / {_mean(rs, s, 'closest_bandit_guard_approach'):.0f}"
            f"{captures(by_scenario(rs, 'is_lady_captured', [s])[s], 'L')}"
            f"{captures(by_scenario(rs, 'is_bandit_captured', [s])[s], 'G')}")


def _head(name: str, first: str) -> str:
    cols = [column(s) for s in study(name)["scenarios"]]
    return f"| operator | seeds | {cols[0]}: {first} | {' | '.join(cols[1:])} | charged p50 | failed replies |"


def lbg1_table() -> str:
    return _table("lbg1", _head("lbg1", "score, Lady / Guard [m]"), _lbg1)


def sb1_table() -> str:
    return _table("sb1", _head("sb1", "reward integral, fuel"), lambda rs, s: f"{_mean(rs, s, 'pursuer_fuel_usage'):.0f} kg")


TABLES: dict[str, Callable[[], str]] = {"lbg1-models": lbg1_table, "sb1-models": sb1_table}
