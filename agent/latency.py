"""Calibrated latency: the mission time a decision costs, predicted from its token counts.

Why: charging wall time (`latency = "measured"`) makes an episode depend on whatever else the
machine was doing, so a study cannot be rerun and models cannot be ranked. A `CostModel` is fitted
once per model, compute profile and machine, on real decisions (`agent.calibration`), and
stored as JSON with the machine, the load and the fit. Each decision is then charged

    predicted = sum_i coefficient_i * feature_i          (see FEATURES; milliseconds)
    charged   = predicted * exp(r)                        r drawn from the calibration's residuals

with `r` drawn by an RNG seeded with the episode's seed. The charge is a function of the
decision's token counts and the seed only, so an episode is the same run after run, on any
machine; the residual keeps the spread of real timing, so seeds still differ as real runs do
(at temperature 0 it is the only thing a seed varies on PE1 E1, E3 and E4).
"""
from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from backends.secrets import redact

__all__ = ["FEATURES", "CostModel", "features", "fit", "load", "error_stats", "JITTER_STREAM", "Latency", "LATENCY_MODES"]

LATENCY_MODES = ("measured", "calibrated", "none")


@dataclass(frozen=True)
class Latency:
    """A latency setting, parsed in one place for every reader (`agent run --latency`, a study
    profile's `latency`, the control loop's charge, an expert that plans with it): `mode` is
    "measured" (wall time), "calibrated" (a `CostModel`'s prediction), "none" or "fixed" (`ms`)."""

    mode: str
    ms: float | None = None

    @classmethod
    def parse(cls, spec: "str | float | Latency | None") -> "Latency":
        """`measured` | `calibrated` | `none` | FIXED_MS (any case, a number or its text); None is
        "none". Anything else is a ValueError saying what is allowed."""
        if isinstance(spec, Latency):
            return spec
        if spec is None:
            return cls("none")
        if isinstance(spec, str) and spec.strip().lower() in LATENCY_MODES:
            return cls(spec.strip().lower())
        try:
            ms = float(spec)
        except (TypeError, ValueError):
            raise ValueError(f"latency {spec!r} is not valid; use 'measured', 'calibrated', 'none' "
                             "or milliseconds, e.g. 500") from None
        if not math.isfinite(ms) or ms < 0:
            raise ValueError(f"latency {spec!r} must be a finite number of milliseconds >= 0")
        return cls("fixed", ms)

    @property
    def value(self) -> str | float:
        """The normalised setting: the mode's name, or the fixed milliseconds as a float."""
        return self.ms if self.mode == "fixed" else self.mode

    @property
    def known_s(self) -> float | None:
        """Seconds each decision costs when known in advance ("none" 0, fixed ms / 1000), else None."""
        if self.mode == "none":
            return 0.0
        return self.ms / 1000.0 if self.mode == "fixed" else None

    def without_model(self) -> "Latency":
        """What an operator that asks no model is charged: a baseline under calibrated latency has
        no model calls to predict, so it counts as none; every other setting is kept."""
        return Latency("none") if self.mode == "calibrated" else self

    def charger(self, cost_model: "CostModel | None" = None, seed: int | None = None) -> Callable[[Any], float]:
        """The charge function: decision -> seconds of mission time; `calibrated` needs a cost model."""
        if self.mode == "none":
            return lambda d: 0.0
        if self.mode == "measured":
            return lambda d: float(d.latency_s)
        if self.mode == "calibrated":
            if cost_model is None:
                raise ValueError("latency 'calibrated' needs a cost model: pass cost_model= (agent.latency.load(FILE)), "
                                 "or use 'measured'")
            return cost_model.charger(seed)
        ms = self.ms
        return lambda d: ms / 1000.0


FORMAT = "llm-spacecraft-operator/cost-model"
VERSION = 1
JITTER_STREAM = 0x1A7E  # second word of the jitter RNG's seed: the episode seed is the first

# What a decision costs, in the units the coefficients multiply (one row per model call):
FEATURES = (
    "call",               # 1 per call: fixed overhead (template, tokenising, sampling setup)
    "new_prompt_tokens",  # prompt tokens not in the KV cache: evaluated in batches
    "sampled_tokens",     # tokens chosen by the model: one forward pass each
    "forced_tokens",      # tokens the grammar forced: appended to the next pass without sampling
    "attention_kpos",     # sum over evaluated tokens of the context they attend to, in thousands
)


