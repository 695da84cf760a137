"""How well could a student that reads a tuned+discrete dataset's prompts fly? A learnability probe.

Trains a small classifier (an MLP over the numbers of each prompt, one softmax per axis) on
DIR/train.jsonl, reports its per-axis and exact accuracy on DIR/validation.jsonl, then flies it in
the model's place on PE1 E1-E4 I3 (held-out seeds, fixed latency) and prints each closest approach.
A dataset whose probe does not fly will not teach a language model to fly either; one whose probe
does says the information is in the prompt and the rest is the model's learning. Minutes on a CPU.

    python scripts/probe_imitation.py DIR [--seeds 2] [--latency 1000] [--epochs 1500]
"""
from __future__ import annotations

import argparse
import json
import re

import numpy as np
import torch

import sim
from agent.games.pe1 import prompts, run_episode
from agent.games.pe1.features import observe
from agent.decision import BODY, Command, OperatorDecision

KEYS = {"ft": ("backward", "none", "forward"), "rt": ("left", "none", "right"), "dt": ("up", "none", "down")}
SIGN = {"forward": 1, "backward": -1, "right": 1, "left": -1, "down": 1, "up": -1}
PATTERN = re.compile(r"t (\d+); d (\d+); you move (.*); closest in (\d+)s: d1 (\d+), evader (.*)")


def features(text: str) -> list[float]:
    """The prompt's numbers, signed by their words, scaled to order one."""
    m = PATTERN.fullmatch(text)
    if not m:
        raise ValueError(f"not a tuned+discrete observation: {text[:80]!r}")

    def worded(part: str) -> list[float]:
        return [SIGN[w] * float(x) for x, w in re.findall(r"(\d+(?:\.\d+)?) (\w+)", part)]

    t, d, t1, d1 = (float(m[i]) for i in (1, 2, 4, 5))
    return [t / 240, np.log1p(d) / 8, *(v / 20 for v in worded(m[3])), t1 / 100, np.log1p(d1) / 8, *worded(m[6])]


def load(path: str) -> tuple[torch.Tensor, torch.Tensor]:
    x, y = [], []
    for line in open(path, encoding="utf-8"):
        system, user, reply = json.loads(line)["messages"]
        keys = json.loads(reply["content"])
        x.append(features(user["content"]))
        y.append([KEYS[k].index(keys[k]) for k in KEYS])
    return torch.tensor(x, dtype=torch.float32), torch.tensor(y)


class ProbeStudent:
    """The classifier behind the operator interface, reading the very prompt the model would."""

    name = "probe"

    def __init__(self, net: torch.nn.Module) -> None:
        self.net, self.roll_deg = net, 37.0  # the loop sets the scenario's roll

    def reset(self) -> None:
        """Stateless."""

    def describe(self) -> dict:
        return {"policy": self.name}

    def decide(self, observation: np.ndarray) -> OperatorDecision:
        text = prompts.vessel_observation(observe(observation, 300.0, self.roll_deg))
        with torch.no_grad():
            k = self.net(torch.tensor([features(text)], dtype=torch.float32)).view(3, 3).argmax(-1).numpy()
        throttle = tuple(float(i - 1) for i in k)
        return OperatorDecision(command=Command(throttle, BODY), source="policy", latency_s=0.0,
                                action={"throttle": list(throttle), "frame": "body"})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--latency", default="1000")
    ap.add_argument("--epochs", type=int, default=1500)
    args = ap.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    x, y = load(f"{args.data}/train.jsonl")
    xv, yv = load(f"{args.data}/validation.jsonl")
    net = torch.nn.Sequential(torch.nn.Linear(x.shape[1], 64), torch.nn.ReLU(), torch.nn.Linear(64, 64), torch.nn.ReLU(),
                              torch.nn.Linear(64, 9))
    opt = torch.optim.Adam(net.parameters(), 1e-3, weight_decay=1e-4)
    for _ in range(args.epochs):  # full batch: a few thousand rows
        opt.zero_grad()
        torch.nn.functional.cross_entropy(net(x).view(-1, 3), y.view(-1)).backward()
        opt.step()
    with torch.no_grad():
        right = (net(xv).view(-1, 3, 3).argmax(-1) == yv).float()
    majority = [max(float((yv[:, a] == k).float().mean()) for k in range(3)) for a in range(3)]
    per_axis = [round(float(a), 3) for a in right.mean(0)]
    print(f"held-out accuracy per axis {per_axis} (majority {[round(m, 3) for m in majority]}), "
          f"all three {float(right.all(1).float().mean()):.3f}")
    student, distances = ProbeStudent(net.eval()), []
    for scenario in ("pe1_e1_i3", "pe1_e2_i3", "pe1_e3_i3", "pe1_e4_i3"):
        for seed in range(args.seeds):
            r = run_episode(sim.make(scenario), student, seed=seed, latency=args.latency)
            distances.append(r.closest_approach)
            print(f"{scenario} seed {seed}: closest approach {r.closest_approach:.1f} m", flush=True)
    print(f"average {np.mean(distances):.1f} m over {len(distances)} episodes")


if __name__ == "__main__":
    main()
