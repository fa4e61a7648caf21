"""The statistics every report uses, on :mod:`scipy.stats`: t-intervals, paired differences, Welch's
test, Wilson intervals, (block-)bootstrap intervals, the interquartile mean and the probability of
improvement.

One place, so that an evaluation, the cooperation tables, the faithfulness suite and a sweep's
report state their uncertainty the same way. Torch-free (numpy and scipy only).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy import stats

from .._checks import check_int

#: The confidence level of every interval in the package's reports.
CONFIDENCE = 0.95


def _finite(values, name: str) -> np.ndarray:
    x = np.asarray(values, dtype=np.float64).reshape(-1)
    if not np.isfinite(x).all():
        raise ValueError(f"{name} must be finite numbers, got {values!r}")
    return x


def t_quantile(df: int, confidence: float = CONFIDENCE) -> float:
    """The two-sided ``confidence`` quantile of Student's t with ``df`` degrees of freedom.

    Example:
        >>> round(t_quantile(1), 3), round(t_quantile(30), 3), round(t_quantile(120), 3)
        (12.706, 2.042, 1.98)
    """
    if df < 1:
        raise ValueError(f"df must be >= 1, got {df}")
    return float(stats.t.ppf(0.5 + confidence / 2, df))


def mean_ci(values: Sequence[float], confidence: float = CONFIDENCE) -> dict[str, Any]:
    """Mean, sample sd and t-interval of ``values`` (``ci95`` is ``None`` for fewer than 2).

    Example:
        >>> r = mean_ci([1.0, 2.0, 3.0])
        >>> r["n"], r["mean"], r["sd"], [round(x, 3) for x in r["ci95"]]
        (3, 2.0, 1.0, [-0.484, 4.484])
        >>> mean_ci([5.0])["ci95"] is None
        True
    """
    x = _finite(values, "values")
    n = len(x)
    if n == 0:
        return {"n": 0, "mean": None, "sd": None, "ci95": None}
    mean = float(x.mean())
    if n < 2:
        return {"n": 1, "mean": mean, "sd": None, "ci95": None}
    sd = float(x.std(ddof=1))
    half = t_quantile(n - 1, confidence) * sd / math.sqrt(n)
    return {"n": n, "mean": mean, "sd": sd, "ci95": [mean - half, mean + half]}


def t_interval(values: Sequence[float], confidence: float = CONFIDENCE) -> tuple[float, float]:
    """The t-interval of the mean of ``values`` (at least 2); ``(mean, mean)`` when they are all equal.

    Example:
        >>> [round(x, 3) for x in t_interval([1.0, 2.0, 3.0])]
        [-0.484, 4.484]
    """
    r = mean_ci(values, confidence)
    if r["ci95"] is None:
        raise ValueError(f"a t-interval needs at least 2 values, got {r['n']}")
    return tuple(r["ci95"])


def paired_difference(a: dict[int, float], b: dict[int, float]) -> dict[str, Any]:
    """``a - b`` paired by seed (the seeds both have), with its t-interval.

    Example:
        >>> d = paired_difference({0: -1.6, 1: -1.7, 2: -1.5}, {0: -1.8, 1: -1.8, 2: -1.9, 3: -2.0})
        >>> d["seeds"], round(d["mean"], 3), [round(x, 3) for x in d["ci95"]]
        ([0, 1, 2], 0.233, [-0.146, 0.613])
    """
    seeds = sorted(set(a) & set(b))
    per_seed = {s: a[s] - b[s] for s in seeds}
    return {"seeds": seeds, "per_seed": {str(s): v for s, v in per_seed.items()}, **mean_ci(list(per_seed.values()))}


def welch_test(a: Sequence[float], b: Sequence[float]) -> dict[str, Any]:
    """Welch's two-sample t-test of ``mean(a) == mean(b)`` (unequal variances): t, df and p.

    ``None`` entries when either side has fewer than 2 values or both have no spread.

    Example:
        >>> r = welch_test([1.0, 2.0, 3.0, 4.0], [3.0, 4.0, 5.0, 6.0])
        >>> round(r["t"], 3), round(r["df"], 1), round(r["p"], 3)
        (-2.191, 6.0, 0.071)
    """
    x, y = _finite(a, "a"), _finite(b, "b")
    if len(x) < 2 or len(y) < 2 or (x.std() == 0 and y.std() == 0):
        return {"t": None, "df": None, "p": None}
    r = stats.ttest_ind(x, y, equal_var=False)
    return {"t": float(r.statistic), "df": float(r.df), "p": float(r.pvalue)}


def wilson_interval(successes: int, trials: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion; ``(0, 1)`` for 0 trials.

    Unlike the normal approximation it stays inside ``[0, 1]`` and is not degenerate at 0 or
    ``trials`` successes, which matters here: a cede rate is often near 0 or 1 with few conflicts.

    Example:
        >>> [round(x, 4) for x in wilson_interval(0, 10)]
        [0.0, 0.2775]
        >>> [round(x, 4) for x in wilson_interval(5, 10)]
        [0.2366, 0.7634]
    """
    successes = check_int(successes, "successes", 0)
    trials = check_int(trials, "trials", 0)
    if successes > trials:
        raise ValueError(f"successes={successes} exceeds trials={trials}")
    if trials == 0:
        return (0.0, 1.0)
    ci = stats.binomtest(successes, trials).proportion_ci(confidence, method="wilson")
    # The bounds at 0 and ``trials`` successes are exactly 0 and 1; say so instead of 0.9999999999999999.
    low = 0.0 if successes == 0 else float(ci.low)
    high = 1.0 if successes == trials else float(ci.high)
    return (low, high)


