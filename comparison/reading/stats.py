"""Intervals and tests for study tables: what a handful of seeds can and cannot say.

- `mean_interval`: the mean with a bootstrap 95% interval over seeds (BCa, scipy), from a fixed
  RNG seed so a report regenerates byte for byte; or the mean over scenarios of their means.
- `wilson_interval`: a rate (captures over episodes) with the Wilson score interval, which stays
  inside [0, 1] and is sensible at 0 of 10.
- `compare`: the difference of two means, its bootstrap interval and a permutation test's
  p-value; strata (scenarios) are kept apart, so an average over scenarios is compared as one.
- `seeds_needed` / `detectable_difference`: the two-sample power calculation from an observed
  spread (t-test approximation, 80% power at the 5% level by default).

At 5-10 seeds a bootstrap interval is a little narrower than its nominal level (about 91% at
n = 10 for normal data: tests/test_stats.py measures it); the report says so.
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats as st

__all__ = ["mean_interval", "wilson_interval", "compare", "Comparison", "seeds_needed", "detectable_difference",
           "RNG_SEED"]

RNG_SEED = 20240601  # every resampling in a report starts here: reports are reproducible
LEVEL = 0.95


def _mean_of_means(*samples: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.mean([x.mean(axis=axis) for x in samples], axis=0)


def mean_interval(values: Sequence[float] | Mapping[str, Sequence[float]], level: float = LEVEL,
                  n_resamples: int = 9999, seed: int = RNG_SEED) -> tuple[float, float, float]:
    """(mean, low, high): the BCa bootstrap interval of the mean. Given {stratum: values}, the mean
    of the strata's means, seeds resampled within each stratum. A sample with no spread has
    nothing to resample, so its interval is the value itself; one seed a stratum has measured no
    spread at all, so it has no interval (low and high are NaN)."""
    groups = [np.asarray(v, dtype=np.float64) for v in (values.values() if isinstance(values, Mapping) else [values])]
    groups = [g for g in groups if g.size]
    if not groups:
        return (math.nan, math.nan, math.nan)
    m = float(_mean_of_means(*groups))
    if all(g.size == 1 for g in groups):
        return (m, math.nan, math.nan)
    if all(g.size == 1 or np.ptp(g) == 0 for g in groups):
        return (m, m, m)
    groups = [g if g.size > 1 else np.repeat(g, 2) for g in groups]  # a lone value resamples to itself
    ci = None
    for method in ("BCa", "percentile"):  # BCa degenerates on near-constant data
        res = st.bootstrap(tuple(groups), _mean_of_means, confidence_level=level, n_resamples=n_resamples,
                           method=method, vectorized=True, rng=np.random.default_rng(seed))
        ci = (float(res.confidence_interval.low), float(res.confidence_interval.high))
        if all(math.isfinite(c) for c in ci):
            break
    return (m, *ci)


def wilson_interval(successes: int, n: int, level: float = LEVEL) -> tuple[float, float, float]:
    """(rate, low, high) of `successes` out of `n` (Wilson score interval)."""
    if n <= 0:
        return (math.nan, math.nan, math.nan)
    z = float(st.norm.ppf(0.5 + level / 2))
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (p, max(0.0, centre - half), min(1.0, centre + half))


@dataclass(frozen=True)
class Comparison:
    """a minus b (positive: a is farther from the evader, i.e. worse)."""

    difference: float
    low: float
    high: float
    p_value: float
    n_a: int
    n_b: int
    level: float = LEVEL

    @property
    def significant(self) -> bool:
        return self.p_value < 1 - self.level


def _strata(a: Sequence[float] | Mapping[str, Sequence[float]],
            b: Sequence[float] | Mapping[str, Sequence[float]]) -> list[tuple[np.ndarray, np.ndarray]]:
    if isinstance(a, Mapping) != isinstance(b, Mapping):
        raise TypeError("give both samples as sequences, or both as {stratum: values}")
    if not isinstance(a, Mapping):
        return [(np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64))]
    shared = [k for k in a if k in b and len(a[k]) and len(b[k])]
    return [(np.asarray(a[k], dtype=np.float64), np.asarray(b[k], dtype=np.float64)) for k in shared]


def compare(a: Sequence[float] | Mapping[str, Sequence[float]], b: Sequence[float] | Mapping[str, Sequence[float]],
            *, level: float = LEVEL, n_resamples: int = 9999, seed: int = RNG_SEED) -> Comparison:
    """Difference of means (averaged over strata when given as {stratum: values}), with a
    bootstrap interval (seeds resampled within each stratum; NaN when a side has one seed in every
    stratum) and a two-sided permutation test (labels shuffled within each stratum)."""
    strata = _strata(a, b)
    if not strata:
        raise ValueError("no stratum has values on both sides")
    diff = float(np.mean([x.mean() - y.mean() for x, y in strata]))
    rng = np.random.default_rng(seed)
    boot = np.zeros(n_resamples)
    perm = np.zeros(n_resamples)
    for x, y in strata:
        bx = x[rng.integers(x.size, size=(n_resamples, x.size))].mean(axis=1)
        by = y[rng.integers(y.size, size=(n_resamples, y.size))].mean(axis=1)
        boot += bx - by
        pooled = np.concatenate([x, y])
        order = np.argsort(rng.random((n_resamples, pooled.size)), axis=1)
        shuffled = pooled[order]
        perm += shuffled[:, :x.size].mean(axis=1) - shuffled[:, x.size:].mean(axis=1)
    boot /= len(strata)
    perm /= len(strata)
    alpha = 1 - level
    lo, hi = np.quantile(boot, [alpha / 2, 1 - alpha / 2])
    if all(x.size == 1 for x, _ in strata) or all(y.size == 1 for _, y in strata):
        # one seed in every stratum on a side: that side's spread is unmeasured, so the bootstrap
        # would resample the other side alone (a zero-width interval against a deterministic one)
        lo = hi = math.nan
    extreme = int(np.sum(np.abs(perm) >= abs(diff) - 1e-12))
    p = (extreme + 1) / (n_resamples + 1)
    return Comparison(diff, float(lo), float(hi), float(p), sum(x.size for x, _ in strata),
                      sum(y.size for _, y in strata), level)


def seeds_needed(difference: float, sd: float, *, level: float = LEVEL, power: float = 0.8) -> int:
    """Seeds per cell for a two-sample t-test to find `difference` with probability `power`."""
    if difference <= 0 or not math.isfinite(sd):
        raise ValueError("difference must be > 0 and sd finite")
    if sd == 0:
        return 2
    z = st.norm.ppf(1 - (1 - level) / 2) + st.norm.ppf(power)
    n = max(2, math.ceil(2 * (z * sd / difference) ** 2))
    for _ in range(50):  # t quantiles for the degrees of freedom of n a side
        df = 2 * n - 2
        t = st.t.ppf(1 - (1 - level) / 2, df) + st.t.ppf(power, df)
        n_new = max(2, math.ceil(2 * (t * sd / difference) ** 2))
        if n_new == n:
            break
        n = n_new
    return n


def detectable_difference(sd: float, n: int, *, level: float = LEVEL, power: float = 0.8) -> float:
    """The smallest difference of means `n` seeds a side find with probability `power`."""
    if n < 2:
        return math.inf
    df = 2 * n - 2
    t = st.t.ppf(1 - (1 - level) / 2, df) + st.t.ppf(power, df)
    return float(t * sd * math.sqrt(2.0 / n))
