"""Simulator speed on this machine (what ``make bench`` reports for ``sim/``), beside its targets.

* single env: a 240 s PE1_E1_I3 episode under the naive policy (full throttle toward the evader,
  body-frame ``[1, 0, 0, 1]`` every 1 s), reset included: real-time factor (simulated / wall time);
* batched: N = 1024 PE1_E1_I3 episodes in lockstep under the same policy, simulated seconds
  (summed over episodes) per wall second, with 1 s steps (the target's case) and with 10 s steps;
* ``sim.predict.closest_approach`` over a 300 s horizon: wall time per call, one state and a batch;
* the other games, under the same naive policy and against the same targets: LBG1_LG1_I2 (three
  vessels, the Guard's three-phase pursuit active) and SB1_E1_I3 (pe1's kernel plus the Sun and the
  reward), single env and 1,024 in lockstep.

Each figure is the best of several repeats, after a warm-up that loads (or compiles) the numba
kernels, so it measures the simulator and not a neighbour's load on the two shared cores.

    python -m benchmarks.sim_bench
"""

from __future__ import annotations

import time
from typing import Any, Callable

import numpy as np


def _best(fn: Callable[[], Any], repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _single_episode(env) -> None:
    env.reset(seed=0)
    step = env.step
    action = [1.0, 0.0, 0.0, 1.0]
    while True:
        _, _, term, trunc, _ = step(action)
        if term or trunc:
            return


def run(repeats: int = 7) -> list[dict[str, Any]]:
    """Measure; one row per figure: name, measured, unit, target (and better: higher/lower, ok)."""
    import sim
    from sim.predict import closest_approach

    rows: list[dict[str, Any]] = []

    def row(name: str, measured: float, unit: str, target: float, better: str) -> None:
        ok = measured >= target if better == "higher" else measured <= target
        rows.append({"name": name, "measured": measured, "unit": unit, "target": target, "better": better, "ok": ok})

    # single env
    env = sim.make("pe1_e1_i3")
    _single_episode(env)  # warm-up
    wall = _best(lambda: _single_episode(env), repeats)
    row("single env PE1_E1_I3, naive, 1 s steps, 240 s episode: real-time factor", 240.0 / wall, "x", 10_000.0, "higher")
    row("single env: wall time per step", wall / 240.0 * 1e6, "us", 100.0, "lower")

    # batched
    n = 1024
    for dt, label in ((1.0, "1 s steps"), (10.0, "10 s steps")):
        venv = sim.make_vec("pe1_e1_i3", num_envs=n)
        acts = np.tile([1.0, 0.0, 0.0, dt], (n, 1))
        venv.reset(seed=0)
        venv.step(acts)  # warm-up
        k = int(round(120.0 / dt))  # half an episode per repeat: no autoresets inside the timing

        def batch() -> None:
            venv.reset(seed=0)
            for _ in range(k):
                venv.step(acts)

        wall = _best(batch, max(3, repeats // 2))
        row(f"batched N={n} PE1_E1_I3, naive, {label}: simulated s per wall s", n * k * dt / wall, "sim s/s", 1_000_000.0, "higher")

    # the other games: lady-bandit-guard with the LG1 Guard, sun-blocking
    for name in ("lbg1_lg1_i2", "sb1_e1_i3"):
        label = name.upper()
        env = sim.make(name)
        _single_episode(env)
        wall = _best(lambda: _single_episode(env), repeats)
        steps = 240.0 - env.scenario.start_time
        row(f"single env {label}, naive, 1 s steps, 240 s episode: real-time factor", steps / wall, "x", 10_000.0, "higher")
        for dt in (1.0, 10.0):
            venv = sim.make_vec(name, num_envs=n)
            acts = np.tile([1.0, 0.0, 0.0, dt], (n, 1))
            venv.reset(seed=0)
            venv.step(acts)
            k = int(round(120.0 / dt))

            def batch() -> None:
                venv.reset(seed=0)
                for _ in range(k):
                    venv.step(acts)

            wall = _best(batch, max(3, repeats // 2))
            row(f"batched N={n} {label}, naive, {dt:g} s steps: simulated s per wall s", n * k * dt / wall, "sim s/s",
                1_000_000.0, "higher")

    # prediction
    o, _ = sim.make("pe1_e1_i4").reset()
    args = (o[3:6], o[6:9], o[9:12], o[12:15])
    closest_approach(*args)  # warm-up
    calls = 200
    wall = _best(lambda: [closest_approach(*args) for _ in range(calls)], repeats)
    row("closest_approach over 300 s, one state: time per call", wall / calls * 1e3, "ms", 1.0, "lower")
    rng = np.random.default_rng(0)
    batch_args = tuple(a + rng.normal(0.0, 1.0, (1024, 3)) for a in args)
    closest_approach(*batch_args)
    wall = _best(lambda: closest_approach(*batch_args), repeats)
    row("closest_approach over 300 s, batch of 1024: time per state", wall / 1024 * 1e3, "ms", 1.0, "lower")
    return rows


def format_table(rows: list[dict[str, Any]]) -> str:
    """The rows as a fixed-width text table with the target beside each figure."""
    w = max(len(r["name"]) for r in rows)
    lines = [f"{'benchmark':<{w}}  {'measured':>14}  {'target':>16}  ok", "-" * (w + 40)]
    for r in rows:
        sign = ">=" if r["better"] == "higher" else "<="
        lines.append(
            f"{r['name']:<{w}}  {r['measured']:>10,.4g} {r['unit']:<3}  {sign} {r['target']:>9,.4g} {r['unit']:<3}  {'yes' if r['ok'] else 'NO'}"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    print(format_table(run()))
