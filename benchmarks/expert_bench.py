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

lbg1 and sb1 scenarios (`--scenarios lbg1_lg1_i2,sb1_e1_i3`) fly their games' `mpc` experts beside
naive, predictive and Lambert under the same seeded latency (`run_games`): KSPDG's score per case
(lbg1 lower is better, sb1 higher) and the expert's decision CPU time (`format_games`).
                                      [--record results/bench/expert.json]

`format_table` prints the README's table (one row per scenario: the expert's figures, each
baseline's closest approach as KSPDG samples it, the expert's CPU time) from the rows alone;
`format_detail` every figure of every row. The rows, with when and where they were measured, go to
the record (benchmarks.record), from which scripts/tables/bench.py makes the README's table again.
"""
from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable
from typing import Any

import numpy as np

SCENARIOS = ("pe1_e1_i3", "pe1_e2_i3", "pe1_e3_i3", "pe1_e4_i3")
POLICIES = ("mpc", "predictive", "lambert")
LATENCY_S = (0.5, 1.5)  # per-decision latency, uniform, seeded by the episode
TARGET_M, TARGET_MS = 10.0, 50.0
# the README's names for the baselines' columns
POLICY_NAMES = {"predictive": "predictive", "lambert": "Lambert-MPC"}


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


def _pinned(fly_one: Callable[[str, str, int], dict[str, Any]], seeds: int, scenarios: tuple[str, ...],
            policies: tuple[str, ...]) -> dict[str, Any]:
    """`fly_one` for every policy on every scenario, pinned to one core; rows plus the load before and after."""
    pinned = hasattr(os, "sched_setaffinity")
    before_affinity = os.sched_getaffinity(0) if pinned else None
    if pinned:
        os.sched_setaffinity(0, {min(before_affinity)})
    load = [os.getloadavg()[0]]
    start = time.perf_counter()
    try:
        rows = [fly_one(p, s, seeds) for s in scenarios for p in policies]
    finally:
        if pinned:
            os.sched_setaffinity(0, before_affinity)
    load.append(os.getloadavg()[0])
    return {"rows": rows, "load": load, "wall_s": time.perf_counter() - start, "one_core": pinned}


def run(seeds: int = 20, scenarios: tuple[str, ...] = SCENARIOS, policies: tuple[str, ...] = POLICIES) -> dict[str, Any]:
    """Every policy on every pe1 scenario, pinned to one core; rows plus the load before and after."""
    return _pinned(fly, seeds, scenarios, policies)


def target_met(r: dict[str, Any], others: list[dict[str, Any]]) -> bool:
    """Issue 10's target for the expert's row `r` against the baselines' rows on its scenario:
    average <= TARGET_M, better than each baseline (or level with it at the floor, every episode a
    capture) and a decision <= TARGET_MS of CPU time (p50)."""
    beats = all(r["avg"] < o["avg"] or r["captures"] == o["captures"] == r["n"] for o in others)
    return r["avg"] <= TARGET_M and beats and r["cpu_p50_ms"] <= TARGET_MS


def _by_scenario(rows: list[dict[str, Any]]) -> dict[str, dict[str, dict[str, Any]]]:
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for r in rows:
        out.setdefault(r["scenario"], {})[r["policy"]] = r
    return out


def _scenario_name(scenario: str) -> str:
    """"E1" for pe1_e1_i3 (the README's table is all PE1 I3); any other scenario by its name."""
    game, _, rest = scenario.partition("_")
    evader, _, start = rest.partition("_")
    return evader.upper() if game == "pe1" and start == "i3" else scenario


def _distance(r: dict[str, Any]) -> str:
    """Average / worst closest approach, metres, as KSPDG samples it."""
    return f"{r['avg_sampled']:.1f} / {r['worst_sampled']:.1f}"


def format_table(rows: list[dict[str, Any]]) -> str:
    """The README's table of `rows` (run()'s "rows", or a record's): one row per scenario.

    Bold, by rule: the expert's closest approach is bold where it meets issue 10's target on that
    scenario (`target_met`). A baseline level with the expert (the same average / worst as
    printed) has its score beside its distance, the figure that then tells them apart."""
    baselines = list(dict.fromkeys([p for p in POLICIES if p != "mpc" and any(r["policy"] == p for r in rows)]
                                   + [r["policy"] for r in rows if r["policy"] != "mpc"]))
    lines = ["| scenario | mpc | captures | speed at capture | fuel | score | "
             + "".join(f"{POLICY_NAMES.get(p, p)} | " for p in baselines) + "mpc decision p50 / max |",
             "|---" * (7 + len(baselines)) + "|"]
    for scenario, by in _by_scenario(rows).items():
        m = by.get("mpc")
        cells = [_scenario_name(scenario)]
        if m is None:
            cells += ["-"] * 5
        else:
            others = [o for p, o in by.items() if p != "mpc"]
            dist = _distance(m)
            cells += [f"**{dist}**" if target_met(m, others) else dist, f"{m['captures']}/{m['n']}",
                      f"{m['speed']:.1f} m/s", f"{m['fuel']:.0f} kg", f"{m['score']:.1f}"]
        for p in baselines:
            o = by.get(p)
            if o is None:
                cells.append("-")
                continue
            level = m is not None and _distance(o) == _distance(m)
            cells.append(_distance(o) + (f" (score {o['score']:.1f})" if level else ""))
        cells.append("-" if m is None else f"{m['cpu_p50_ms']:.1f} / {m['cpu_max_ms']:.0f} ms")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def format_detail(out: dict[str, Any]) -> str:
    """Every figure of every row of run()'s `out` (continuous and sampled distances, wall and CPU
    time), each expert row beside its target, and the conditions of the run."""
    cols = ("scenario", "policy", "n", "avg / worst m", "sampled avg / worst m", "captures", "speed m/s",
            "fuel kg", "score", "decision p50 / max ms", "CPU p50 / max ms")
    lines = [" | ".join(cols)]
    by_scenario = _by_scenario(out["rows"])
    for r in out["rows"]:
        line = " | ".join([r["scenario"], r["policy"], str(r["n"]), f"{r['avg']:.1f} / {r['worst']:.1f}",
                           f"{r['avg_sampled']:.1f} / {r['worst_sampled']:.1f}", f"{r['captures']}/{r['n']}",
                           f"{r['speed']:.1f}", f"{r['fuel']:.0f}", f"{r['score']:.1f}",
                           f"{r['p50_ms']:.1f} / {r['max_ms']:.1f}", f"{r['cpu_p50_ms']:.1f} / {r['cpu_max_ms']:.1f}"])
        if r["policy"] == "mpc":
            others = [o for p, o in by_scenario[r["scenario"]].items() if p != "mpc"]
            line += "  <- target met" if target_met(r, others) else "  <- target NOT met"
        lines.append(line)
    lines.append(f"latency charged: uniform {LATENCY_S[0]}-{LATENCY_S[1]} s per decision (seeded); "
                 f"{'one core' if out['one_core'] else 'all cores'}; load {out['load'][0]:.1f} -> {out['load'][1]:.1f}; "
                 f"{out['wall_s']:.0f} s")
    return "\n".join(lines)


GAME_POLICIES = ("mpc", "naive", "predictive", "lambert")


def fly_game(policy: str, scenario: str, seeds: int) -> dict[str, Any]:
    """Fly `seeds` episodes of one policy on an lbg1 or sb1 scenario (the same seeded latency as
    `fly`); KSPDG's weighted score per episode (lbg1: lower is better; sb1: higher is better)."""
    import sim
    from agent.build import build_operator
    from agent.loop import run_episode

    operator = build_operator(policy=policy, scenario=scenario)
    score, fuel, lady, guard, captured, cpu, walls = [], [], [], [], [], [], []
    for seed in range(seeds):
        env = Samples(sim.make(scenario))
        op = JitteredLatency(operator, seed)
        run_episode(env, op, seed=seed, latency="measured", scenario=scenario)
        info = env.info
        score.append(float(info["weighted_score"]))
        fuel.append(float(info.get("bandit_fuel_usage", info.get("pursuer_fuel_usage", float("nan")))))
        lady.append(float(info.get("closest_lady_bandit_approach", float("nan"))))
        guard.append(float(info.get("closest_bandit_guard_approach", float("nan"))))
        captured.append(bool(info.get("is_lady_captured", False)))
        walls += op.walls
        cpu += op.cpu
    w, c = np.array(walls) * 1000.0, np.array(cpu) * 1000.0
    return {"policy": policy, "scenario": scenario, "n": seeds, "score": float(np.mean(score)),
            "scores": score, "fuel": float(np.mean(fuel)), "lady": float(np.mean(lady)),
            "guard": float(np.mean(guard)), "captures": int(sum(captured)),
            "p50_ms": float(np.percentile(w, 50)), "max_ms": float(w.max()),
            "cpu_p50_ms": float(np.percentile(c, 50)), "cpu_max_ms": float(c.max()), "decisions": len(w)}


def run_games(seeds: int = 5, scenarios: tuple[str, ...] = (), policies: tuple[str, ...] = GAME_POLICIES) -> dict[str, Any]:
    """`run` for lbg1 and sb1 scenarios (pinned to one core): rows of `fly_game`."""
    return _pinned(fly_game, seeds, scenarios, policies)


def format_games(out: dict[str, Any]) -> str:
    """One line per lbg1/sb1 scenario: each policy's average KSPDG score (the expert's decision time
    beside it) and whether the expert beats every baseline (lbg1 lower is better, sb1 higher)."""
    rows = out["rows"]
    policies = list(dict.fromkeys(r["policy"] for r in rows))
    lines = ["| scenario | n | " + " | ".join(policies) + " | mpc decision CPU p50 / max ms | mpc better than all |",
             "|---" * (len(policies) + 4) + "|"]
    for scenario, by in _by_scenario(rows).items():
        lower = not scenario.startswith("sb1")
        cells = [scenario, str(next(iter(by.values()))["n"])]
        for p in policies:
            r = by.get(p)
            cells.append("-" if r is None else (f"{r['score']:,.0f}" if lower else f"{r['score']:.1f}")
                         + (f" ({r['captures']}/{r['n']} Lady, Guard {r['guard']:.0f} m)" if r and lower and p == "mpc" else ""))
        m = by.get("mpc")
        cells.append("-" if m is None else f"{m['cpu_p50_ms']:.1f} / {m['cpu_max_ms']:.1f}")
        others = [o["score"] for p, o in by.items() if p != "mpc"]
        if m is None or not others:
            cells.append("-")
        else:
            cells.append("yes" if all((m["score"] < o) if lower else (m["score"] > o) for o in others) else "NO")
        lines.append("| " + " | ".join(cells) + " |")
    lines.append(f"latency charged: uniform {LATENCY_S[0]}-{LATENCY_S[1]} s per decision (seeded); "
                 f"{'one core' if out['one_core'] else 'all cores'}; load {out['load'][0]:.1f} -> {out['load'][1]:.1f}; "
                 f"{out['wall_s']:.0f} s")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    from benchmarks import record

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--scenarios", default=",".join(SCENARIOS))
    ap.add_argument("--policies", default=",".join(POLICIES))
    record.add_argument(ap, "expert")
    args = ap.parse_args(argv)
    scenarios, policies = tuple(args.scenarios.split(",")), tuple(args.policies.split(","))
    games = tuple(s for s in scenarios if not s.startswith("pe1"))  # lbg1 and sb1: KSPDG's score per case
    if games:
        chosen = policies if args.policies != ",".join(POLICIES) else GAME_POLICIES
        print(format_games(run_games(args.seeds, games, chosen)) + "\n")
        scenarios = tuple(s for s in scenarios if s.startswith("pe1"))
        if not scenarios:
            return
    rec = record.Recorder("expert", {"seeds": args.seeds, "scenarios": list(scenarios), "policies": list(policies),
                                     "latency_s": list(LATENCY_S)}, argv)
    out = run(args.seeds, scenarios, policies)
    print(format_table(out["rows"]) + "\n")
    print(format_detail(out))
    rec.save(args.record, out["rows"], one_core=out["one_core"], threads=1 if out["one_core"] else os.cpu_count())


if __name__ == "__main__":
    main()