def features(d: Any) -> np.ndarray:
    """The FEATURES of one decision: a `Decision`, an `OperatorDecision` or a dict with their token counts."""
    def count(name: str) -> int:
        return int((d.get(name) if isinstance(d, Mapping) else getattr(d, name, 0)) or 0)

    prompt, cached, forced = count("prompt_tokens"), count("cached_tokens"), count("forced_tokens")
    sampled = max(count("completion_tokens") - forced, 0)
    new = max(prompt - cached, 0)
    generated = sampled + forced
    attention = (new * (cached + new / 2.0) + generated * (prompt + generated / 2.0)) / 1000.0
    return np.array([1.0, new, sampled, forced, attention], dtype=np.float64)


def error_stats(measured_s: Sequence[float], predicted_s: Sequence[float]) -> dict[str, float | int]:
    """Median and worst error of predictions, absolute (ms) and relative to the measurement."""
    m = np.asarray(measured_s, dtype=np.float64)
    p = np.asarray(predicted_s, dtype=np.float64)
    if m.size == 0:
        return {"n": 0}
    err = np.abs(p - m)
    rel = err / np.maximum(m, 1e-9)
    return {"n": int(m.size), "median_abs_error_ms": float(np.median(err) * 1000),
            "worst_abs_error_ms": float(err.max() * 1000), "median_rel_error": float(np.median(rel)),
            "worst_rel_error": float(rel.max()), "measured_mean_ms": float(m.mean() * 1000),
            "predicted_mean_ms": float(p.mean() * 1000)}


