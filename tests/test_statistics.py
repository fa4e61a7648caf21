"""The statistics module against scipy/numpy done by hand, and on the cases reports meet."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from torchrl_actor_attn.evaluation.statistics import (
    bootstrap_ci,
    bootstrap_ratio_ci,
    iqm,
    mean_ci,
    paired_difference,
    probability_of_improvement,
    t_interval,
    t_quantile,
    welch_test,
    wilson_interval,
)


def test_t_quantiles_match_a_statistics_table():
    # Student's t 97.5% quantiles (any printed table) and their limit, the normal 1.96.
    table = {1: 12.706, 2: 4.303, 10: 2.228, 30: 2.042}
    assert all(round(t_quantile(df), 3) == q for df, q in table.items())
    assert all(t_quantile(d) > t_quantile(d + 1) for d in range(1, 40))
    assert abs(t_quantile(100_000) - 1.96) < 1e-3
    with pytest.raises(ValueError, match="df must be >= 1"):
        t_quantile(0)


def test_mean_ci_and_paired_difference_against_numpy():
    x = [-1.7, -1.55, -1.9, -1.62]
    r = mean_ci(x)
    half = stats.t.ppf(0.975, 3) * np.std(x, ddof=1) / 2
    assert r["n"] == 4 and r["mean"] == pytest.approx(np.mean(x)) and r["sd"] == pytest.approx(np.std(x, ddof=1))
    assert r["ci95"] == pytest.approx([np.mean(x) - half, np.mean(x) + half])
    a, b = {0: -1.6, 1: -1.7, 2: -1.8}, {1: -1.9, 2: -1.85, 0: -2.0, 5: -3.0}
    d = paired_difference(a, b)
    diffs = [0.4, 0.2, 0.05]
    assert d["seeds"] == [0, 1, 2] and d["per_seed"] == pytest.approx({"0": 0.4, "1": 0.2, "2": 0.05})
    half = stats.t.ppf(0.975, 2) * np.std(diffs, ddof=1) / np.sqrt(3)
    assert d["ci95"] == pytest.approx([np.mean(diffs) - half, np.mean(diffs) + half])
    # Pairing cancels a seed effect both variants share: b = a - 0.3 + a seed-dependent offset of 0.
    shifted = paired_difference({s: v + 0.1 * s for s, v in a.items()}, {s: v - 0.3 + 0.1 * s for s, v in a.items()})
    assert shifted["mean"] == pytest.approx(0.3) and shifted["ci95"] == pytest.approx([0.3, 0.3])
    assert mean_ci([]) == {"n": 0, "mean": None, "sd": None, "ci95": None}




def test_t_interval_needs_two_values_and_refuses_nan():
    assert t_interval([2.0, 2.0]) == (2.0, 2.0)
    with pytest.raises(ValueError, match="at least 2 values"):
        t_interval([1.0])
    with pytest.raises(ValueError, match="finite"):
        mean_ci([1.0, float("nan")])


def test_welch_test_matches_the_formula():
    a, b = [1.0, 2.0, 4.0, 7.0], [3.0, 3.5, 5.0, 6.5, 9.0]
    va, vb = np.var(a, ddof=1) / 4, np.var(b, ddof=1) / 5
    t = (np.mean(a) - np.mean(b)) / np.sqrt(va + vb)
    df = (va + vb) ** 2 / (va**2 / 3 + vb**2 / 4)
    r = welch_test(a, b)
    assert r["t"] == pytest.approx(t) and r["df"] == pytest.approx(df)
    assert r["p"] == pytest.approx(2 * stats.t.sf(abs(t), df))
    assert welch_test([1.0], [2.0, 3.0]) == {"t": None, "df": None, "p": None}


def test_wilson_interval_matches_the_score_formula():
    z = stats.norm.ppf(0.975)
    for k, n in [(1, 10), (5, 10), (9, 10), (3, 40)]:
        p = k / n
        centre = (p + z * z / (2 * n)) / (1 + z * z / n)
        half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
        assert wilson_interval(k, n) == pytest.approx((centre - half, centre + half))
    assert wilson_interval(0, 10)[0] == 0.0 and wilson_interval(10, 10)[1] == 1.0
    assert wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError, match="exceeds trials"):
        wilson_interval(3, 2)


def test_block_bootstrap_is_wider_for_correlated_blocks_and_reproducible():
    rng = np.random.default_rng(0)
    # 20 blocks of 25 values: a per-block offset makes the values within a block correlated.
    values = (rng.normal(size=(20, 1)) + 0.1 * rng.normal(size=(20, 25))).reshape(-1)
    blocks = values.reshape(20, 25)
    lo, hi = bootstrap_ratio_ci(blocks.sum(1), [25] * 20, seed=1)
    naive_lo, naive_hi = bootstrap_ratio_ci(values, [1] * len(values), seed=1)
    assert lo < values.mean() < hi and (hi - lo) > 3 * (naive_hi - naive_lo)
    assert bootstrap_ratio_ci(blocks.sum(1), [25] * 20, seed=1) == (lo, hi)
    with pytest.raises(ValueError, match="at least 2 blocks"):
        bootstrap_ratio_ci([1.0], [1.0])


def test_iqm_bootstrap_and_probability_of_improvement():
    assert iqm([1.0, 2.0, 3.0, 4.0]) == pytest.approx(2.5)
    assert iqm([-100.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 100.0]) == pytest.approx(3.5)  # outliers trimmed
    lo, hi = bootstrap_ci([1.0, 2.0, 3.0, 4.0, 5.0, 6.0], iqm, seed=0)
    assert lo <= iqm([1.0, 2.0, 3.0, 4.0, 5.0, 6.0]) <= hi
    assert bootstrap_ci([1.0]) is None and bootstrap_ci([2.0, 2.0]) is None
    assert probability_of_improvement([3.0, 4.0], [1.0, 2.0]) == 1.0
    assert probability_of_improvement([1.0, 2.0], [3.0, 4.0]) == 0.0
    # Ties count one half: P = (1 + 0.5 + 0 + 0.5) / 4
    assert probability_of_improvement([2.0, 1.0], [1.0, 2.0]) == pytest.approx(0.5)


def test_paired_power_matches_a_simulation_and_the_seed_count_inverts_it():
    from torchrl_actor_attn.evaluation.statistics import (
        min_detectable_difference,
        paired_power,
        seeds_needed,
    )

    rng = np.random.default_rng(0)
    sd, n, delta = 0.1, 6, 0.12
    diffs = rng.normal(delta, sd, size=(20_000, n))
    t = diffs.mean(1) / (diffs.std(1, ddof=1) / np.sqrt(n))
    simulated = np.mean(np.abs(t) > stats.t.ppf(0.975, n - 1))
    assert paired_power(sd, n, delta) == pytest.approx(simulated, abs=0.01)
    assert paired_power(1.0, 10, 1.0) == pytest.approx(0.8031, abs=5e-4)  # G*Power's paired t, d = 1
    needed = seeds_needed(sd, 0.07)
    assert paired_power(sd, needed, 0.07) >= 0.8 > paired_power(sd, needed - 1, 0.07)
    mde = min_detectable_difference(sd, needed)
    assert mde <= 0.07 < min_detectable_difference(sd, needed - 1)
    assert min_detectable_difference(sd, 1) is None and seeds_needed(sd, 0.0) is None
