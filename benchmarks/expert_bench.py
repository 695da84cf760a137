"""The `mpc` expert against the predictive and Lambert baselines, under the operator's conditions.

Conditions (what a model-driven operator meets): a decision every 5 s, the previous command held
while deciding, and a latency charged to mission time that is drawn, per decision, uniformly from
0.5-1.5 s by a generator seeded from the episode seed (the expert's model assumes 1 s). PE1
E1/E3/E4 I3 are deterministic, so without the jitter 20 seeds would be 20 copies of one episode;
with it, the seeds are 20 different timelines (E2's random bursts vary by seed as well). Every
policy flies the same 20 timelines.

Columns: closest approach over the continuous trajectory (the simulator's minimum) and as KSPDG
samples it (at reset and at the end of every simulator step the loop makes), average and worst in
metres; captures (5 m); relative speed at the closest approach; pursuer fuel [kg]; KSPDG's
weighted score; and the time of one decision (p50 / max): wall time with the process pinned to one
CPU core, and the thread's CPU time, which a loaded machine inflates far less (the target is
judged on it). Targets (issue 10): average <= 10 m on each scenario, better than predictive and
Lambert, a decision <= 50 ms on one core.

    python -m benchmarks.expert_bench [--seeds 20] [--scenarios pe1_e1_i3,...] [--policies mpc,lambert]
"""
from __future__ import annotations

import argparse
import os
import time
from typing import Any

import numpy as np

SCENARIOS = ("pe1_e1_i3", "pe1_e2_i3", "pe1_e3_i3", "pe1_e4_i3")
POLICIES = ("mpc", "predictive", "lambert")
LATENCY_S = (0.5, 1.5)  # per-decision latency, uniform, seeded by the episode
TARGET_M, TARGET_MS = 10.0, 50.0


class JitteredLatency:
    """Charges each decision a seeded random latency instead of its wall time (kept in `walls`)."""

    def __init__(self, operator: Any, seed: int, low: float = LATENCY_S[0], high: float = LATENCY_S[1]) -> None:
        self.operator, self.rng, self.low, self.high = operator, np.random.default_rng([seed, 0x1A7]), low, high
        self.name = operator.name
        self.walls: list[float] = []
        self.cpu: list[float] = []  # thread CPU time: what one core spends, whatever the neighbours' load

    def set_episode(self, **conditions: Any) -> None:
        if hasattr(self.operator, "set_episode"):
            self.operator.set_episode(**conditions)

    def reset(self) -> None:
        self.operator.reset()

    def describe(self) -> dict[str, Any]:
        return {**self.operator.describe(), "latency_jitter_s": [self.low, self.high]}

    def decide(self, observation: np.ndarray) -> Any:
        cpu = time.thread_time()
        decision = self.operator.decide(observation)
        self.cpu.append(time.thread_time() - cpu)
        self.walls.append(decision.latency_s)
        decision.latency_s = float(self.rng.uniform(self.low, self.high))
        return decision


class Samples:
    """Wraps an env: keeps the last info (every key) and the distance where KSPDG samples it."""

    def __init__(self, env: Any) -> None:
        self.env, self.info, self.distances = env, {}, []

    def __getattr__(self, name: str) -> Any:
        return getattr(self.env, name)

    def _sample(self, obs: np.ndarray) -> None:
        self.distances.append(float(np.linalg.norm(obs[9:12] - obs[3:6])))

    def reset(self, **kw: Any) -> Any:
        obs, self.info = self.env.reset(**kw)
        self._sample(obs)
        return obs, self.info

    def step(self, action: Any) -> Any:
        out = self.env.step(action)
        self._sample(out[0])
        self.info = out[4]
        return out


