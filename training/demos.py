"""Expert demonstrations (and DAgger episodes) from randomised starts around the pe1 cases.

Episode i of a run with first seed S uses seed S + i (S >= `TRAINING_SEED_BASE`, so never an
evaluation seed): evader policy E = 1 + i mod 4 and base orbits I = 1 + (i div 4) mod 4, so every
evader rule meets every base case in turn. Its start is drawn from a generator seeded by the
episode seed, around the base case's KSPDG elements:

| what | drawn |
|---|---|
| orbit size | both semi-major axes times one factor, uniform 0.98-1.02 |
| eccentricity | each vessel: the case's + uniform -0.004..+0.004 (at least 0) |
| inclination | each vessel: the case's + uniform -0.5..+0.5 degrees (its absolute value) |
| phase | the pursuer's mean anomaly lead over the evader: the case's times 0.6-1.4, plus -0.0015..+0.0015 rad (about +-1.1 km); the evader's mean anomaly: the case's + -0.1..+0.1 rad |
| orientation | both ascending nodes turned by one angle, uniform 0-360 degrees (a rotation about Kerbin's axis: the same problem, other inertial directions) |

A draw is redrawn while the vessels start closer than 300 m or farther than 6 km, or the start
reproduces an exact I1-I4 case. The latency charged to each decision is fixed per episode,
uniform 500-1500 ms, and told to the expert (`set_episode`). Every transcript's header carries
all of it under `start` (elements, rotation, distance, latency), so the episode can be flown again.

DAgger (`student` given): the student operator flies; at every decision the expert plans from
the same observation and the command the student left held, and its action is recorded as the
decision's `label`, which the dataset builder trains on.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from training.holdout import TRAINING_SEED_BASE, is_exact_case
from agent import transcript as tr
from agent.decision import COAST
from agent.loop import run_episode
from agent.transcript import to_json_line
from backends.secrets import redact
from sim.kepler import elements_to_state
from sim.scenarios import INITIAL_ORBITS, lookup
import sim

DISTANCE_RANGE_M = (300.0, 6000.0)
LATENCY_RANGE_MS = (500.0, 1500.0)


@dataclass(frozen=True)
class Start:
    """A randomised start: which rules, which orbits (KSP elements), how it was drawn."""

    evader_policy: int
    base_case: int
    pursuer_elements: tuple[float, ...]
    evader_elements: tuple[float, ...]
    rotation_deg: float
    latency_ms: float
    seed: int

    @property
    def scenario(self) -> str:
        return f"pe1_e{self.evader_policy}_i{self.base_case}"

    def states(self) -> tuple[np.ndarray, np.ndarray]:
        """Pursuer and evader [r, v] (6 numbers each), rotated by `rotation_deg` about Kerbin's axis."""

        out = []
        for el in (self.pursuer_elements, self.evader_elements):
            el = list(el)
            el[4] = (el[4] + self.rotation_deg) % 360.0
            r, v = elements_to_state(*el)
            out.append(np.concatenate([r, v]))
        return out[0], out[1]

    def distance(self) -> float:
        p, e = self.states()
        return float(np.linalg.norm(e[:3] - p[:3]))

    def header(self) -> dict[str, Any]:
        """What the transcript header records under `start`."""
        return {"randomised": True, "generator": "training.demos", "base_case": f"I{self.base_case}",
                "evader_policy": f"E{self.evader_policy}", "pursuer_elements": list(self.pursuer_elements),
                "evader_elements": list(self.evader_elements), "elements": "sma m, ecc, inc deg, lpe deg, lan deg, mna rad",
                "rotation_deg": self.rotation_deg, "distance_m": round(self.distance(), 2),
                "latency_ms": self.latency_ms}


def draw_start(index: int, seed: int) -> Start:
    """The start of episode `index` (rules and base case by index, orbits drawn from `seed`)."""
    return draw_around(f"pe1_e{1 + index % 4}_i{1 + (index // 4) % 4}", seed)


