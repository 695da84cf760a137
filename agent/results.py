"""`EpisodeResult`: one flown episode as data, KSPDG's metrics plus what the operator cost.

Results are plain data so the CLI's table, `result.json`, the comparison's `results.jsonl` and
later fine-tuning all read the same record. The named fields are pe1's metrics (NaN for the other
games); `metrics` holds every number of the episode's final `info`, whatever the game.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from sim.pe1.kernel import INFO_KEYS as METRICS  # KSPDG's metric names, as the simulator reports them


@dataclass
class EpisodeResult:
    """Metrics of one episode; latencies in seconds, fuel in kg, distances in metres.

    `closest_approach` (and its time, speed, fuel) and `weighted_score` are KSPDG's figures, sampled
    at the end of every step the loop flew (its `action_duration`), which is what the published
    results report; the `_continuous` ones are the minimum over the whole trajectory.
    """

    scenario: str
    seed: int | None
    operator: str
    closest_approach: float
    closest_approach_time: float
    closest_approach_speed: float
    closest_approach_pursuer_fuel_usage: float
    pursuer_fuel_usage: float
    evader_fuel_usage: float
    weighted_score: float
    closest_approach_continuous: float
    closest_approach_continuous_time: float
    closest_approach_continuous_speed: float
    closest_approach_continuous_pursuer_fuel_usage: float
    weighted_score_continuous: float
    mission_time: float
    captured: bool
    decisions: int
    failures: int
    fewshot_decisions: int
    failure_reasons: dict[str, int]
    latency_mean: float
    latency_p50: float
    latency_p95: float
    latency_max: float
    charged_latency_total: float
    prompt_tokens: int
    cached_tokens: int
    completion_tokens: int
    wall_time: float
    info: dict[str, Any] = field(default_factory=dict)
    forced_tokens: int = 0
    latency_fit: dict[str, Any] | None = None  # predicted vs measured latency, when a cost model was given
    # mission time charged per model decision (the latency mode's figure: measured, calibrated, fixed),
    # beside the measured latency_* above; None in records made before they were kept
    charged_latency_p50: float | None = None
    charged_latency_p95: float | None = None
    charged_latency_max: float | None = None
    metrics: dict[str, float] = field(default_factory=dict)  # the final info's numbers, by KSPDG key

    @property
    def failure_rate(self) -> float:
        """Failed replies over model decisions (hand-written replies are not the model's)."""
        asked = self.decisions - self.fewshot_decisions
        return self.failures / asked if asked else 0.0

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict, with the failure rate written in."""
        out = asdict(self)
        out["failure_rate"] = self.failure_rate
        return out


def failure_kind(error: str) -> str:
    """A short, countable reason: the text before the first colon, e.g. `no function call`."""
    return error.split(":", 1)[0].strip()[:80] or "unknown"


def summarise(*, scenario: str, seed: int | None, operator: str, info: dict[str, Any], mission_time: float,
              captured: bool, decisions: list[Any], charged: list[float], wall_time: float,
              extra: dict[str, Any] | None = None, latency_fit: dict[str, Any] | None = None) -> EpisodeResult:
    """Build the result from the final env info and the operator's decisions."""
    asked = [d for d in decisions if d.source != "fewshot"]  # hand-written replies cost no thinking
    lat = np.array([d.latency_s for d in asked] or [0.0])
    cost = np.array([c for c, d in zip(charged, decisions) if d.source != "fewshot"] or [0.0])
    reasons = Counter(failure_kind(d.error) for d in decisions if d.error)
    return EpisodeResult(
        scenario=scenario, seed=seed, operator=operator,
        **{k: float(info.get(k, float("nan"))) for k in METRICS},
        mission_time=float(mission_time), captured=bool(captured),
        decisions=len(decisions), failures=sum(d.command is None for d in decisions),
        fewshot_decisions=sum(d.source == "fewshot" for d in decisions),
        failure_reasons=dict(reasons),
        latency_mean=float(lat.mean()), latency_p50=float(np.percentile(lat, 50)),
        latency_p95=float(np.percentile(lat, 95)), latency_max=float(lat.max()),
        charged_latency_total=float(sum(charged)),
        prompt_tokens=sum(d.prompt_tokens for d in decisions),
        cached_tokens=sum(d.cached_tokens for d in decisions),
        completion_tokens=sum(d.completion_tokens for d in decisions),
        wall_time=float(wall_time), info=dict(extra or {}),
        forced_tokens=sum(getattr(d, "forced_tokens", 0) for d in decisions), latency_fit=latency_fit,
        charged_latency_p50=float(np.percentile(cost, 50)), charged_latency_p95=float(np.percentile(cost, 95)),
        charged_latency_max=float(cost.max()),
        metrics={k: float(v) for k, v in info.items() if isinstance(v, (int, float, np.number, np.bool_))},
    )
