"""Decision latency as the operator meets it: real observations, real strategy prompts, the
conversation growing turn by turn so the prefix cache works as in an episode.

The backend benchmark times one engine call on a fixed prompt; this one times `LLMOperator.decide`
over a flown trajectory, per prompt style, which is the figure that decides how stale a model's
commands are in flight.

    python -m benchmarks.agent_bench [--models smollm2-135m] [--n 12] [--record results/bench/agent.json]

`format_table` prints the README's table (prompt style x untuned model) from the rows alone; the
rows, with when and where they were measured, go to the record (benchmarks.record), from which
scripts/tables/bench.py makes the README's table again.
"""
from __future__ import annotations

import argparse
import statistics
from collections.abc import Callable
from typing import Any

GOALS_MS = {"smollm2-135m": 840.0, "qwen2.5-coder-0.5b": 2000.0}
STRATEGIES = ("augmented", "compact")
# the README's names for the untuned models' columns and the prompt styles' rows
MODEL_NAMES = {"smollm2-135m": "SmolLM2-135M", "qwen2.5-coder-0.5b": "Qwen2.5-0.5B"}
STYLE_NAMES = {"augmented": "`augmented` (the paper's Fig. 2 wording)", "compact": "`compact` (same facts)"}
# Tuned models fly their own prompt on the on-board profile's single thread; the fine-tuning
# issue's goals for a decision p50 there: <= 400 ms for a tuned SmolLM2-135M, <= 1 s for a tuned
# Qwen2.5-Coder-0.5B.
TUNED_GOALS_MS = {"smollm2-135m-mpc-discrete": 400.0, "smollm2-135m-q4_0-mpc-discrete": 400.0,
                  "smollm2-135m-q4_0-mpc-dagger": 400.0,
                  "qwen2.5-coder-0.5b-q4_0-mpc-discrete": 1000.0,
                  # merged adapters (issue 31's goals: 150 ms and 400 ms)
                  "smollm2-135m-q4_0-mpc-dagger-merged": 150.0,
                  "qwen2.5-coder-0.5b-q4_0-mpc-discrete-merged": 400.0}


def observations(n: int, scenario: str = "pe1_e3_i3") -> list[Any]:
    """n observations 5 s apart along a predictive-policy approach (varied, realistic states)."""
    import sim
    from agent.games.pe1.policies import PredictivePolicy

    env = sim.make(scenario)
    obs, _ = env.reset(seed=0)
    policy = PredictivePolicy()
    out = []
    for _ in range(n):
        out.append(obs.copy())
        obs, _, term, trunc, _ = env.step(policy.decide(obs).command.kspdg_action(5.0))
        if term or trunc:
            obs, _ = env.reset(seed=1)
    return out


def bench(model: str, strategy: str, obs: list[Any], threads: int | None = None) -> dict[str, Any]:
    """Latency of n consecutive decisions of one operator (the first is cold)."""
    import backends
    from agent.operator import LLMOperator

    overrides = {"threads": threads} if threads else {}
    engine = backends.load(model, **overrides)
    try:
        op = LLMOperator(engine, strategy)
        decisions = [op.decide(o) for o in obs]
    finally:
        engine.close()
    warm = decisions[1:]
    lat = [d.latency_s * 1000 for d in warm]
    lat_sorted = sorted(lat)
    return {
        "model": model, "strategy": strategy, "threads": threads or backends.get_entry(model).threads, "n": len(warm),
        "first_ms": decisions[0].latency_s * 1000,
        "p50_ms": statistics.median(lat), "p95_ms": lat_sorted[min(len(lat) - 1, int(0.95 * len(lat)))],
        "new_prompt_tokens": statistics.median(d.prompt_tokens - d.cached_tokens for d in warm),
        "prompt_tokens": statistics.median(d.prompt_tokens for d in warm),
        "completion_tokens": statistics.median(d.completion_tokens for d in warm),
        "valid": f"{sum(d.command is not None for d in decisions)}/{len(decisions)}",
        "goal_ms": GOALS_MS.get(model),
    }


def missing(model: str) -> str | None:
    """None when `model` can fly here without a download; else the one line saying which model's
    file is not installed and how to fetch it. A tuned model flies its base's file, and a re-quantised
    or merged one is made on first use from its source's: the first of that chain with a file decides."""
    from backends import get_entry
    from backends.registry import resolve_path

    entry = get_entry(model)
    if not entry.is_local:
        return None
    owner = get_entry(entry.file_owner)
    while resolve_path(owner) is None:
        if not (owner.quantise_from or owner.merge_into):
            what = "it is" if owner.name == model else f"it needs {owner.name}, which is"
            return f"skipped {model}: {what} not installed; fetch it with `agent models fetch {owner.name}`"
        owner = get_entry(owner.quantise_from or owner.merge_into or "")
    return None


