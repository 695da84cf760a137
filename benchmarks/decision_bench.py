"""Decisions on the on-board thread (issue 31): today's path beside the faster ones, in one run.

Each row flies one operator's own prompts along the same trajectories (PE1 E1-E4 I3, a
predictive-policy approach, decisions 5 s apart) on 1 thread. The rows of one model are flown
interleaved, decision by decision (every engine loaded at once, each asked the same observation
in turn), because this host's speed drifts by 2x over an hour at the same load: a ratio is only
worth quoting when both sides met the same drift. Reported: the p50 of a row's decisions (the
first of each trajectory, cold, left out), the ratio against today's path for that model, how
many of its greedy replies are the same as today's path's, and the time a decision spends outside
the model's own evaluation (the constraint engine, templating, tokenising).

- today's path: the tuned model as an adapter on its Q4_0 base, our constraint engine;
- llguidance: the same, with llguidance's matcher in place of our engine (backends.llamacpp);
- merged: the adapter merged into the weights (models.toml merge_from, backends.merge);
- untuned on the compact prompt: each small model's shipped file (SmolLM2's Q4_1, Qwen 0.5B's and
  Gemma's Q4_K_M) beside its Q4_0 file (which the on-board comparison flies where it loads).

    python -m benchmarks.decision_bench [--n 12] [--record results/bench/decision.json]

The table is the README's (`format_table`, from the rows alone); the rows, with when and where
they were measured, are written to the record (benchmarks.record), from which scripts/tables/bench.py
makes the README's table again.
"""
from __future__ import annotations

import argparse
import statistics
import time
from typing import Any, Callable

from benchmarks.agent_bench import missing, observations

SCENARIOS = ("pe1_e1_i3", "pe1_e2_i3", "pe1_e3_i3", "pe1_e4_i3")
# groups flown interleaved; the first row of each is today's path. (label, model, strategy, impl, goal):
# a goal is on the row's p50 ({"p50_ms": at most}) or on its ratio to today's ({"speedup": at least}),
# with an optional note printed beside its verdict (issue 31's goals)
GROUPS = (
    (("tuned SmolLM2, adapter (today's path)", "smollm2-135m-q4_0-mpc-dagger", None, "fast", {"p50_ms": 150.0}),
     ("the same with llguidance", "smollm2-135m-q4_0-mpc-dagger", None, "llguidance", None),
     ("tuned SmolLM2, merged (the default)", "smollm2-135m-q4_0-mpc-dagger-merged", None, "fast", {"p50_ms": 150.0})),
    (("tuned Qwen2.5-Coder-0.5B, adapter (today's path)", "qwen2.5-coder-0.5b-q4_0-mpc-discrete", None, "fast",
      {"p50_ms": 400.0}),
     ("tuned Qwen, merged", "qwen2.5-coder-0.5b-q4_0-mpc-discrete-merged", None, "fast", {"p50_ms": 400.0})),
    (("SmolLM2 untuned, compact prompt, Q4_1 (today's file)", "smollm2-135m", "compact", "fast", None),
     ("the same on its Q4_0 file", "smollm2-135m-q4_0", "compact", "fast", {"speedup": 1.5})),
    (("Qwen2.5-Coder-0.5B untuned, compact prompt, Q4_K_M (today's file)", "qwen2.5-coder-0.5b", "compact", "fast", None),
     ("the same on its Q4_0 file", "qwen2.5-coder-0.5b-q4_0", "compact", "fast", {"speedup": 1.5})),
    # Gemma's Q4_0 file does not load under the on-board 2 GiB cap (the on-board study keeps its
    # shipped file); the bench has no cap, so it measures what the file would buy
    (("Gemma 3 270M untuned, compact prompt, Q4_K_M (today's file)", "gemma3-270m", "compact", "fast", None),
     ("the same on its Q4_0 file (over the 2 GiB cap)", "gemma3-270m-q4_0", "compact", "fast", {"speedup": 1.5})),
)
# a row that is not today's path is bold (its label, p50 and ratio) when it is at least this much faster
BOLD_SPEEDUP = 1.1


class _Timed:
    """One engine with the seconds its llama.cpp evaluations took, per decision."""

    def __init__(self, model: str, impl: str) -> None:
        import backends

        self.engine = backends.load(model, threads=1, impl=impl)
        self.inside = 0.0
        evaluate = self.engine.llm.eval

        def timed(tokens: list[int]) -> None:
            t0 = time.perf_counter()
            evaluate(tokens)
            self.inside += time.perf_counter() - t0

        self.engine.llm.eval = timed  # type: ignore[method-assign]


