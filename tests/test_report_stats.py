"""Report statistics: per-run metrics, bootstrap CIs, paired tests and the verdict rules."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pandas as pd
import pytest
import scipy.stats

from hrl_trpo.report import stats


def curves(returns: dict[tuple[str, int], list[float]]) -> pd.DataFrame:
    return pd.DataFrame(
        [
            {"run_dir": f"{m}{s}", "method": m, "seed": s, "iteration": i, "return_mean": r}
            for (m, s), rs in returns.items()
            for i, r in enumerate(rs)
        ]
    )


def test_run_metrics_by_hand() -> None:
    r = {("a", 0): [0, 1, 5, 2, 8, 9, 9, 9, 9, 10, 11, 12], ("a", 1): [0] * 12}
    out = stats.run_metrics(curves(r), last_fraction=0.2, threshold=5).set_index("seed")
    # ceil(0.2 * 12) = 3 last iterations
    assert out.loc[0, "final"] == pytest.approx(11.0) and out.loc[1, "final"] == 0
    assert out.loc[0, "auc"] == pytest.approx(np.mean(r[("a", 0)]))
    assert out.loc[0, "iters_to_threshold"] == 3 and out.loc[0, "reached"]
    assert out.loc[1, "iters_to_threshold"] == 12 and not out.loc[1, "reached"]  # censored
    no_threshold = stats.run_metrics(curves(r), 0.1, math.nan)
    assert no_threshold["iters_to_threshold"].isna().all()


def test_bootstrap_ci_is_scipys_bca_with_edge_cases() -> None:
    x = np.array([3.0, 1.0, 4.0, 1.0, 5.0, 9.0, 2.0, 6.0])
    ci = scipy.stats.bootstrap(
        (x,), np.mean, n_resamples=999, method="BCa", rng=np.random.default_rng(4)
    ).confidence_interval
    assert stats.bootstrap_ci(x, 999, 0.95, 4) == pytest.approx((ci.low, ci.high))
    assert stats.bootstrap_ci(np.array([2.0, 2.0, 2.0]), 999, 0.95, 0) == (2.0, 2.0)
    assert all(math.isnan(v) for v in stats.bootstrap_ci(np.array([1.0]), 999, 0.95, 0))
    assert all(math.isnan(v) for v in stats.bootstrap_ci(np.array([1.0, 2.0]), 999, 0.95, 0))
    low, high = stats.bootstrap_ci(np.array([1.0, 2.0, 4.0]), 999, 0.95, 0)
    assert 1.0 <= low <= high <= 4.0


def test_bootstrap_ci_honours_the_confidence_and_drops_non_finite_values() -> None:
    x = np.array([3.0, 1.0, 4.0, 1.0, 5.0, 9.0, 2.0, 6.0])
    ci = scipy.stats.bootstrap(
        (x,),
        np.mean,
        n_resamples=999,
        confidence_level=0.8,
        method="BCa",
        rng=np.random.default_rng(4),
    ).confidence_interval
    low, high = stats.bootstrap_ci(x, 999, 0.8, 4)
    assert (low, high) == pytest.approx((ci.low, ci.high))
    wide = stats.bootstrap_ci(x, 999, 0.95, 4)
    assert wide[0] < low and high < wide[1]
    with_gaps = np.insert(x, [2, 5], [math.nan, math.inf])
    assert stats.bootstrap_ci(with_gaps, 999, 0.95, 4) == wide


def test_summarize_by_hand_in_seed_order_with_missing_values() -> None:
    """Rows out of seed order give the CI of the values in seed order (BCa resamples by
    position, so the order matters); a NaN value is left out of n, mean, sd and CI."""
    final = {3: 4.0, 0: 3.0, 5: 9.0, 1: 1.0, 2: 4.0, 4: math.nan, 6: 2.0, 7: 5.0}
    frame = pd.DataFrame(
        {
            "method": "a",
            "seed": list(final),
            "final": list(final.values()),
            "auc": 1.0,
            "iters_to_threshold": math.nan,
            "reached": [True, False, True, True, False, False, False, True],
        }
    )
    out = stats.summarize(frame, 999, 0.95, 3).set_index("metric")
    x = np.array([final[s] for s in sorted(final) if not math.isnan(final[s])])
    row = out.loc["final"]
    assert row["n"] == 7 and row["mean"] == pytest.approx(x.mean())
    assert row["std"] == pytest.approx(x.std(ddof=1))
    assert (row["ci_low"], row["ci_high"]) == pytest.approx(stats.bootstrap_ci(x, 999, 0.95, 3))
    assert (out.loc["auc", "ci_low"], out.loc["auc", "ci_high"]) == (1.0, 1.0)
    threshold = out.loc["iters_to_threshold"]
    assert threshold["n"] == 0 and math.isnan(threshold["mean"]) and threshold["reached"] is None


@pytest.mark.parametrize("alpha", [0.05, 0.01, 0.1])
def test_min_pairs_is_where_an_exact_wilcoxon_can_first_reject(alpha: float) -> None:
    smallest_p = {n: scipy.stats.wilcoxon(np.arange(1.0, n + 1)).pvalue for n in range(1, 12)}
    n = stats.min_pairs(alpha)
    assert smallest_p[n] < alpha <= smallest_p[n - 1]


def test_wilcoxon_and_probability_of_improvement() -> None:
    d = np.array([1.5, -0.5, 2.0, 3.0, 0.0, 4.0, 2.5])
    assert stats.wilcoxon_p(d) == pytest.approx(scipy.stats.wilcoxon(d).pvalue)
    assert stats.wilcoxon_p(np.zeros(5)) == 1.0
    assert math.isnan(stats.wilcoxon_p(np.array([])))
    assert stats.prob_improvement(d) == pytest.approx((5 + 0.5) / 7)
    assert stats.prob_improvement(d, higher_is_better=False) == pytest.approx((1 + 0.5) / 7)


def per_run(variant: list[float], reference: list[float], metric: str = "final") -> pd.DataFrame:
    rows = [("v", s, x) for s, x in enumerate(variant)] + [
        ("r", s, x) for s, x in enumerate(reference)
    ]
    return pd.DataFrame(rows, columns=["method", "seed", metric])


def test_compare_outcomes() -> None:
    ref = [10.0, 11, 12, 13, 14, 15, 16]
    better = [r + 1 + i for i, r in enumerate(ref)]
    c = stats.compare(per_run(better, ref), "v", "r", "final", 0.05)
    assert c.outcome == stats.BETTER and c.n == 7 and c.prob_improvement == 1
    assert c.p_value == pytest.approx(scipy.stats.wilcoxon(np.subtract(better, ref)).pvalue)
    # fewer iterations to threshold is better: larger values are worse
    worse = stats.compare(
        per_run(better, ref, "iters_to_threshold"), "v", "r", "iters_to_threshold", 0.05
    )
    assert worse.outcome == stats.WORSE and worse.prob_improvement == 0
    assert stats.compare(per_run(ref, ref), "v", "r", "final", 0.05).outcome == stats.NO_DIFFERENCE
    few = stats.compare(per_run(better[:5], ref[:5]), "v", "r", "final", 0.05)
    assert few.outcome == stats.TOO_FEW and few.n == 5
    # exactly min_pairs pairs are enough: 2^(1-6) = 0.031 < 0.05
    six = stats.compare(per_run(better[:6], ref[:6]), "v", "r", "final", 0.05)
    assert stats.min_pairs(0.05) == 6 and six.outcome == stats.BETTER and six.n == 6


def gapped(variant: dict[int, float], reference: dict[int, float]) -> pd.DataFrame:
    """Rows of ``v`` and ``r`` per seed, interleaved out of seed order."""
    rows = [("v", s, x) for s, x in variant.items()] + [("r", s, x) for s, x in reference.items()]
    return pd.DataFrame(rows[::-1], columns=["method", "seed", "final"])


def test_seeds_are_paired_by_seed_not_by_row() -> None:
    """v has seeds {0, 1, 2, 4}, r {0, 2, 3, 4}: only 0, 2, 4 pair, each with its own seed.
    By row position v's seeds 1, 2 would meet r's 2, 3 and give other differences."""
    v = {0: 10.0, 1: 100.0, 2: 20.0, 4: 30.0}
    r = {0: 9.0, 2: 18.0, 3: -50.0, 4: 33.0}
    d = stats.paired_differences(gapped(v, r), "v", "r", "final")
    pd.testing.assert_series_equal(
        d.sort_index(),
        pd.Series([1.0, 2.0, -3.0], index=pd.Index([0, 2, 4], name="seed")),
        check_names=False,
    )
    c = stats.compare(gapped(v, r), "v", "r", "final", 0.05)
    assert (c.n, c.mean_difference, c.outcome) == (3, 0.0, stats.TOO_FEW)
    assert c.prob_improvement == pytest.approx(2 / 3)
    assert c.p_value == pytest.approx(scipy.stats.wilcoxon([1.0, 2.0, -3.0]).pvalue)


def test_paired_verdict_uses_only_common_seeds() -> None:
    """Seven common seeds where v is better by s + 1; seed 1 (v only) and seed 3 (r only) are
    far off, so pairing by position (v's 1, 2 with r's 2, 3) would turn the verdict around."""
    common = [0, 2, 4, 5, 6, 7, 8]
    v = {s: 11.0 * s + 1 for s in common} | {1: -1000.0}
    r = {s: 10.0 * s for s in common} | {3: 1000.0}
    frame = gapped(dict(sorted(v.items())), dict(sorted(r.items())))
    d = stats.paired_differences(frame, "v", "r", "final").sort_index()
    assert d.index.tolist() == common
    np.testing.assert_array_equal(d.to_numpy(), [s + 1.0 for s in common])
    c = stats.compare(frame, "v", "r", "final", 0.05)
    assert c.n == 7 and c.outcome == stats.BETTER and c.prob_improvement == 1.0
    assert c.mean_difference == pytest.approx(np.mean([s + 1.0 for s in common]))
    assert c.p_value == pytest.approx(scipy.stats.wilcoxon([s + 1.0 for s in common]).pvalue)


def test_non_finite_values_are_not_paired() -> None:
    v = {s: 2.0 * s + 1 for s in range(8)} | {6: math.inf, 7: math.nan}
    r = {s: 2.0 * s for s in range(8)}
    d = stats.paired_differences(gapped(v, r), "v", "r", "final")
    assert sorted(d.index) == list(range(6)) and (d == 1.0).all()


def test_direction_is_by_the_ranks_of_absolute_differences() -> None:
    """Four small gains and seven large losses: significantly worse (p = 0.042). Ranked by the
    signed value instead, the gains would hold the top ranks and look better."""
    ref = np.arange(11.0)
    d = np.array([1.0, 2, 3, 4, -10, -20, -30, -40, -50, -60, -70])
    c = stats.compare(per_run(list(ref + d), list(ref)), "v", "r", "final", 0.05)
    assert c.p_value == pytest.approx(scipy.stats.wilcoxon(d).pvalue) and c.p_value < 0.05
    assert c.outcome == stats.WORSE and c.prob_improvement == pytest.approx(4 / 11)


def test_p_equal_to_alpha_is_not_significant() -> None:
    """n = 8, one loss of the smallest size: exact p = 4/256, which is alpha here."""
    d = np.array([-1.0, 2, 3, 4, 5, 6, 7, 8])
    alpha = 4 / 256
    assert stats.wilcoxon_p(d) == alpha and stats.min_pairs(alpha) == 8
    ref = list(np.zeros(8))
    assert stats.compare(per_run(list(d), ref), "v", "r", "final", alpha).outcome == (
        stats.NO_DIFFERENCE
    )
    assert stats.compare(per_run(list(d), ref), "v", "r", "final", 0.02).outcome == stats.BETTER


def test_verdict_rules() -> None:
    B, W, N, T = stats.BETTER, stats.WORSE, stats.NO_DIFFERENCE, stats.TOO_FEW
    assert stats.criterion_verdict([B, N]) == stats.SUPPORTED
    assert stats.criterion_verdict([B, W]) == stats.NOT_SUPPORTED
    assert stats.criterion_verdict([N, N]) == stats.NOT_SUPPORTED
    assert stats.criterion_verdict([T, T]) == stats.INCONCLUSIVE
    assert stats.criterion_verdict([T, N]) == stats.NOT_SUPPORTED
    S, NS, INC = stats.SUPPORTED, stats.NOT_SUPPORTED, stats.INCONCLUSIVE
    assert stats.all_of([S, S]) == S
    assert stats.all_of([S, INC]) == INC
    assert stats.all_of([INC, NS]) == NS
    assert stats.all_of([]) == INC


def test_tied_seeds_do_not_sway_the_direction() -> None:
    """Iterations to threshold with 100 seeds censored on both sides (difference 0), 16 where
    the variant is slower by 1..16 and 14 where it is faster by 17..30: significantly better
    (Wilcoxon drops the zeros). Ranking the zeros with the rest would tip the rank sums
    the other way (1729 vs 1736 over 130 ranks)."""
    d = np.concatenate([np.arange(1.0, 17.0), -np.arange(17.0, 31.0), np.zeros(100)])
    ref = np.full(len(d), 100.0)
    frame = per_run(list(ref + d), list(ref), "iters_to_threshold")
    c = stats.compare(frame, "v", "r", "iters_to_threshold", 0.05)
    assert c.p_value == pytest.approx(scipy.stats.wilcoxon(d).pvalue) and c.p_value < 0.05
    assert c.outcome == stats.BETTER
    assert c.prob_improvement == pytest.approx((14 + 0.5 * 100) / 130)


def test_differences_of_one_or_less_keep_their_direction() -> None:
    """Every seed better by exactly one (or by a fraction of one): significant and better,
    with the exact p of n equal signs, 2 / 2^n. For iterations to threshold one iteration
    fewer on every seed is better."""
    ref = list(np.arange(8.0) * 3)
    exact_p = 2 / 2**8
    for metric, step in (("final", 1.0), ("final", 0.5), ("iters_to_threshold", -1.0)):
        variant = [r + step for r in ref]
        c = stats.compare(per_run(variant, ref, metric), "v", "r", metric, 0.05)
        assert c.p_value == pytest.approx(exact_p), (metric, step)
        assert (c.outcome, c.prob_improvement) == (stats.BETTER, 1.0), (metric, step)
    assert stats.wilcoxon_p(np.ones(8)) == pytest.approx(exact_p)
    worse = stats.compare(per_run(ref, [r + 0.25 for r in ref]), "v", "r", "final", 0.05)
    assert worse.outcome == stats.WORSE


def test_compare_without_common_seeds_is_too_few_and_quiet() -> None:
    frame = gapped({0: 1.0, 1: 2.0}, {2: 1.0, 3: 2.0})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        c = stats.compare(frame, "v", "r", "final", 0.05)
    assert (c.n, c.outcome) == (0, stats.TOO_FEW)
    assert math.isnan(c.mean_difference) and math.isnan(c.p_value)
    assert math.isnan(c.prob_improvement)


def test_bootstrap_ci_falls_back_to_percentile_where_bca_is_undefined() -> None:
    """Five resamples of five values: BCa's bias correction is infinite (no resample mean
    below the sample mean), so the CI is scipy's percentile interval of the same resamples."""
    x = np.array([3.0, 1.0, 4.0, 1.0, 5.0])

    def scipy_ci(method: str) -> tuple[float, float]:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ci = scipy.stats.bootstrap(
                (x,), np.mean, n_resamples=5, method=method, rng=np.random.default_rng(1)
            ).confidence_interval
        return ci.low, ci.high

    assert all(math.isnan(v) for v in scipy_ci("BCa"))
    low, high = stats.bootstrap_ci(x, 5, 0.95, 1)
    assert (low, high) == pytest.approx(scipy_ci("percentile"))
    assert math.isfinite(low) and low < high