def run(models: list[str] | None = None, n: int = 12, threads: int | None = None,
        say: Callable[[str], None] = print) -> list[dict[str, Any]]:
    """One row per installed model x prompt style, then each tuned model on its own prompt, 1 thread.
    A model whose file is not here (the tuned Qwen's base, which `make setup` does not install) is
    skipped with one line from `say` naming the fetch command, so `make bench` runs to its end."""
    from backends import get_entry, list_models

    installed = {r["name"] for r in list_models() if r["installed"]}
    chosen = models or [m for m in GOALS_MS if m in installed] + list(TUNED_GOALS_MS)
    obs = observations(n + 1)
    rows = []
    for m in chosen:
        why = missing(m)
        if why:
            say(why)
            continue
        strategy = get_entry(m).strategy
        if strategy:  # a tuned model: its own prompt, the on-board thread
            rows.append({**bench(m, strategy, obs, threads or 1), "goal_ms": TUNED_GOALS_MS.get(m), "tuned": True})
        else:
            rows += [{**bench(m, s, obs, threads), "tuned": False} for s in STRATEGIES]
    return rows


def _met(r: dict[str, Any]) -> bool:
    """The row's p50, as printed (whole ms), is at or under its goal."""
    return bool(r.get("goal_ms")) and round(r["p50_ms"]) <= r["goal_ms"]


def format_table(rows: list[dict[str, Any]]) -> str:
    """The README's table of `rows` (run()'s, or a record's): one row per prompt style, the new
    prompt tokens of each untuned model (" / " between them) and each model's decision p50.

    Bold, by rule: a p50 at or under its model's goal is bold, with the goal beside it; one over
    it is printed plain. The tuned models' rows (their own prompt, one thread) follow the table,
    one line each with its goal's verdict, not table rows."""
    untuned = [r for r in rows if not r.get("tuned")]
    models = list(dict.fromkeys([m for m in GOALS_MS if any(r["model"] == m for r in untuned)]
                                + [r["model"] for r in untuned]))
    styles = list(dict.fromkeys([s for s in STRATEGIES if any(r["strategy"] == s for r in untuned)]
                                + [r["strategy"] for r in untuned]))
    cell = {(r["model"], r["strategy"]): r for r in untuned}
    lines = []
    if untuned:
        lines += ["| prompt style | new prompt tokens | " + " | ".join(MODEL_NAMES.get(m, m) for m in models) + " |",
                  "|---" * (2 + len(models)) + "|"]
    for s in styles:
        got = [cell.get((m, s)) for m in models]
        tokens = " / ".join("-" if r is None else f"{r['new_prompt_tokens']:.0f}" for r in got)
        p50s = ["-" if r is None else f"**{r['p50_ms']:.0f} ms** (goal {r['goal_ms']:.0f})" if _met(r)
                else f"{r['p50_ms']:.0f} ms" for r in got]
        lines.append(f"| {STYLE_NAMES.get(s, f'`{s}`')} | {tokens} | " + " | ".join(p50s) + " |")
    for r in rows:
        if r.get("tuned"):
            goal = "" if not r.get("goal_ms") else f" (goal {r['goal_ms']:.0f} ms)" + (
                "  <- goal met" if _met(r) else "  <- goal NOT met")
            threads = f"{r['threads']} thread" + ("" if r["threads"] == 1 else "s")
            lines.append(f"tuned {r['model']}, its own prompt `{r['strategy']}`, {threads}: "
                         f"p50 {r['p50_ms']:.0f} ms, {r['new_prompt_tokens']:.0f} new prompt tokens{goal}")
    return "\n".join(lines)


def format_detail(rows: list[dict[str, Any]]) -> str:
    """Every figure of every row (first decision, p95, tokens, valid replies), for the console."""
    cols = ["model", "strategy", "threads", "n", "first_ms", "p50_ms", "p95_ms", "new_prompt_tokens", "completion_tokens", "valid", "goal_ms"]
    lines = [" | ".join(cols)]
    for r in rows:
        lines.append(" | ".join(f"{r[c]:.0f}" if isinstance(r[c], float) else str(r[c]) for c in cols))
        if r["goal_ms"]:
            lines[-1] += "  <- goal met" if _met(r) else "  <- goal NOT met"
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    from benchmarks import record

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", default="")
    ap.add_argument("--n", type=int, default=12)
    ap.add_argument("--threads", type=int)
    record.add_argument(ap, "agent")
    args = ap.parse_args(argv)
    models = [m for m in args.models.split(",") if m] or None
    rec = record.Recorder("agent", {"models": models, "n": args.n, "threads": args.threads}, argv)
    print("operator decision latency (llamacpp; decision 1 cold, then the conversation's prefix cached)")
    rows = run(models, args.n, args.threads)
    print(format_table(rows) + "\n")
    print(format_detail(rows))
    rec.save(args.record, rows)


if __name__ == "__main__":
    main()