def bootstrap_ratio_ci(sums: Sequence[float], sizes: Sequence[float], *, resamples: int = 2000, seed: int = 0,
                       confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Percentile-bootstrap interval of ``sum(sums) / sum(sizes)`` resampling whole blocks.

    A block bootstrap of a mean: block ``k`` holds ``sizes[k]`` correlated values summing to
    ``sums[k]`` (the states of one episode, say); blocks are resampled with replacement
    (:func:`scipy.stats.bootstrap`, paired, ``seed`` for its generator).

    Example:
        >>> lo, hi = bootstrap_ratio_ci([1.0, 2.0, 3.0, 4.0], [2, 2, 2, 2])
        >>> 0.5 <= lo < 1.25 < hi <= 2.0
        True
    """
    s, z = _finite(sums, "sums"), _finite(sizes, "sizes")
    if len(s) != len(z) or len(s) < 2:
        raise ValueError(f"need at least 2 blocks with one size each, got {len(s)} sums and {len(z)} sizes")
    r = stats.bootstrap((s, z), lambda a, b, axis=-1: a.sum(axis) / b.sum(axis), paired=True, vectorized=True,
                        n_resamples=resamples, method="percentile", confidence_level=confidence,
                        rng=np.random.default_rng(seed))
    return float(r.confidence_interval.low), float(r.confidence_interval.high)


def iqm(values: Sequence[float]) -> float:
    """The interquartile mean (the mean of the middle 50%, :func:`scipy.stats.trim_mean` at 0.25):
    robust to one outlying run, and less noisy than the median with few runs (Agarwal et al. 2021).

    Example:
        >>> iqm([0.0, 1.0, 2.0, 3.0, 100.0, 4.0, 5.0, 6.0])
        3.5
    """
    x = _finite(values, "values")
    if len(x) == 0:
        raise ValueError("iqm of no values")
    return float(stats.trim_mean(x, 0.25))


def bootstrap_ci(values: Sequence[float], statistic=np.mean, *, resamples: int = 5000, seed: int = 0,
                 confidence: float = CONFIDENCE) -> tuple[float, float] | None:
    """Percentile-bootstrap interval of ``statistic(values)`` (e.g. :func:`iqm` over seeds); ``None``
    for fewer than 2 values or no spread.

    Example:
        >>> lo, hi = bootstrap_ci([1.0, 2.0, 3.0, 4.0, 5.0], iqm)
        >>> 1.0 <= lo <= 3.0 <= hi <= 5.0
        True
    """
    x = _finite(values, "values")
    if len(x) < 2 or x.std() == 0:
        return None
    r = stats.bootstrap((x,), lambda a, axis=-1: np.apply_along_axis(statistic, axis, a), vectorized=True,
                        n_resamples=resamples, method="percentile", confidence_level=confidence,
                        rng=np.random.default_rng(seed))
    return float(r.confidence_interval.low), float(r.confidence_interval.high)


def probability_of_improvement(a: Sequence[float], b: Sequence[float]) -> float:
    """P(X > Y) for X drawn from ``a`` and Y from ``b`` (ties count one half): the Mann-Whitney U
    statistic over ``len(a) * len(b)``, as rliable's probability of improvement for one task.

    Example:
        >>> probability_of_improvement([3.0, 4.0], [1.0, 2.0]), probability_of_improvement([1.0], [1.0])
        (1.0, 0.5)
    """
    x, y = _finite(a, "a"), _finite(b, "b")
    if len(x) == 0 or len(y) == 0:
        raise ValueError("probability of improvement needs values on both sides")
    return float(stats.mannwhitneyu(x, y, alternative="two-sided").statistic / (len(x) * len(y)))


# -- power of the paired t-test: how many seeds a difference needs ---------------------------------


def paired_power(sd: float, n: int, delta: float, alpha: float = 1 - CONFIDENCE) -> float:
    """Power of the two-sided paired t-test at level ``alpha`` to detect a true mean difference
    ``delta`` with ``n`` pairs whose differences have standard deviation ``sd`` (noncentral t).

    Example:
        >>> round(paired_power(sd=1.0, n=10, delta=1.0), 3)
        0.803
    """
    if n < 2:
        return 0.0
    if sd <= 0:
        return 1.0 if delta != 0 else alpha
    df, crit = n - 1, t_quantile(n - 1, 1 - alpha)
    nc = abs(delta) * math.sqrt(n) / sd
    # P(|T| > crit) for T = (Z + nc) / sqrt(V / df), V ~ chi2(df): integrated over V, because
    # scipy's noncentral t returns NaN far in its tail (df = 1 needs nc ~ 40 for power 0.8).
    from scipy.integrate import quad

    def given(v: float) -> float:
        c = crit * math.sqrt(v / df)
        return (stats.norm.sf(c - nc) + stats.norm.cdf(-c - nc)) * stats.chi2.pdf(v, df)

    return float(min(1.0, quad(given, 0, math.inf, limit=200)[0]))


def min_detectable_difference(sd: float, n: int, power: float = 0.8, alpha: float = 1 - CONFIDENCE) -> float | None:
    """The smallest true difference the paired t-test detects with ``power`` at ``n`` pairs
    (``None`` below 2 pairs); with ``sd = 0`` every difference is detected.

    Example:
        >>> round(min_detectable_difference(sd=1.0, n=10), 3)
        0.996
    """
    if n < 2:
        return None
    if sd <= 0:
        return 0.0
    from scipy.optimize import brentq

    return float(brentq(lambda d: paired_power(sd, n, d, alpha) - power, 1e-12 * sd, 1000 * sd, xtol=1e-9 * sd))


def seeds_needed(sd: float, delta: float, power: float = 0.8, alpha: float = 1 - CONFIDENCE,
                 most: int = 10_000) -> int | None:
    """The fewest pairs (seeds) with which the paired t-test detects ``delta`` with ``power``, given
    differences of standard deviation ``sd``; ``None`` if ``delta`` is 0 or more than ``most`` are needed.

    Example:
        >>> seeds_needed(sd=1.0, delta=1.0), seeds_needed(sd=1.0, delta=0.0)
        (10, None)
    """
    if delta == 0:
        return None
    if sd <= 0:
        return 2
    n = 2
    while paired_power(sd, n, delta, alpha) < power:
        n = n + 1 if n < 64 else int(n * 1.1) + 1  # powers rise monotonically in n
        if n > most:
            return None
    while n > 2 and paired_power(sd, n - 1, delta, alpha) >= power:  # the coarse steps above 64
        n -= 1
    return n
