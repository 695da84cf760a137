"""The report's statistics against distributions whose answers are known."""
import math

import numpy as np
import pytest

from comparison.reading.cells import avg_ci, fmt
from comparison.reading.findings import diff_text
from comparison.reading.stats import compare, detectable_difference, mean_interval, seeds_needed, wilson_interval


@pytest.mark.parametrize("n,low,high", [(10, 0.87, 0.95), (40, 0.91, 0.98)])
def test_bootstrap_interval_covers_the_true_mean_about_as_often_as_it_says(n, low, high):
    # the percentile-type bootstrap is known to run a little narrow at small n (~91% at n = 10)
    rng = np.random.default_rng(12)
    trials = 300
    hits, widths = 0, []
    for i in range(trials):
        x = rng.normal(100.0, 20.0, n)
        _, lo, hi = mean_interval(x, n_resamples=1999, seed=i)
        hits += lo <= 100.0 <= hi
        widths.append(hi - lo)
    assert low <= hits / trials <= high
    # and its width is the normal interval's, 2 * 1.96 * sigma / sqrt(n), to within the small-n shortfall
    assert np.mean(widths) == pytest.approx(2 * 1.96 * 20.0 / np.sqrt(n), rel=0.15)


def test_intervals_are_reproducible_and_degenerate_cases_are_points():
    x = [112.0, 95.3, 130.1, 101.7, 88.0]
    assert mean_interval(x) == mean_interval(x)
    assert mean_interval([5.0, 5.0, 5.0]) == (5.0, 5.0, 5.0)  # the same episode on every seed


def test_one_seed_a_scenario_has_no_interval_rather_than_a_zero_width_one():
    m, lo, hi = mean_interval([42.0])
    assert m == 42.0 and math.isnan(lo) and math.isnan(hi)
    m, lo, hi = mean_interval({"e1": [29.7], "e3": [32.4]})
    assert m == pytest.approx(31.05) and math.isnan(lo) and math.isnan(hi)
    c = compare({"e1": [29.7], "e3": [32.4]}, {"e1": [71.1], "e3": [72.5]})
    assert c.difference == pytest.approx(-40.75) and math.isnan(c.low) and math.isnan(c.high)
    assert 0 < c.p_value <= 1  # the permutation test still says how often chance does as well
    assert diff_text(c).startswith("-40.8 (1 seed on a side), p=")
    # one seed against a baseline that flies the same episode on every seed: the bootstrap would
    # resample neither side and print a zero-width interval (+198.4 to +198.4) as if it were certain
    one = compare({"e1": [183.7], "e2": [339.5]}, {"e1": [5.0, 5.0, 5.0], "e2": [5.0, 5.0, 5.0]})
    assert one.difference == pytest.approx(256.6) and math.isnan(one.low) and math.isnan(one.high)
    two = compare({"e1": [183.7, 150.2], "e2": [339.5]}, {"e1": [5.0, 5.0, 5.0], "e2": [5.0, 5.0, 5.0]})
    assert two.low < two.difference < two.high  # more than one seed somewhere on each side: an interval again
    assert fmt((lo, hi), "ci") == "-" and avg_ci(m, (lo, hi)) == f"{m:.1f} (1 seed)"


def test_wilson_interval_matches_published_values():
    # Wilson (1927); e.g. Newcombe (1998) table I: 0/10 -> 0-0.2775, 5/10 -> 0.2366-0.7634
    assert wilson_interval(0, 10)[1:] == pytest.approx((0.0, 0.2775), abs=1e-4)
    assert wilson_interval(5, 10)[1:] == pytest.approx((0.2366, 0.7634), abs=1e-4)
    assert wilson_interval(10, 10)[1:] == pytest.approx((0.7225, 1.0), abs=1e-4)


def test_seeds_needed_matches_cohens_table_and_inverts_the_detectable_difference():
    # Cohen (1988), two-sample t, alpha 0.05 two-sided, power 0.8: d = 0.2, 0.5, 0.8 -> n = 394, 64, 26
    assert seeds_needed(4.0, 20.0) == pytest.approx(394, abs=1)
    assert seeds_needed(10.0, 20.0) == pytest.approx(64, abs=1)
    assert seeds_needed(16.0, 20.0) == pytest.approx(26, abs=1)
    for n in (5, 10, 30):
        assert seeds_needed(detectable_difference(20.0, n) * 1.0001, 20.0) == n


def test_the_permutation_test_holds_its_level_and_finds_a_real_difference():
    rng = np.random.default_rng(3)
    null = [compare(rng.normal(0, 1, 10), rng.normal(0, 1, 10), n_resamples=999, seed=i).significant for i in range(200)]
    assert 0.01 <= np.mean(null) <= 0.10
    real = [compare(rng.normal(0, 1, 10), rng.normal(1.5, 1, 10), n_resamples=999, seed=i) for i in range(100)]
    assert np.mean([c.significant for c in real]) > 0.85  # the t-test's power here is 0.92
    assert np.mean([c.low <= -1.5 <= c.high for c in real]) > 0.85


def test_strata_keep_scenario_offsets_out_of_the_comparison():
    rng = np.random.default_rng(5)
    # two scenarios 500 m apart; a is worse by 3 m in both
    a = {"e1": rng.normal(103, 2, 10), "e4": rng.normal(603, 2, 10)}
    b = {"e1": rng.normal(100, 2, 10), "e4": rng.normal(600, 2, 10)}
    c = compare(a, b)
    assert c.difference == pytest.approx(np.mean([a[k].mean() - b[k].mean() for k in a]))
    assert c.significant and 0 < c.low < 3 < c.high < 6
    pooled = compare(np.concatenate(list(a.values())), np.concatenate(list(b.values())))
    assert not pooled.significant  # pooling lets the 500 m between scenarios swamp the 3 m