def draw_around(scenario: str, seed: int) -> Start:
    """A randomised start around `scenario`'s orbits, with its evader rules, drawn from `seed`."""

    if seed < TRAINING_SEED_BASE:
        raise ValueError(f"seed {seed} is an evaluation seed; training episodes use seeds >= {TRAINING_SEED_BASE}")
    sc = lookup(scenario)
    policy, case = sc.evader_policy, sc.initial_orbits
    p0, e0, _ = INITIAL_ORBITS[case]
    rng = np.random.default_rng(seed)
    while True:
        size = rng.uniform(0.98, 1.02)
        lead = (p0.mna - e0.mna) * rng.uniform(0.6, 1.4) + rng.uniform(-0.0015, 0.0015)
        e_mna = e0.mna + rng.uniform(-0.1, 0.1)
        pursuer = (p0.sma * size, max(0.0, p0.ecc + rng.uniform(-0.004, 0.004)), abs(p0.inc_deg + rng.uniform(-0.5, 0.5)),
                   p0.lpe_deg, p0.lan_deg, (e_mna + lead) % (2 * np.pi))
        evader = (e0.sma * size, max(0.0, e0.ecc + rng.uniform(-0.004, 0.004)), abs(e0.inc_deg + rng.uniform(-0.5, 0.5)),
                  e0.lpe_deg, e0.lan_deg, e_mna % (2 * np.pi))
        start = Start(policy, case, tuple(map(float, pursuer)), tuple(map(float, evader)),
                      float(rng.uniform(0.0, 360.0)), float(round(rng.uniform(*LATENCY_RANGE_MS))), seed)
        if DISTANCE_RANGE_M[0] <= start.distance() <= DISTANCE_RANGE_M[1] and not is_exact_case(
                list(start.pursuer_elements), list(start.evader_elements), start.rotation_deg):
            return start


class Labelled:
    """DAgger: the student flies, the expert labels every state the student visits."""

    def __init__(self, student: Any, expert: Any) -> None:
        self.student, self.expert = student, expert
        self.name = student.name
        self._measured = False

    def set_episode(self, **conditions: Any) -> None:
        for op in (self.student, self.expert):
            if hasattr(op, "set_episode"):
                op.set_episode(**conditions)
        # measured or calibrated: the delay before an answer acts is about the student's own time
        self._measured = str(conditions.get("latency")).strip().lower() in ("measured", "calibrated")

    def reset(self) -> None:
        self.student.reset()
        self.expert.reset()

    def describe(self) -> dict[str, Any]:
        return {**self.student.describe(), "labelled_by": self.expert.describe()}

    def decide(self, observation: np.ndarray) -> Any:
        decision = self.student.decide(observation)
        if self._measured and hasattr(self.expert, "latency"):
            self.expert.latency = decision.latency_s  # the delay before an answer acts is the student's
        label = self.expert.decide(observation)
        decision.label = label.action
        held = decision.command or COAST  # what the loop holds next (a failed reply coasts)
        if hasattr(self.expert, "hold"):
            self.expert.hold(held.throttle, held.ref_frame)
        return decision


def _complete(path: Path) -> bool:
    """True when a transcript ends with its result (a killed episode is flown again)."""

    try:
        return any(r.get("type") == "result" for r in tr.read(path))
    except (OSError, ValueError):
        return False


def generate(out: str | Path, episodes: int, *, expert: Any, student: Any = None, first_seed: int = TRAINING_SEED_BASE,
             interval: float = 5.0, latency: str | None = None, episode_timeout: float | None = None,
             on_episode: Any = None) -> dict[str, Any]:
    """Fly `episodes` episodes into `out/episodes/`; resumable (finished transcripts are kept).

    `latency` None charges each episode its drawn fixed latency; any loop latency spec overrides it
    (e.g. "measured" for a DAgger student, so its own thinking time passes in the world).
    """
    if episodes < 1:
        raise ValueError(f"episodes must be at least 1, got {episodes}")
    folder = Path(out) / "episodes"
    folder.mkdir(parents=True, exist_ok=True)
    operator = Labelled(student, expert) if student is not None else expert
    flown, kept, started = 0, 0, time.perf_counter()
    for i in range(episodes):
        seed = first_seed + i
        path = folder / f"episode_{seed}.jsonl"
        if path.exists() and _complete(path):
            kept += 1
            continue
        path.unlink(missing_ok=True)
        start = draw_start(i, seed)
        p, e = start.states()
        charge = latency if latency is not None else start.latency_ms
        env = sim.make(start.scenario, **({"episode_timeout": episode_timeout} if episode_timeout else {}))
        result = run_episode(env, operator, seed=seed, interval=interval, latency=charge,
                             transcript=path, scenario=start.scenario,
                             options={"pursuer_state": p, "evader_state": e},
                             header={"start": start.header(), "purpose": "dagger" if student is not None else "demo"})
        row = {"episode": i, "seed": seed, "scenario": start.scenario, "transcript": str(path.relative_to(out)),
               **{k: getattr(result, k) for k in ("closest_approach", "captured", "decisions", "failures", "mission_time")}}
        with open(Path(out) / "demos.jsonl", "a", encoding="utf-8") as f:
            f.write(to_json_line(row))
        flown += 1
        if on_episode:
            on_episode(row)
    summary = {"episodes": episodes, "flown": flown, "kept": kept, "wall_s": time.perf_counter() - started}

    (Path(out) / "demos.json").write_text(redact(json.dumps({**summary, "first_seed": first_seed,
                                                             "expert": expert.describe(),
                                                             "student": student.describe() if student else None},
                                                            indent=2)))
    return summary
