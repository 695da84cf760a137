"""Runs the benchmark suites and prints their tables, each figure beside its target.

Benchmarks, not tests: these machines are shared and noisy, so speed is reported, never asserted.
The operator, decision and expert suites also write their records (results/bench/<suite>.json,
benchmarks.record), from which scripts/tables/bench.py makes the README's tables.
"""
from __future__ import annotations

import os
import time

SUITES = ("sim", "server", "backend", "agent", "decision", "expert")
OPT_IN = ("training",)  # minutes of CPU: only when named (`python -m benchmarks training`)


def main(argv: list[str]) -> int:
    suites = argv or list(SUITES)
    if suites and suites[0] in OPT_IN:
        from benchmarks import training_bench

        return training_bench.main(suites[1:])
    unknown = [s for s in suites if s not in SUITES]
    if unknown:
        print(f"unknown suite {unknown[0]!r}; choose from {', '.join(SUITES + OPT_IN)}")
        return 2
    print(f"benchmarks on {os.cpu_count()} CPU threads, {time.strftime('%Y-%m-%d %H:%M')}; load average "
          f"{os.getloadavg()[0]:.1f} at start (figures are only comparable within one run)\n")
    if "sim" in suites:
        from benchmarks import sim_bench

        print("== simulator ==")
        print(sim_bench.format_table(sim_bench.run()) + "\n")
    if "server" in suites:
        from benchmarks import server_bench

        print("== agent serve: kRPC on loopback ==")
        print(server_bench.format_table(server_bench.run()) + "\n")
    if "backend" in suites:
        from benchmarks import backend_bench

        print("== backends: one engine call, fixed ~400-token prompt ==")
        backend_bench.main([])
        print()
    if "agent" in suites:
        from benchmarks import agent_bench

        print("== operator: decisions along a flown trajectory, real strategy prompts ==")
        agent_bench.main([])
        print()
    if "decision" in suites:
        from benchmarks import decision_bench

        print("== decisions on one thread: today's path, llguidance, merged adapters, Q4_0 (PE1 E1-E4 I3) ==")
        decision_bench.main([])
        print()
    if "expert" in suites:
        from benchmarks import expert_bench

        print("== the mpc expert against the baselines, PE1 E1-E4 I3, 20 seeds, latency 0.5-1.5 s ==")
        expert_bench.main([])
        print()
    return 0
