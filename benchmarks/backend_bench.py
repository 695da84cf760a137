"""Decision latency per model and backend on this machine (what `make bench` reports for backends).

For each model: a fixed system prompt, then a ~300-token augmented observation (the paper's Fig. 2
layout, numbers from a plausible pursuit geometry). "cold" evaluates the whole prompt (empty
KV cache); "cached" keeps the system prompt in the cache and evaluates a new observation, as in
an episode. The baseline (llama-cpp-python create_chat_completion + GBNF grammar) runs beside
the optimised path in the same process so the ratio is measured, not remembered.

    python -m benchmarks.backend_bench [--models smollm2-135m,qwen2.5-coder-0.5b] [--n 8]
"""
from __future__ import annotations

import argparse
import math
import os
import resource
import statistics
import time
from typing import Any

SYSTEM = ("You operate as an autonomous agent controlling a pursuit spacecraft. Your goal is to apply throttles "
          "to capture the evader given the positions and velocities of the pursuer and evader in the celestial "
          "body reference frame. The maximum throttle is 1. As a hint, accelerate in the direction of the relative "
          "position to the evader.")
GOALS_S = {"smollm2-135m": 0.840, "qwen2.5-coder-0.5b": 2.0}


def observation(k: int) -> str:
    """A paper-style augmented observation for step k of a plausible pursuit (Fig. 2 layout)."""
    t = 112.78 + 3.1 * k
    ang = 0.0242 + 0.0003 * k + 0.0001 * math.sin(k)
    r = 750_000.0
    p = (r * math.cos(ang), -r * math.sin(ang), 1.0 + 0.1 * (k % 5))
    d = 1044.9 - 31.0 * k + 17 * math.sin(1.7 * k)
    u = (-0.24 + 0.02 * math.sin(k), 0.97 - 0.01 * math.cos(k), -0.0 + 0.01 * ((k % 3) - 1))
    e = (p[0] + d * u[0], p[1] + d * u[1], p[2] + d * u[2])
    rel = tuple(pi - ei for pi, ei in zip(p, e))
    vrel = (-0.41 + 0.05 * k, 27.55 - 0.3 * k, 0.02)
    t1 = max(5, 37 - 2 * k)
    f = lambda v, n=1: "(" + ", ".join(f"{x:.{n}f}" for x in v) + ")"
    return (
        f"Elapsed Time: {t:.2f} [s]\nCurrent state:\n"
        f"pursuer position (x,y,z): {f(p)} [m]\nevader position (x,y,z): {f(e)} [m]\n"
        f"relative position (pursuer position minus evader position): {f(rel)} [m]\n"
        f"distance: {d:.1f} [m]\ndirection to accelerate to approach evader: {f(u, 2)}\n"
        f"relative velocity (pursuer velocity minus evader velocity): {f(vrel, 2)} [m/s]\n"
        f"If your spacecraft and the evader both stop accelerating, this will be the simulated closest approach "
        f"(happens at time {t1}s):\ndistance at closest approach: {0.22 * d:.1f} [m]\n"
        f"direction to accelerate to approach evader at closest approach: {f((-1.0 + 0.01 * k, -0.03, -0.01), 2)}\n"
        f"relative velocity at closest approach: {f((vrel[0] + 0.1, vrel[1] + 0.2, 0.02), 2)} [m/s]\n"
        "What is the best throttle to capture the evader?"
    )


def messages(k: int, instructions: str = "") -> list[dict[str, str]]:
    """The benchmark's (and the backend tests') conversation for step k."""
    system = SYSTEM + (" " + instructions if instructions else "")
    return [{"role": "system", "content": system}, {"role": "user", "content": observation(k)}]