def test_run_metrics_is_indexed_by_run_dir() -> None:
    r = {("b", 1): [1.0, 2.0], ("a", 2): [0.0, 4.0], ("a", 0): [3.0, 3.0]}
    out = stats.run_metrics(curves(r), last_fraction=0.5, threshold=math.inf)
    assert out.index.name == "run_dir" and out.index.tolist() == ["a0", "a2", "b1"]
    assert out[["method", "seed"]].values.tolist() == [["a", 0], ["a", 2], ["b", 1]]
    assert out["final"].tolist() == [3.0, 4.0, 2.0] and out["auc"].tolist() == [3.0, 2.0, 1.5]


def test_summarize_with_fewer_than_three_runs_by_hand() -> None:
    """Two runs have a standard deviation, one has none (NaN), none has no mean either; none of
    these warns."""
    frame = pd.DataFrame(
        {
            "method": "a",
            "seed": [0, 1],
            "final": [1.0, 4.0],
            "auc": [2.0, math.nan],
            "iters_to_threshold": math.nan,
            "reached": False,
        }
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = stats.summarize(frame, 99, 0.95, 0).set_index("metric")
    assert out.loc["final", "n"] == 2 and out.loc["final", "mean"] == 2.5
    assert out.loc["final", "std"] == pytest.approx(np.std([1.0, 4.0], ddof=1))
    assert out.loc["auc", "n"] == 1 and out.loc["auc", "mean"] == 2.0
    assert math.isnan(out.loc["auc", "std"]) and math.isnan(out.loc["auc", "ci_low"])
    assert out.loc["iters_to_threshold", "n"] == 0
    assert math.isnan(out.loc["iters_to_threshold", "mean"])
    assert math.isnan(out.loc["iters_to_threshold", "std"])


def test_probability_of_improvement_of_a_single_pair() -> None:
    assert stats.prob_improvement(np.array([2.0])) == 1.0
    assert stats.prob_improvement(np.array([2.0]), higher_is_better=False) == 0.0
    assert stats.prob_improvement(np.array([0.0])) == 0.5
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert math.isnan(stats.prob_improvement(np.array([])))