@dataclass
class CostModel:
    """Milliseconds per unit of each feature, the calibration's residuals, and where it was measured."""

    model: str
    coefficients_ms: dict[str, float]
    residuals: list[float]  # log(measured / predicted) of the calibration decisions
    profile: dict[str, Any] = field(default_factory=dict)
    clock: str = "wall"  # what was measured: "wall" or "thread_cpu" (a 1-thread model's compute time)
    machine: dict[str, Any] = field(default_factory=dict)
    fit: dict[str, Any] = field(default_factory=dict)
    samples: list[dict[str, Any]] = field(default_factory=list)
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        missing = [f for f in FEATURES if f not in self.coefficients_ms]
        if missing:
            raise ValueError(f"cost model for {self.model!r} lacks coefficient(s) {', '.join(missing)}")
        self._w = np.array([float(self.coefficients_ms[f]) for f in FEATURES]) / 1000.0
        self._r = np.asarray(self.residuals, dtype=np.float64)

    def predict(self, decision: Any) -> float:
        """Seconds the decision is predicted to take (no residual)."""
        return max(float(features(decision) @ self._w), 0.0)

    def charger(self, seed: int | None) -> Callable[[Any], float]:
        """The charge function of one episode: model decisions get predicted * exp(drawn residual);
        decisions that asked no model (hand-written replies, baselines) cost nothing."""
        rng = np.random.default_rng(None if seed is None else [int(seed), JITTER_STREAM])
        residuals = self._r if self._r.size else np.zeros(1)

        def charge(decision: Any) -> float:
            if getattr(decision, "source", "model") != "model":
                return 0.0
            return self.predict(decision) * math.exp(float(residuals[rng.integers(residuals.size)]))

        return charge

    # --- files ----------------------------------------------------------------------------------
    def to_dict(self, *, samples: bool = True) -> dict[str, Any]:
        return {"format": FORMAT, "version": VERSION, "model": self.model, "profile": self.profile,
                "clock": self.clock, "features": list(FEATURES), "coefficients_ms": self.coefficients_ms,
                "fit": self.fit, "machine": self.machine, "meta": self.meta, "residuals": self.residuals,
                **({"samples": self.samples} if samples else {})}

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = "<cost model>") -> "CostModel":
        if data.get("format") != FORMAT:
            raise ValueError(f"{where} is not a cost model file (format {data.get('format')!r}); "
                             "make one with `agent compare` on a calibrated study or `agent run --latency calibrated`")
        if int(data.get("version", 0)) > VERSION:
            raise ValueError(f"{where} is cost-model version {data['version']}; this code reads up to {VERSION}: update it")
        if list(data.get("features", [])) != list(FEATURES):
            raise ValueError(f"{where} was fitted on features {data.get('features')}, this code uses {list(FEATURES)}; "
                             "recalibrate (delete the file and run again)")
        return cls(model=data["model"], coefficients_ms=dict(data["coefficients_ms"]),
                   residuals=[float(r) for r in data.get("residuals", [])], profile=dict(data.get("profile", {})),
                   clock=data.get("clock", "wall"), machine=dict(data.get("machine", {})),
                   fit=dict(data.get("fit", {})), samples=list(data.get("samples", [])), meta=dict(data.get("meta", {})))

    def save(self, path: str | Path) -> Path:
        """Write the JSON atomically (a killed calibration leaves no half file)."""
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        tmp = p.with_name(p.name + ".partial")

        tmp.write_text(redact(json.dumps(self.to_dict(), indent=1)) + "\n")  # a calibration file is written: no keys
        tmp.replace(p)
        return p

    def digest(self) -> str:
        """Identity of the charging rule (coefficients and residuals), for results records."""
        text = json.dumps({"c": self.coefficients_ms, "r": self.residuals}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def describe(self) -> str:
        c = self.coefficients_ms
        return (f"{c['call']:.0f} ms a call + {c['new_prompt_tokens']:.2f} ms a new prompt token + "
                f"{c['sampled_tokens']:.1f} ms a sampled token + {c['forced_tokens']:.1f} ms a forced token + "
                f"{c['attention_kpos']:.3f} ms per thousand attended positions")


def load(path: str | Path) -> CostModel:
    """A stored cost model; a missing or foreign file is a ValueError naming it and the fix."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"no cost model at {p}; run a calibration (`agent compare` with latency = \"calibrated\" "
                         "or `agent run --latency calibrated`) or give --cost-model FILE")
    try:
        data = json.loads(p.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{p} is not JSON ({exc}); delete it to recalibrate") from None
    return CostModel.from_dict(data, str(p))


def fit(samples: Sequence[dict[str, Any]], *, model: str, clock: str = "wall",
        groups: Sequence[Any] | None = None, **info: Any) -> CostModel:
    """Least squares with non-negative coefficients (a token never saves time) on calibration samples.

    Each sample holds the four token counts and the measured seconds under `clock` (`wall_s` or
    `cpu_s`). `groups` (e.g. the calibration leg of each sample) adds a leave-one-group-out check:
    how well a fit without a leg predicts that leg.
    """
    from scipy.optimize import nnls

    key = "cpu_s" if clock == "thread_cpu" else "wall_s"
    X = np.array([features(s) for s in samples])
    y = np.array([float(s[key]) for s in samples]) * 1000.0
    if len(y) < len(FEATURES) + 2:
        raise ValueError(f"{len(y)} calibration decisions cannot fit {len(FEATURES)} coefficients; calibrate longer")
    w, _ = nnls(X, y)
    pred = X @ w
    residuals = np.log(np.maximum(y, 1e-6) / np.maximum(pred, 1e-6))
    ss_res = float(((y - pred) ** 2).sum())
    ss_tot = float(((y - y.mean()) ** 2).sum())
    fit_stats: dict[str, Any] = {"in_sample": error_stats(y / 1000, pred / 1000),
                                 "r2": 1.0 - ss_res / ss_tot if ss_tot > 0 else 1.0}
    if groups is not None:
        g = np.asarray(groups)
        held: dict[str, Any] = {}
        for name in dict.fromkeys(groups):
            out = g == name
            if out.all() or (~out).sum() < len(FEATURES) + 2:
                continue
            w_out, _ = nnls(X[~out], y[~out])
            held[str(name)] = error_stats(y[out] / 1000, (X[out] @ w_out) / 1000)
        fit_stats["held_out"] = held
    coefficients = {f: float(v) for f, v in zip(FEATURES, w)}
    return CostModel(model=model, coefficients_ms=coefficients, residuals=[round(float(r), 6) for r in residuals],
                     clock=clock, fit=fit_stats, samples=list(samples), **info)