def _pct(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, max(0, math.ceil(q * len(xs)) - 1))]


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def bench_llamacpp(name: str, impl: str, n: int, fmt: Any) -> dict[str, Any]:
    import backends

    b = backends.load(name, backend="llamacpp", impl=impl)
    try:
        b.decide(messages(999, ""), fmt)  # warm-up: masks, allocations
        cold, cached, prompt_rate, gen_rate, ptoks, ctoks, gtoks, valid = [], [], [], [], [], [], [], 0
        for k in range(n):
            b.reset_cache()
            d = b.decide(messages(k), fmt)
            cold.append(d.latency_s)
            valid += d.action is not None
        b.decide(messages(500), fmt)  # system prompt now in the cache
        for k in range(n):
            d = b.decide(messages(k + 100), fmt)
            cached.append(d.latency_s)
            ptoks.append(d.prompt_tokens)
            ctoks.append(d.cached_tokens)
            gtoks.append(d.completion_tokens)
            valid += d.action is not None
        # prompt and generation rates, measured apart on this model
        llm = b.llm
        toks = b.prompt_tokens(messages(7))
        llm.reset()
        t0 = time.perf_counter()
        llm.eval(toks)
        prompt_rate = len(toks) / (time.perf_counter() - t0)
        t0 = time.perf_counter()
        for tok in toks[:16]:
            llm.eval([tok])
        gen_rate = 16 / (time.perf_counter() - t0)
    finally:
        b.close()
    return {"model": name, "backend": "llamacpp", "impl": impl, "n": n,
            "cold_p50_ms": 1000 * statistics.median(cold), "cold_p95_ms": 1000 * _pct(cold, 0.95),
            "cached_p50_ms": 1000 * statistics.median(cached), "cached_p95_ms": 1000 * _pct(cached, 0.95),
            "prompt_tokens": int(statistics.median(ptoks)), "cached_tokens": int(statistics.median(ctoks)),
            "completion_tokens": int(statistics.median(gtoks)), "prompt_tok_s": prompt_rate, "gen_tok_s": gen_rate,
            "valid": f"{valid}/{2 * n}", "peak_rss_mb": _peak_rss_mb(),
            "goal_ms": 1000 * GOALS_S[name] if name in GOALS_S else None}


def run(models: list[str] | None = None, n: int = 8, impls: tuple[str, ...] = ("fast", "baseline"),
        action: str = "apply_throttle") -> list[dict[str, Any]]:
    """One row per model x implementation (llamacpp), with latency percentiles and rates."""
    from backends import list_models
    from grammars import action_format

    fmt = action_format(action)
    installed = {r["name"] for r in list_models() if r["installed"]}
    models = models or [m for m in ("smollm2-135m", "qwen2.5-coder-0.5b") if m in installed]
    rows = []
    for name in models:
        for impl in impls:
            rows.append(bench_llamacpp(name, impl, n, fmt))
    return rows


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", default="", help="comma-separated models.toml names")
    ap.add_argument("--n", type=int, default=8, help="decisions per condition")
    ap.add_argument("--action", default="apply_throttle")
    args = ap.parse_args(argv)
    rows = run([m for m in args.models.split(",") if m] or None, n=args.n, action=args.action)
    cols = ["model", "impl", "prompt_tokens", "cached_tokens", "completion_tokens", "cold_p50_ms", "cold_p95_ms",
            "cached_p50_ms", "cached_p95_ms", "prompt_tok_s", "gen_tok_s", "valid", "peak_rss_mb", "goal_ms"]
    print(f"backend benchmark on {os.cpu_count()} CPU threads (llamacpp; cold = empty cache, cached = system prompt cached)")
    print(" | ".join(cols))
    for r in rows:
        cells = []
        for c in cols:
            v = r.get(c)
            cells.append(f"{v:.0f}" if isinstance(v, float) else str(v))
        print(" | ".join(cells))
    for name in {r["model"] for r in rows}:
        fast = next((r for r in rows if r["model"] == name and r["impl"] == "fast"), None)
        base = next((r for r in rows if r["model"] == name and r["impl"] == "baseline"), None)
        if fast and base:
            goal = fast["goal_ms"]
            verdict = "" if goal is None else (" - goal met" if fast["cached_p50_ms"] <= goal else f" - goal {goal:.0f} ms NOT met")
            print(f"{name}: cached p50 {fast['cached_p50_ms']:.0f} ms (baseline {base['cached_p50_ms']:.0f} ms, "
                  f"{base['cached_p50_ms'] / fast['cached_p50_ms']:.2f}x){verdict}")


if __name__ == "__main__":
    main()
