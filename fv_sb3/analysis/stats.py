"""Statistics the paper lacks: IQM, stratified bootstrap confidence intervals, probability of improvement.

Following Agarwal et al. (2021), "Deep RL at the Edge of the Statistical Precipice" (the ``rliable``
library). The point estimates come from ``rliable.metrics`` (``aggregate_iqm``,
``probability_of_improvement``); ``rliable.library``'s bootstrap does not import with the installed
``arch`` / ``pandas`` pair, so the bootstrap is written here in numpy, with the same percentile method.

Data layout. A method's scores are a list of **strata**, one array per training seed holding that
seed's evaluation-episode scores (a heuristic has one stratum: its 30 episodes). Two sources of
noise matter: which training seeds were drawn and which episodes. :func:`stratified_bootstrap_ci`
therefore resamples in two stages: seeds with replacement, then, within each drawn seed (a stratum),
its episodes with replacement. With one stratum this is the ordinary bootstrap over episodes.

- :func:`iqm`: interquartile mean (25% trimmed mean) of all episode scores pooled.
- :func:`probability_of_improvement`: P(X > Y) + 0.5 P(X = Y) for an episode score X of one method and
  Y of the other (the Mann-Whitney U statistic over all pairs, rliable's definition with one task):
  1 when every X beats every Y, 0.5 for identical samples.
- :func:`compare`: everything for one metric and a set of methods, plus a plain verdict.
- :func:`bootstrap_ci` and :func:`bootstrap_diff_ci`: the ordinary percentile bootstrap over one level
  (e.g. a run's mean KPI per training seed), of a statistic and of a difference of means.
- :func:`t_interval`: mean and Student-t interval over seeds, point by point (the learning curves' bands).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
from scipy.stats import trim_mean

__all__ = [
    "as_strata",
    "bootstrap_ci",
    "bootstrap_diff_ci",
    "compare",
    "iqm_along",
    "iqm",
    "probability_of_improvement",
    "stratified_bootstrap_ci",
    "poi_ci",
    "separation_verdict",
    "t_interval",
]

Strata = Sequence[np.ndarray]


def as_strata(scores: Any) -> list[np.ndarray]:
    """Normalise ``scores`` to a list of 1-D float arrays (a 1-D input is one stratum, a 2-D one a stratum per row)."""
    if isinstance(scores, np.ndarray) or (isinstance(scores, Sequence) and scores and np.isscalar(scores[0])):
        arr = np.asarray(scores, dtype=float)
        if arr.ndim == 1:
            return [arr]
        if arr.ndim == 2:
            return [row for row in arr]
        raise ValueError(f"scores must be 1-D or 2-D, got shape {arr.shape}")
    out = [np.asarray(s, dtype=float).ravel() for s in scores]
    if not out or any(s.size == 0 for s in out):
        raise ValueError("scores need at least one stratum, each with at least one value")
    return out


def iqm(scores: Any) -> float:
    """Interquartile mean of all scores pooled (rliable's ``aggregate_iqm``: scipy's 25% trimmed mean)."""
    from rliable import metrics

    pooled = np.concatenate(as_strata(scores))
    return float(metrics.aggregate_iqm(pooled.reshape(-1, 1)))


def probability_of_improvement(x: Any, y: Any) -> float:
    """P(X > Y) + 0.5 P(X = Y) over every pair of pooled scores (rliable's ``probability_of_improvement``, one task)."""
    from rliable import metrics

    xs = np.concatenate(as_strata(x)).reshape(-1, 1)
    ys = np.concatenate(as_strata(y)).reshape(-1, 1)
    return float(metrics.probability_of_improvement(xs, ys))


def _poi_fast(x: np.ndarray, y: np.ndarray) -> float:
    """Vectorised P(X > Y) + 0.5 P(X = Y), equal to :func:`probability_of_improvement` (used inside the bootstrap)."""
    diff = x[:, None] - y[None, :]
    return float((np.count_nonzero(diff > 0) + 0.5 * np.count_nonzero(diff == 0)) / diff.size)


def _resample(strata: Strata, rng: np.random.Generator) -> np.ndarray:
    """One two-stage draw: strata with replacement, then values within each drawn stratum with replacement."""
    k = len(strata)
    picks = rng.integers(0, k, size=k) if k > 1 else np.zeros(1, dtype=int)
    parts = []
    for i in picks:
        s = strata[int(i)]
        parts.append(s[rng.integers(0, s.size, size=s.size)])
    return np.concatenate(parts)


def stratified_bootstrap_ci(
    scores: Any,
    statistic: Callable[[np.ndarray], float] | None = None,
    reps: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> tuple[float, float]:
    """Percentile confidence interval of ``statistic`` (default: IQM) by the two-stage stratified bootstrap.

    :param scores: strata (see :func:`as_strata`): one array of episode scores per training seed
    :param statistic: maps the pooled resampled scores to a number
    :param reps: bootstrap replications
    :param confidence: coverage of the interval
    :param seed: seed of the resampling generator (results are reproducible)
    :return: ``(low, high)``
    """
    if not 0 < confidence < 1:
        raise ValueError(f"confidence={confidence!r} must be in (0, 1)")
    strata = as_strata(scores)
    stat = statistic or (lambda v: float(_trim_mean(v)))
    rng = np.random.default_rng(seed)
    draws = np.array([stat(_resample(strata, rng)) for _ in range(int(reps))])
    a = (1 - confidence) / 2
    return float(np.quantile(draws, a)), float(np.quantile(draws, 1 - a))


def t_interval(values: Any, confidence: float = 0.95) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean and Student-t confidence interval over the first axis (seeds), for each point of the others.

    :param values: ``seeds x ...`` (e.g. seeds x evaluations)
    :return: ``(mean, low, high)``; with one seed the interval is the mean itself
    """
    from scipy import stats as sps

    x = np.asarray(values, dtype=float)
    n = x.shape[0]
    mean = x.mean(axis=0)
    if n < 2:
        return mean, mean.copy(), mean.copy()
    half = sps.t.ppf(0.5 + confidence / 2, n - 1) * x.std(axis=0, ddof=1) / math.sqrt(n)
    return mean, mean - half, mean + half


def _trim_mean(v: np.ndarray) -> float:
    """``scipy.stats.trim_mean(v, 0.25)`` of a 1-D sample, by the same operations (a partition around the cuts,
    then the mean of the middle) without scipy's per-call argument handling: the bootstrap calls it per replication."""
    n = v.size
    if n == 0:
        return float("nan")
    low = int(0.25 * n)
    return float(np.partition(v, (low, n - low - 1))[low:n - low].mean())


# The suite keeps its own bootstrap because ``rliable.library`` does not import with current ``arch`` / ``pandas``.


def _tails(confidence: float) -> list[float]:
    """The percentiles bounding a central interval of ``confidence`` (0.95 -> 2.5, 97.5)."""
    if not 0 < confidence < 1:
        raise ValueError(f"confidence={confidence!r} must be in (0, 1)")
    tail = round(50 * (1 - confidence), 10)
    return [tail, 100 - tail]


def iqm_along(values: np.ndarray, axis: int = -1) -> np.ndarray:
    """Interquartile mean (25% trimmed mean) along ``axis``: the vectorised IQM for :func:`bootstrap_ci`."""
    return trim_mean(values, 0.25, axis=axis)


def bootstrap_ci(
    values: Any,
    statistic: Callable[..., Any] = np.mean,
    reps: int = 10_000,
    confidence: float = 0.95,
    seed: int | np.random.Generator = 0,
) -> tuple[float, float]:
    """Percentile confidence interval of ``statistic`` over ``values`` (one level: values drawn with replacement).

    The ``reps`` resamples are drawn at once as a ``(reps, n)`` index matrix, and ``statistic`` is
    vectorised: it is called once as ``statistic(resamples, axis=1)`` (``np.mean``, ``np.median``,
    :func:`iqm_along`).

    :param values: one score per unit (e.g. a training run's mean over its episodes)
    :param seed: seed of the resampling generator, or a generator to draw from (several intervals
        from one generator in turn are reproducible as a whole)
    :return: ``(low, high)``
    """
    tails = _tails(confidence)
    x = np.asarray(values, dtype=float).ravel()
    if x.size == 0:
        raise ValueError("bootstrap_ci needs at least one value")
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, x.size, size=(int(reps), x.size))
    low, high = np.percentile(np.asarray(statistic(x[idx], axis=1), dtype=float), tails)
    return float(low), float(high)


def bootstrap_diff_ci(
    a: Any,
    b: Any,
    reps: int = 10_000,
    confidence: float = 0.95,
    seed: int | np.random.Generator = 0,
) -> tuple[float, float]:
    """Percentile confidence interval of ``mean(a) - mean(b)``, each sample resampled with replacement on its own.

    :param seed: seed of the resampling generator, or a generator to draw from (see :func:`bootstrap_ci`)
    :return: ``(low, high)``
    """
    tails = _tails(confidence)
    xa, xb = np.asarray(a, dtype=float).ravel(), np.asarray(b, dtype=float).ravel()
    if xa.size == 0 or xb.size == 0:
        raise ValueError("bootstrap_diff_ci needs at least one value in each sample")
    rng = np.random.default_rng(seed)
    diffs = [rng.choice(xa, xa.size).mean() - rng.choice(xb, xb.size).mean() for _ in range(int(reps))]
    low, high = np.percentile(diffs, tails)
    return float(low), float(high)


def poi_ci(x: Any, y: Any, reps: int = 2000, confidence: float = 0.95, seed: int = 0) -> tuple[float, float]:
    """Percentile CI of :func:`probability_of_improvement`, each method resampled by its own two-stage bootstrap."""
    sx, sy = as_strata(x), as_strata(y)
    rng = np.random.default_rng(seed)
    draws = np.array([_poi_fast(_resample(sx, rng), _resample(sy, rng)) for _ in range(int(reps))])
    a = (1 - confidence) / 2
    return float(np.quantile(draws, a)), float(np.quantile(draws, 1 - a))


def separation_verdict(a: str, b: str, poi: float, ci: tuple[float, float]) -> str:
    """Plain words: does ``a`` beat ``b``, lose, or are they within noise (the PoI CI contains 0.5)?"""
    lo, hi = ci
    if lo > 0.5:
        return f"{a} improves on {b} (P = {poi:.2f}, 95% CI {lo:.2f}-{hi:.2f} excludes 0.5)"
    if hi < 0.5:
        return f"{b} improves on {a} (P({a} > {b}) = {poi:.2f}, 95% CI {lo:.2f}-{hi:.2f} excludes 0.5)"
    return f"{a} and {b} do not separate (P = {poi:.2f}, 95% CI {lo:.2f}-{hi:.2f} contains 0.5)"


def compare(
    scores: Mapping[str, Any],
    reference: str,
    reps: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> dict[str, Any]:
    """IQM with CI for every method, and P(``reference`` improves on each other method) with CI.

    :param scores: method -> strata of scores (one array per training seed)
    :param reference: the method compared to every other (MAPPO in the ablation)
    :return: ``{"iqm": {m: {"iqm", "low", "high", "mean", "n"}}, "poi": {m: {"poi", "low", "high", "verdict"}}}``
    """
    out: dict[str, Any] = {"iqm": {}, "poi": {}, "reps": reps, "confidence": confidence}
    for i, (name, s) in enumerate(scores.items()):
        strata = as_strata(s)
        lo, hi = stratified_bootstrap_ci(strata, reps=reps, confidence=confidence, seed=seed + i)
        pooled = np.concatenate(strata)
        out["iqm"][name] = {"iqm": iqm(strata), "low": lo, "high": hi, "mean": float(pooled.mean()),
                            "n": int(pooled.size), "strata": len(strata)}
    if reference in scores:
        for i, (name, s) in enumerate(scores.items()):
            if name == reference:
                continue
            p = probability_of_improvement(scores[reference], s)
            ci = poi_ci(scores[reference], s, reps=reps, confidence=confidence, seed=seed + 1000 + i)
            out["poi"][name] = {"poi": p, "low": ci[0], "high": ci[1],
                                "verdict": separation_verdict(reference, name, p, ci)}
    return out
