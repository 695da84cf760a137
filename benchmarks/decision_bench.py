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
- untuned on the compact prompt: the Q4_1 file the on-board comparison flies, and its Q4_0.

    python -m benchmarks.decision_bench [--n 12]
"""
from __future__ import annotations

import argparse
import statistics
import time
from typing import Any, Callable

from benchmarks.agent_bench import missing, observations

SCENARIOS = ("pe1_e1_i3", "pe1_e2_i3", "pe1_e3_i3", "pe1_e4_i3")
# groups flown interleaved; the first row of each is today's path. (label, model, strategy, impl, goal ms)
GROUPS = (
    (("tuned SmolLM2, adapter (today)", "smollm2-135m-q4_0-mpc-dagger", None, "fast", 150.0),
     ("tuned SmolLM2, adapter, llguidance", "smollm2-135m-q4_0-mpc-dagger", None, "llguidance", None),
     ("tuned SmolLM2, merged", "smollm2-135m-q4_0-mpc-dagger-merged", None, "fast", 150.0)),
    (("tuned Qwen-0.5B, adapter (today)", "qwen2.5-coder-0.5b-q4_0-mpc-discrete", None, "fast", 400.0),
     ("tuned Qwen-0.5B, merged", "qwen2.5-coder-0.5b-q4_0-mpc-discrete-merged", None, "fast", 400.0)),
    (("SmolLM2 compact, Q4_1 (today)", "smollm2-135m", "compact", "fast", None),
     ("SmolLM2 compact, Q4_0", "smollm2-135m-q4_0", "compact", "fast", None)),
)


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
    for (label, model, _, impl, goal), st in zip(rows, stats):
        lat = sorted(st["lat"])
        out.append({"label": label, "model": model, "impl": impl, "goal_ms": goal, "skipped": False,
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
            rows += [{"label": r[0], "model": r[1], "skipped": True} for r in group]
            continue
        rows += fly_group(group, obs_sets)
    return rows


def format_table(rows: list[dict[str, Any]]) -> str:
    lines = ["row | model | decisions | p50 ms | p95 ms | outside the model, ms | x today | same replies as today | "
             "failed | goal"]
    for r in rows:
        if r["skipped"]:
            lines.append(f"{r['label']} | {r['model']} | skipped")
            continue
        speed = f"{r['speedup']:.2f}x" if "speedup" in r else "1 (today)"
        same = f"{r['same']}/{r['n']}" if "same" in r else "-"
        goal = "-" if not r["goal_ms"] else f"<= {r['goal_ms']:.0f}: {'met' if r['p50_ms'] <= r['goal_ms'] else 'NOT met'}"
        lines.append(f"{r['label']} | {r['model']} | {r['n']} | {r['p50_ms']:.0f} | {r['p95_ms']:.0f} | "
                     f"{r['outside_ms']:.1f} | {speed} | {same} | {r['failed']} | {goal}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=12, help="decisions per trajectory (4 trajectories)")
    args = ap.parse_args(argv)
    print(format_table(run(args.n)))


if __name__ == "__main__":
    main()
