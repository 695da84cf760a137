"""The README's three benchmark tables, from the records `make bench` writes (results/bench/):

1. bench-decision: decisions on one thread (issue 31), results/bench/decision.json;
2. bench-agent: decision latency per prompt style, results/bench/agent.json;
3. bench-expert: the `mpc` expert against the baselines, results/bench/expert.json.

Each is the benchmark's own `format_table` of the record's rows, so the README's table is what the
bench printed when it measured them.
"""
from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

from .records import ROOT

from benchmarks import agent_bench, decision_bench, expert_bench  # noqa: E402  (ROOT is on sys.path now)

BENCH = ROOT / "results" / "bench"
# suite -> (the bench whose format_table makes its table, the command that writes its record)
SUITES = {"decision": (decision_bench, "python -m benchmarks decision"),
          "agent": (agent_bench, "python -m benchmarks agent"),
          "expert": (expert_bench, "python -m benchmarks expert")}


def record(suite: str) -> dict:
    """results/bench/<suite>.json, parsed; FileNotFoundError naming the command that writes it."""
    path: Path = BENCH / f"{suite}.json"
    if not path.exists():
        raise FileNotFoundError(f"{path.relative_to(ROOT) if path.is_relative_to(ROOT) else path} does not exist "
                                f"yet: `{SUITES[suite][1]}` (part of `make bench`) measures it and writes it")
    return json.loads(path.read_text(encoding="utf-8"))


def table(suite: str) -> str:
    """The README's table of one suite: its bench's format_table of the record's rows."""
    rows = record(suite)["rows"]
    if suite == "agent":  # the tuned models' lines below the table are the console's, not the README's
        rows = [r for r in rows if not r.get("tuned")]
    return SUITES[suite][0].format_table(rows)


def decision() -> str:
    return table("decision")


def agent() -> str:
    return table("agent")


def expert() -> str:
    return table("expert")


TABLES: dict[str, Callable[[], str]] = {"bench-decision": decision, "bench-agent": agent, "bench-expert": expert}
