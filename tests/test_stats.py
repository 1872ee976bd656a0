"""fv_sb3.analysis.stats on inputs with known answers: IQM, stratified bootstrap CIs, probability of improvement."""

from __future__ import annotations

import numpy as np
import pytest

from fv_sb3.analysis import stats


def test_iqm_of_known_array_is_mean_of_middle_half():
    assert stats.iqm(np.arange(100.0)) == pytest.approx(49.5)  # mean of 25..74
    # outliers in the outer quartiles do not move it
    x = np.array([-1e6, 1, 2, 3, 4, 5, 6, 1e6])
    assert stats.iqm(x) == pytest.approx(3.5)


def test_iqm_pools_strata():
    assert stats.iqm([np.arange(50.0), np.arange(50.0, 100.0)]) == pytest.approx(49.5)
    assert stats.iqm(np.arange(100.0).reshape(10, 10)) == pytest.approx(49.5)


def test_bootstrap_ci_contains_true_value_and_narrows_with_n():
    rng = np.random.default_rng(0)
    widths = []
    for n in (10, 100, 1000):
        strata = [rng.normal(3.0, 1.0, size=n) for _ in range(5)]
        lo, hi = stats.stratified_bootstrap_ci(strata, reps=500, seed=1)
        assert lo < 3.0 < hi
        widths.append(hi - lo)
    assert widths[0] > widths[1] > widths[2]
    assert widths[2] < 0.1


def test_bootstrap_ci_captures_seed_to_seed_variance():
    # two seeds far apart, tight episodes: resampling the seeds must widen the interval past both means
    strata = [np.full(10, 0.0) + np.linspace(-0.01, 0.01, 10), np.full(10, 10.0) + np.linspace(-0.01, 0.01, 10)]
    lo, hi = stats.stratified_bootstrap_ci(strata, statistic=np.mean, reps=500, seed=0)
    assert lo < 0.1 and hi > 9.9


def test_bootstrap_ci_of_constant_is_the_constant_and_is_reproducible():
    assert stats.stratified_bootstrap_ci(np.full(30, -6693.21), reps=100) == pytest.approx((-6693.21, -6693.21))
    x = np.random.default_rng(3).normal(size=40)
    assert stats.stratified_bootstrap_ci(x, reps=200, seed=7) == stats.stratified_bootstrap_ci(x, reps=200, seed=7)


def test_probability_of_improvement_dominated_identical_reversed():
    a, b = np.arange(10.0) + 100, np.arange(10.0)
    assert stats.probability_of_improvement(a, b) == 1.0
    assert stats.probability_of_improvement(b, a) == 0.0
    assert stats.probability_of_improvement(b, b.copy()) == 0.5
    # ties count one half
    assert stats.probability_of_improvement(np.array([1.0, 2.0]), np.array([1.0, 1.0])) == pytest.approx(0.75)


def test_fast_poi_matches_rliable():
    rng = np.random.default_rng(0)
    x, y = rng.integers(0, 5, 37).astype(float), rng.integers(0, 5, 23).astype(float)
    assert stats._poi_fast(x, y) == pytest.approx(stats.probability_of_improvement(x, y))


def test_poi_ci_and_verdicts():
    rng = np.random.default_rng(0)
    a, b = [rng.normal(10, 1, 20) for _ in range(3)], [rng.normal(0, 1, 20) for _ in range(3)]
    lo, hi = stats.poi_ci(a, b, reps=300)
    assert lo > 0.9
    same = [rng.normal(0, 1, 20) for _ in range(3)]
    c = stats.compare({"mappo": same, "ippo": [s + 0.0 for s in same], "onboard": b}, "mappo", reps=300)
    assert c["poi"]["ippo"]["poi"] == 0.5
    assert "do not separate" in c["poi"]["ippo"]["verdict"]
    assert set(c["iqm"]) == {"mappo", "ippo", "onboard"}
    d = stats.compare({"mappo": a, "ippo": b}, "mappo", reps=300)
    assert d["poi"]["ippo"]["verdict"].startswith("mappo improves on ippo")
    e = stats.compare({"mappo": b, "ippo": a}, "mappo", reps=300)
    assert e["poi"]["ippo"]["verdict"].startswith("ippo improves on mappo")


def test_bad_inputs_are_refused():
    with pytest.raises(ValueError, match="confidence"):
        stats.stratified_bootstrap_ci(np.arange(5.0), confidence=1.5)
    with pytest.raises(ValueError, match="stratum"):
        stats.as_strata([np.array([])])
