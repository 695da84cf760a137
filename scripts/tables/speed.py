"""The README's two tables on what faster decisions buy (issue 31), from the committed records.

1. Merged against adapter: the tuned SmolLM2 cells of results/finetune (studies/finetune.toml),
   and the difference merged - adapter (bootstrap interval, permutation p, scenarios as strata).
2. Decision interval: the merged default every 5 s (results/finetune's cell), 2 s and 1 s
   (results/interval-2s, results/interval-1s), and each difference against 5 s.
Closest approach as KSPDG samples it, metres.
"""
from __future__ import annotations

import statistics
from collections.abc import Callable

from .records import by_scenario, cells, compare, interval, ok, records

SCENARIOS = ("pe1_e1_i3", "pe1_e2_i3", "pe1_e3_i3", "pe1_e4_i3")
MERGED = "smollm2-135m-q4_0-mpc-dagger-merged"
ADAPTER = "smollm2-135m-q4_0-mpc-dagger"
HEAD = ("| operator | seeds | E1 | E2 | E3 | E4 | avg (95% CI) | captured | decisions / episode | charged p50 | failed replies |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|")


def cell(folder: str, model: str) -> list[dict]:
    """One model's records in results/<folder>, in seed order (the bootstrap's draws follow the
    order of the values, so every table takes a cell's episodes in the same order)."""
    return sorted(cells(records(folder)).get(model, []), key=lambda r: r["job"]["seed"])


def row(label: str, rs: list[dict]) -> str:
    ca = by_scenario(rs, scenarios=SCENARIOS)
    per = " | ".join(f"{min(ca[s]):.1f} / {statistics.mean(ca[s]):.1f}" for s in SCENARIOS)
    res = ok(rs)
    charged = statistics.median(x["charged_latency_p50"] for x in res) * 1000
    decisions = statistics.mean(x["decisions"] for x in res)
    failed = sum(x["failures"] for x in res)
    return (f"| {label} | {len(ca[SCENARIOS[0]])} | {per} | {interval(ca)} | "
            f"{sum(x['captured'] for x in res)}/{len(res)} | {decisions:.0f} | {charged:.0f} ms | "
            f"{failed:,} / {sum(x['decisions'] for x in res):,} |")


def _difference(a: list[dict], b: list[dict]) -> str:
    d = compare(by_scenario(a, scenarios=SCENARIOS), by_scenario(b, scenarios=SCENARIOS))
    return f"{d.difference:+.1f} m ({d.low:+.1f} to {d.high:+.1f}, p = {d.p_value:.2g})"


QWEN_MERGED = "qwen2.5-coder-0.5b-q4_0-mpc-discrete-merged"
QWEN_ADAPTER = "qwen2.5-coder-0.5b-q4_0-mpc-discrete"


def merged_table() -> str:
    """Each tuned model as its adapter and merged, and merged - adapter (SmolLM2, then Qwen)."""
    pairs = [("SmolLM2", ADAPTER, MERGED), ("Qwen", QWEN_ADAPTER, QWEN_MERGED)]
    lines, diffs = [HEAD], [""]
    for name, adapter, merged in pairs:
        a, m = cell("finetune", adapter), cell("finetune", merged)
        if not (a and m):
            continue
        lines += [row(f"`{adapter}` (adapter)", a), row(f"`{merged}` (merged)", m)]
        diffs.append(f"- {name}, merged - adapter: {_difference(m, a)}")
    return "\n".join(lines + diffs)


def interval_table() -> str:
    flights = [("every 5 s", cell("finetune", MERGED)), ("every 2 s", cell("interval-2s", MERGED)),
               ("every 1 s", cell("interval-1s", MERGED))]
    lines = [HEAD.replace("| operator |", "| merged default, decisions |")]
    lines += [row(label, c) for label, c in flights]
    lines.append("")
    lines += [f"- {label.capitalize()} - every 5 s: {_difference(c, flights[0][1])}" for label, c in flights[1:]]
    return "\n".join(lines)


TABLES: dict[str, Callable[[], str]] = {"merged-against-adapter": merged_table, "decision-interval": interval_table}