def fly_group(rows: tuple, obs_sets: list[list[Any]]) -> list[dict[str, Any]]:
    """The rows of one group, interleaved decision by decision (a fresh conversation per trajectory)."""
    import backends
    from agent.operator import LLMOperator

    engines = [_Timed(model, impl) for _, model, _, impl, _ in rows]
    stats = [{"lat": [], "outside": [], "texts": [], "failed": 0} for _ in rows]
    try:
        for obs in obs_sets:
            ops = [LLMOperator(t.engine, strategy or backends.get_entry(model).strategy)
                   for t, (_, model, strategy, _, _) in zip(engines, rows)]
            for k, o in enumerate(obs):
                for t, op, st in zip(engines, ops, stats):
                    t.inside = 0.0
                    d = op.decide(o)
                    if k:  # the first of a trajectory is cold
                        st["lat"].append(d.latency_s * 1000)
                        st["outside"].append((d.latency_s - t.inside) * 1000)
                    st["texts"].append(d.text)
                    st["failed"] += d.command is None
    finally:
        for t in engines:
            t.engine.close()
    out = []
    for (label, model, strategy, impl, goal), st in zip(rows, stats):
        lat = sorted(st["lat"])
        out.append({"label": label, "model": model, "strategy": strategy or backends.get_entry(model).strategy,
                    "impl": impl, "goal": goal, "skipped": False,
                    "p50_ms": statistics.median(lat), "p95_ms": lat[int(0.95 * (len(lat) - 1))],
                    "outside_ms": statistics.median(st["outside"]), "texts": st["texts"], "failed": st["failed"],
                    "n": len(st["texts"])})
    today = out[0]
    for r in out[1:]:
        r["speedup"] = today["p50_ms"] / r["p50_ms"]
        r["same"] = sum(a == b for a, b in zip(r["texts"], today["texts"]))
    return out


def run(n: int = 12, say: Callable[[str], None] = print) -> list[dict[str, Any]]:
    obs_sets = [observations(n, s) for s in SCENARIOS]
    rows: list[dict[str, Any]] = []
    for group in GROUPS:
        why = next((w for w in (missing(r[1]) for r in group) if w), None)
        if why:
            say(why)
            rows += [{"label": r[0], "model": r[1], "skipped": True, "why": why} for r in group]
            continue
        rows += fly_group(group, obs_sets)
    return rows


HEADER = "| row | decision p50 | p95 | outside the model | x today | same greedy replies as today | failed | goal |"


def _ms(v: float) -> str:
    return f"{v:,.0f} ms"


def _goal(r: dict[str, Any], today: bool) -> str:
    """The goal and its verdict (on the p50 and ratio as printed): plain on today's path, bold on
    the rows that change it, with the margin of a miss there."""
    goal = r.get("goal")
    if not goal:
        return "-"
    if "p50_ms" in goal:  # judged on the figures as printed, so a verdict never contradicts its row
        p50 = round(r["p50_ms"])
        aim, met = f"<= {_ms(goal['p50_ms'])}", p50 <= goal["p50_ms"]
        miss = p50 - goal["p50_ms"]
        by = f"by {_ms(miss)} ({miss / goal['p50_ms']:.0%})"
    else:
        x = round(r.get("speedup", 1.0), 2)
        aim, met, by = f">= {goal['speedup']:g}x", x >= goal["speedup"], f"at {x:.2f}x"
    verdict = "met" if met else "not met" if today else f"not met, {by}"
    if not today:
        verdict = f"**{verdict}**"
    return f"{aim}: {verdict}" + (f" ({goal['note']})" if goal.get("note") else "")


def format_table(rows: list[dict[str, Any]]) -> str:
    """The README's table (issue 31) of `rows` (run()'s, or a record's).

    Bold, by rule: a row that is not today's path and is at least BOLD_SPEEDUP times as fast as it
    has its label, p50 and ratio in bold; every such row's goal verdict is bold (and a miss gives its
    margin), today's path's is plain."""
    lines = [HEADER, "|---" * 8 + "|"]
    for r in rows:
        if r["skipped"]:
            lines.append(f"| {r['label']} | skipped: {r['model']} is not installed | - | - | - | - | - | - |")
            continue
        today = "speedup" not in r
        bold = not today and r["speedup"] >= BOLD_SPEEDUP
        b = (lambda t: f"**{t}**") if bold else (lambda t: t)
        speed = "1" if today else b(f"{r['speedup']:.2f}x")
        same = "-" if today else f"{r['same']}/{r['n']}"
        lines.append(f"| {b(r['label'])} | {b(_ms(r['p50_ms']))} | {_ms(r['p95_ms'])} | {r['outside_ms']:.1f} ms | "
                     f"{speed} | {same} | {r['failed']} | {_goal(r, today)} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    from benchmarks import record

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=12, help="decisions per trajectory (4 trajectories)")
    record.add_argument(ap, "decision")
    args = ap.parse_args(argv)
    rec = record.Recorder("decision", {"n": args.n, "threads": 1, "scenarios": list(SCENARIOS)}, argv)
    rows = run(args.n)
    print(format_table(rows))
    rec.save(args.record, rows)


if __name__ == "__main__":
    main()
