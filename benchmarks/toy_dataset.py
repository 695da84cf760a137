"""A small chat dataset in the issue-10 format, flown by the `predictive` baseline (tests and development).

The real datasets come from `agent dataset build` (the `mpc` expert); this one only has to have
the same shape: one system + one user (the compact observation) + the assistant reply exactly as
the apply_throttle grammar emits it, split by episode. Run as a script to write one:
`python -m benchmarks.toy_dataset OUT_DIR [--seeds N]`. The training benchmark and the training
tests both use it (it lives here, not in tests/, so no library or benchmark code reads from tests/).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

import sim
from agent.games.pe1 import prompts
from agent.games.pe1.features import observe
from agent.loop import run_episode
from agent.games.pe1.policies import make_policy
from grammars import ThrottleAction, action_format

# agent.games.pe1.prompts.TUNED_SYSTEM once the `tuned` strategy lands; a stand-in of the same length until then
SYSTEM = getattr(prompts, "TUNED_SYSTEM", "Pilot the pursuer to capture the evader. Reply with apply_throttle.")


class _Recorder:
    """Wraps a policy; keeps each decision's observation and the throttle it chose."""

    def __init__(self, policy: Any) -> None:
        self.policy, self.name, self.rows = policy, policy.name, []

    def reset(self) -> None:
        self.policy.reset()

    def describe(self) -> dict[str, Any]:
        return self.policy.describe()

    def decide(self, observation: np.ndarray):
        decision = self.policy.decide(observation)
        self.rows.append((observation, decision.command.throttle))
        return decision


def episode_examples(scenario: str, seed: int) -> list[dict[str, Any]]:
    """One predictive episode as chat examples (latency 1 s charged, a decision every 5 s)."""
    fmt = action_format("apply_throttle")
    rec = _Recorder(make_policy("predictive"))
    run_episode(sim.make(scenario), rec, seed=seed, latency=1000.0)
    return [{"messages": [{"role": "system", "content": SYSTEM},
                          {"role": "user", "content": prompts.compact_observation(observe(obs))},
                          {"role": "assistant", "content": fmt.serialise(ThrottleAction(tuple(throttle)))}]}
            for obs, throttle in rec.rows]


def write_dataset(out: str | Path, *, scenarios: tuple[str, ...] = ("pe1_e1_i3", "pe1_e4_i3"), seeds: int = 2,
                  validation_seeds: int = 1) -> Path:
    """train.jsonl / validation.jsonl / manifest.json in `out`; validation episodes use other seeds."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    counts = {}
    for split, seed_range in (("train", range(seeds)), ("validation", range(100, 100 + validation_seeds))):
        rows = [ex for sc in scenarios for s in seed_range for ex in episode_examples(sc, s)]
        with open(out / f"{split}.jsonl", "w") as f:
            for ex in rows:
                f.write(json.dumps(ex) + "\n")
        counts[split] = len(rows)
    (out / "manifest.json").write_text(json.dumps({
        "strategy": "tuned", "action_format": "apply_throttle", "sources": ["predictive baseline (toy)"],
        "examples": counts, "scenarios": list(scenarios)}, indent=2))
    return out


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out")
    p.add_argument("--seeds", type=int, default=2)
    p.add_argument("--scenarios", default="pe1_e1_i3,pe1_e4_i3")
    a = p.parse_args()
    d = write_dataset(a.out, scenarios=tuple(a.scenarios.split(",")), seeds=a.seeds)
    print(json.loads((d / "manifest.json").read_text())["examples"])
