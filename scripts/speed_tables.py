"""The README's two tables on what faster decisions buy (issue 31), from the committed records.

    .venv/bin/python scripts/speed_tables.py          # both tables, as the README has them

1. Merged against adapter: the tuned SmolLM2 cells of results/finetune (studies/finetune.toml),
   and the difference merged - adapter (bootstrap interval, permutation p, scenarios as strata).
2. Decision interval: the merged default every 5 s (results/finetune's cell), 2 s and 1 s
   (results/interval-2s, results/interval-1s), and each difference against 5 s.
Closest approach as KSPDG samples it, metres.
"""
from __future__ import annotations

import json
import statistics
import sys
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from comparison.reading.stats import compare, mean_interval  # noqa: E402

SCENARIOS = ("pe1_e1_i3", "pe1_e2_i3", "pe1_e3_i3", "pe1_e4_i3")
MERGED = "smollm2-135m-q4_0-mpc-dagger-merged"
ADAPTER = "smollm2-135m-q4_0-mpc-dagger"


def cell(folder: str, model: str) -> dict[str, list[dict]]:
    """{scenario: results} of one model's ok records in results/<folder>."""
    out: dict[str, list[dict]] = defaultdict(list)
    for line in (ROOT / "results" / folder / "results.jsonl").read_text().splitlines():
        r = json.loads(line)
        if r["status"] == "ok" and r["job"]["model"] == model:
            out[r["result"]["scenario"]].append(r["result"])
    return out


def _ca(c: dict[str, list[dict]]) -> dict[str, list[float]]:
    return {s: [x["closest_approach"] for x in c[s]] for s in SCENARIOS if c.get(s)}


def row(label: str, c: dict[str, list[dict]]) -> str:
    ca = _ca(c)
    per = " | ".join(f"{min(ca[s]):.1f} / {statistics.mean(ca[s]):.1f}" for s in SCENARIOS)
    m, lo, hi = mean_interval(ca)
    rs = [x for s in SCENARIOS for x in c[s]]
    charged = statistics.median(x["charged_latency_p50"] for x in rs) * 1000
    decisions = statistics.mean(x["decisions"] for x in rs)
    failed = sum(x["failures"] for x in rs)
    return (f"| {label} | {len(c[SCENARIOS[0]])} | {per} | {m:.1f} ({lo:.1f}-{hi:.1f}) | "
            f"{sum(x['captured'] for x in rs)}/{len(rs)} | {decisions:.0f} | {charged:.0f} ms | {failed:,} / {sum(x['decisions'] for x in rs):,} |")


def difference(a: dict[str, list[dict]], b: dict[str, list[dict]]) -> str:
    d = compare(_ca(a), _ca(b))
    return f"{d.difference:+.1f} m ({d.low:+.1f} to {d.high:+.1f}, p = {d.p_value:.2g})"


HEAD = ("| operator | seeds | E1 | E2 | E3 | E4 | avg (95% CI) | captured | decisions / episode | charged p50 | failed replies |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|")


def merged_table() -> str:
    merged, adapter = cell("finetune", MERGED), cell("finetune", ADAPTER)
    return "\n".join([HEAD, row(f"`{ADAPTER}` (adapter)", adapter), row(f"`{MERGED}` (merged)", merged),
                      "", f"merged - adapter: {difference(merged, adapter)}"])


def interval_table() -> str:
    cells = [("every 5 s", cell("finetune", MERGED)), ("every 2 s", cell("interval-2s", MERGED)),
             ("every 1 s", cell("interval-1s", MERGED))]
    lines = [HEAD.replace("| operator |", "| merged default, decisions |")]
    lines += [row(label, c) for label, c in cells]
    lines.append("")
    lines += [f"{label} - every 5 s: {difference(c, cells[0][1])}" for label, c in cells[1:]]
    return "\n".join(lines)


def main() -> int:
    print(merged_table() + "\n\n" + interval_table())
    return 0


if __name__ == "__main__":
    sys.exit(main())