def fly(policy: str, scenario: str, seeds: int) -> dict[str, Any]:
    """Fly `seeds` episodes of one policy on one scenario; the row of the table."""
    import sim
    from agent.build import build_operator
    from agent.loop import run_episode

    operator = build_operator(policy=policy)
    cont, sampled, speed, fuel, score, walls, cpu = [], [], [], [], [], [], []
    for seed in range(seeds):
        env = Samples(sim.make(scenario))
        op = JitteredLatency(operator, seed)
        result = run_episode(env, op, seed=seed, latency="measured", scenario=scenario)
        info = env.info
        cont.append(float(info.get("closest_approach_continuous", info["closest_approach"])))
        sampled.append(min(env.distances))
        speed.append(result.closest_approach_speed)
        fuel.append(result.pursuer_fuel_usage)
        score.append(result.weighted_score)
        walls += op.walls
        cpu += op.cpu
    w, c = np.array(walls) * 1000.0, np.array(cpu) * 1000.0
    return {"policy": policy, "scenario": scenario, "n": seeds,
            "avg": float(np.mean(cont)), "worst": float(np.max(cont)),
            "avg_sampled": float(np.mean(sampled)), "worst_sampled": float(np.max(sampled)),
            "captures": int(sum(c <= 5.0 + 1e-6 for c in cont)), "speed": float(np.mean(speed)),
            "fuel": float(np.mean(fuel)), "score": float(np.mean(score)),
            "p50_ms": float(np.percentile(w, 50)), "max_ms": float(w.max()),
            "cpu_p50_ms": float(np.percentile(c, 50)), "cpu_max_ms": float(c.max()), "decisions": len(w)}


def run(seeds: int = 20, scenarios: tuple[str, ...] = SCENARIOS, policies: tuple[str, ...] = POLICIES) -> dict[str, Any]:
    """Every policy on every scenario, pinned to one core; rows plus the load before and after."""
    pinned = hasattr(os, "sched_setaffinity")
    before_affinity = os.sched_getaffinity(0) if pinned else None
    if pinned:
        os.sched_setaffinity(0, {min(before_affinity)})
    load = [os.getloadavg()[0]]
    start = time.perf_counter()
    try:
        rows = [fly(p, s, seeds) for s in scenarios for p in policies]
    finally:
        if pinned:
            os.sched_setaffinity(0, before_affinity)
    load.append(os.getloadavg()[0])
    return {"rows": rows, "load": load, "wall_s": time.perf_counter() - start, "one_core": pinned}


def format_table(out: dict[str, Any]) -> str:
    cols = ("scenario", "policy", "n", "avg / worst m", "sampled avg / worst m", "captures", "speed m/s",
            "fuel kg", "score", "decision p50 / max ms", "CPU p50 / max ms")
    lines = [" | ".join(cols)]
    by_scenario: dict[str, dict[str, dict[str, Any]]] = {}
    for r in out["rows"]:
        by_scenario.setdefault(r["scenario"], {})[r["policy"]] = r
    for r in out["rows"]:
        line = " | ".join([r["scenario"], r["policy"], str(r["n"]), f"{r['avg']:.1f} / {r['worst']:.1f}",
                           f"{r['avg_sampled']:.1f} / {r['worst_sampled']:.1f}", f"{r['captures']}/{r['n']}",
                           f"{r['speed']:.1f}", f"{r['fuel']:.0f}", f"{r['score']:.1f}",
                           f"{r['p50_ms']:.1f} / {r['max_ms']:.1f}", f"{r['cpu_p50_ms']:.1f} / {r['cpu_max_ms']:.1f}"])
        if r["policy"] == "mpc":
            others = [o for p, o in by_scenario[r["scenario"]].items() if p != "mpc"]
            # better than each baseline, or level with it at the floor (every episode a capture)
            beats = all(r["avg"] < o["avg"] or r["captures"] == o["captures"] == r["n"] for o in others)
            ok = r["avg"] <= TARGET_M and beats and r["cpu_p50_ms"] <= TARGET_MS
            line += "  <- target met" if ok else "  <- target NOT met"
        lines.append(line)
    lines.append(f"latency charged: uniform {LATENCY_S[0]}-{LATENCY_S[1]} s per decision (seeded); "
                 f"{'one core' if out['one_core'] else 'all cores'}; load {out['load'][0]:.1f} -> {out['load'][1]:.1f}; "
                 f"{out['wall_s']:.0f} s")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--scenarios", default=",".join(SCENARIOS))
    ap.add_argument("--policies", default=",".join(POLICIES))
    args = ap.parse_args(argv)
    print(format_table(run(args.seeds, tuple(args.scenarios.split(",")), tuple(args.policies.split(",")))))


if __name__ == "__main__":
    main()
