"""Report statistics: per-run metrics, bootstrap and signed-rank CIs, paired tests and the verdict
rules."""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence

import numpy as np
import pandas as pd
import pytest
import scipy.stats

from hrl_trpo.report import stats
from hrl_trpo.report.catalog import PERFORMS_BETTER, PRIMARY, RETURN_RANGES, SESOI_FRACTION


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


def test_all_of_is_a_conjunction() -> None:
    S, NS, U = stats.SUPPORTED, stats.NOT_SUPPORTED, stats.UNDECIDED
    assert stats.all_of([S, S]) == S
    assert stats.all_of([S, U]) == U
    assert stats.all_of([U, NS]) == NS and stats.all_of([S, NS]) == NS
    assert stats.all_of([]) == U


def holm_by_definition(p: list[float]) -> list[float]:
    """Holm's adjusted p, written as the step-down loop of its definition."""
    m = len(p)
    order = sorted(range(m), key=lambda i: p[i])
    out, running = [0.0] * m, 0.0
    for k, i in enumerate(order):
        running = max(running, min(1.0, (m - k) * p[i]))
        out[i] = running
    return out


def test_holm_by_hand_and_by_its_definition() -> None:
    np.testing.assert_allclose(stats.holm([0.01, 0.04, 0.03]), [0.03, 0.06, 0.06])
    np.testing.assert_allclose(stats.holm([0.2]), [0.2])
    assert stats.holm([]).shape == (0,)
    # an untestable p counts in the family (m = 2) and stays NaN
    out = stats.holm([0.01, math.nan])
    assert out[0] == pytest.approx(0.02) and math.isnan(out[1])
    rng = np.random.default_rng(0)
    for m in (2, 3, 6, 10):
        p = np.round(rng.uniform(0, 0.2, m), 2)  # with ties
        adjusted = stats.holm(p)
        np.testing.assert_allclose(adjusted, holm_by_definition(list(p)))
        assert np.all(adjusted >= p) and np.all(adjusted <= 1)
        # the step-down procedure: reject the k-th smallest while each p_(j) < alpha/(m-j+1)
        ranked = np.sort(p)
        passed = ranked < 0.05 / (m - np.arange(m))
        rejected = int(np.argmin(passed)) if not passed.all() else m
        assert int((adjusted < 0.05).sum()) == rejected, p


def test_family_confidence_is_bonferronis() -> None:
    assert stats.family_confidence(0.05, 1) == pytest.approx(0.95)
    assert stats.family_confidence(0.05, 6) == pytest.approx(1 - 0.05 / 6)
    assert stats.family_confidence(0.05, 0) == pytest.approx(0.95)


def effect(low: float, high: float, n: int = 25, favours: bool | None = True,
           metric: str = "final") -> stats.Effect:  # fmt: skip
    middle = (low + high) / 2
    return stats.Effect(metric, n, middle, middle, low, high, 0.95, 0.5, favours)


def test_primary_verdict_against_zero_and_the_margin() -> None:
    """The rule, case by case, with margin 10 and alpha 0.05."""
    S, NS, U = stats.SUPPORTED, stats.NOT_SUPPORTED, stats.UNDECIDED

    def verdict(e: stats.Effect, p_holm: float, margin: float = 10.0) -> str:
        return stats.primary_verdict(e, p_holm, margin, 0.05)

    assert verdict(effect(12, 30), 0.001) == S
    # significant and reliably below the margin: the claim is directional, so supported
    assert verdict(effect(1, 8), 0.01) == S
    assert verdict(effect(-30, -12, favours=False), 0.001) == NS  # significantly the wrong way
    assert verdict(effect(-5, 8), 0.2) == NS  # reliably smaller than the margin
    assert verdict(effect(-30, -1, favours=True), 0.2) == NS
    assert verdict(effect(-5, 12), 0.2) == U  # holds both 0 and the margin
    assert verdict(effect(-5, 10), 0.2) == U  # reaching the margin is not excluding it
    assert verdict(effect(-5, 8), 0.05) == NS and verdict(effect(1, 30), 0.05) == U  # p = alpha
    assert verdict(effect(12, 30, n=stats.min_pairs(0.05) - 1), 0.001) == U  # too few pairs
    assert verdict(effect(-5, 8), math.nan) == U
    assert verdict(effect(-5, 8), 0.2, margin=math.nan) == U  # no margin: never "smaller"
    assert verdict(effect(math.nan, math.nan), 0.2) == U
    # fewer iterations is better: the better-side bound is -low
    iters = {"metric": "iters_to_threshold"}
    assert verdict(effect(-8, 5, **iters), 0.2) == NS
    assert verdict(effect(-12, 5, **iters), 0.2) == U
    assert verdict(effect(-30, -12, **iters), 0.001) == S


def test_decide_family_is_holm_with_bonferroni_signed_rank_cis() -> None:
    """Three primary tests: one strong, one at raw p = 10/256 < 0.05 that Holm's factor 2
    lifts to 0.078 (undecided: its CI reaches the margin), one that is reliably small."""
    strong = np.arange(1.0, 11.0) * 10
    marginal = 10 * np.array([-1.0, -2, 3, 4, 5, 6, 7, 8])
    small = np.array([1.0, -1, 0.5, -0.5, 1, -1, 0.25, -0.25])
    assert stats.wilcoxon_p(marginal) == pytest.approx(10 / 256)
    decisions = stats.decide_family(
        [strong, marginal, small], ["auc", "final", "final"], [10.0, 10.0, 25.0], 0.05
    )
    raw = [stats.wilcoxon_p(d) for d in (strong, marginal, small)]
    np.testing.assert_allclose([d.p_holm for d in decisions], stats.holm(raw))
    assert decisions[1].p_holm == pytest.approx(2 * 10 / 256)
    arrays, metrics = (strong, marginal, small), ("auc", "final", "final")
    for decision, d, metric in zip(decisions, arrays, metrics, strict=True):
        e = decision.effect
        assert e == stats.paired_effect(d, metric, 1 - 0.05 / 3)
        assert e.confidence == pytest.approx(1 - 0.05 / 3) and e.mean == pytest.approx(d.mean())
        assert (e.ci_low, e.ci_high) == stats.signed_rank_ci(d, 1 - 0.05 / 3)
    assert [d.margin for d in decisions] == [10.0, 10.0, 25.0]
    assert [d.verdict for d in decisions] == [
        stats.SUPPORTED, stats.UNDECIDED, stats.NOT_SUPPORTED
    ]  # fmt: skip
    assert stats.decide_family([], [], [], 0.05) == []


def test_paired_effect_by_hand() -> None:
    d = np.array([3.0, -1.0, 4.0, 1.0, 5.0, 9.0, 2.0])
    e = stats.paired_effect(d, "final", 0.9)
    assert (e.metric, e.n, e.confidence) == ("final", 7, 0.9)
    assert e.mean == pytest.approx(d.mean()) and e.favours_variant is True
    assert e.shift == 3.0  # the median of the 28 Walsh averages
    assert (e.ci_low, e.ci_high) == stats.signed_rank_ci(d, 0.9)
    assert e.p_value == pytest.approx(scipy.stats.wilcoxon(d).pvalue)
    assert stats.paired_effect(d, "iters_to_threshold", 0.9).favours_variant is False
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        empty = stats.paired_effect(np.array([]), "final", 0.95)
    assert empty.n == 0 and math.isnan(empty.mean) and math.isnan(empty.shift)
    assert empty.favours_variant is None


def acrobot_like(rng: np.random.Generator) -> np.ndarray:
    """100 per-seed differences shaped like Fig. 3.1's Acrobot final return at X86_V2: 89 seeds
    ahead by about 22, 11 behind, three of them by 170-290 (runs that collapsed)."""
    behind = [-287.0, -270, -173, -119, -109, -82, -65, -41, -20, -10, -5]
    return rng.permutation(np.concatenate([22 + 12 * rng.standard_normal(89), behind]))


def test_a_significant_test_has_a_ci_clear_of_zero_on_skewed_differences() -> None:
    """The signed-rank test is far below the family's level, so the effect's CI at that level
    excludes 0: a CI of the mean (bootstrap, as the effect's CI was) holds 0, the outliers
    pulling the mean to 7 while the shift the test sees is 19."""
    d = acrobot_like(np.random.default_rng(3))
    confidence = stats.family_confidence(0.05, 6)
    e = stats.paired_effect(d, "final", confidence)
    assert e.p_value < 1e-6 and e.favours_variant
    assert 0 < e.ci_low <= e.shift <= e.ci_high and 15 < e.shift < 25 and e.mean < 10
    low, high = stats.bootstrap_ci(d, 2000, confidence, 0)
    assert low < 0 < high  # the mean's CI: why the effect is the test's shift


def test_signed_rank_ci_holds_exactly_the_shifts_the_test_keeps() -> None:
    """Untied and tied differences at each of scipy's methods (exact up to 50 untied,
    permutation up to 13 tied, normal beyond): at a shift s that is no Walsh average, s is in
    the CI exactly when the Wilcoxon p of d - s is >= 1 - confidence; the CI's ends are Walsh
    averages, around the Hodges-Lehmann shift. (scipy's permutation test takes seconds at 13
    tied values: the tied small samples stay at 9.)"""
    rng = np.random.default_rng(11)
    cases = [(6, False), (9, True), (13, False), (14, True), (30, False), (30, True)]
    for n, tied in [*cases, (50, False), (51, False), (120, False), (120, True)]:
        d = rng.standard_t(3, n) * 10 + rng.normal(0, 5)
        d = np.round(d) if tied else d
        w = stats.walsh_averages(d)
        shifts = rng.uniform(d.min() - 5, d.max() + 5, 20)
        shifts = shifts[~np.isin(shifts, w)]
        p = np.array([stats.wilcoxon_p(d - s) for s in shifts])
        for confidence in (0.8, 0.95, 0.99):
            low, high = stats.signed_rank_ci(d, confidence)
            assert low <= stats.hodges_lehmann(d) <= high
            assert all(x in w for x in (low, high) if math.isfinite(x))
            inside = (low <= shifts) & (shifts <= high)
            assert (inside == (p >= 1 - confidence)).all(), (n, tied, confidence)


def test_signed_rank_ci_by_hand() -> None:
    """n = 10 at 95%: the tables' interval [W_(9), W_(47)] of the 55 sorted Walsh averages
    (P(T+ <= 8) = 0.024); 6 values at 95% span them all (the two extreme outcomes have p =
    2/64); 5 values reject no shift (2/32 > 0.05); equal values give their value; 90 zeros and
    10 positives leave no shift unrejected (the test drops the zeros: p = 0.005)."""
    d = np.random.default_rng(5).normal(2, 3, 10)
    w = stats.walsh_averages(d)
    assert stats.signed_rank_ci(d, 0.95) == (w[8], w[46])
    assert stats.signed_rank_ci(np.arange(1.0, 7.0), 0.95) == (1.0, 6.0)
    assert stats.signed_rank_ci(np.arange(1.0, 6.0), 0.95) == (-math.inf, math.inf)
    assert stats.signed_rank_ci(np.full(7, 2.0), 0.95) == (2.0, 2.0)
    ties = np.concatenate([np.zeros(90), np.arange(1.0, 11.0)])
    assert all(math.isnan(x) for x in stats.signed_rank_ci(ties, 0.95))
    assert all(math.isnan(x) for x in stats.signed_rank_ci(np.array([]), 0.95))
    assert stats.signed_rank_ci(np.array([1.0, np.nan, 2, 3, 4, 5, 6]), 0.95) == (1.0, 6.0)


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


# The procedure by simulation: synthetic per-run metrics, no training. A simulated claim is
# "performs better" over three envs (as Fig. 3.1's claim spans three), each env's runs on a
# CartPole-v0-like scale: final ~ N(100 + effect, SD) per run, AUC correlated with it.
ALPHA = 0.05
SD = 30.0
RANGE = RETURN_RANGES["CartPole-v0"]
MARGIN = SESOI_FRACTION * (RANGE[1] - RANGE[0])  # 10
ENVS = 3


def simulated(
    seed: int, claims: int, seeds: int, effect: float = 0.0, rho: float = 0.5
) -> tuple[np.ndarray, np.ndarray]:
    """Paired differences (variant - reference) of final and AUC, shape (claims, ENVS, seeds):
    each arm's final ~ N(100 + shift, SD) (shift = effect for the variant, 0 for the reference)
    and its AUC correlated with its final (correlation ``rho``, the same sd and shift)."""
    rng = np.random.default_rng(seed)
    shape = (2, claims, ENVS, seeds)
    final = rng.normal(0.0, SD, shape)
    auc = rho * final + math.sqrt(1 - rho**2) * rng.normal(0.0, SD, shape)
    return final[0] - final[1] + effect, auc[0] - auc[1] + effect


def new_decisions(final: np.ndarray) -> list[list[stats.Decision]]:
    """The report's rule on each simulated claim: Holm over its envs' primary tests."""
    metric = PRIMARY[PERFORMS_BETTER]
    assert metric == "final"
    return [
        stats.decide_family(list(envs), [metric] * ENVS, [MARGIN] * ENVS, ALPHA) for envs in final
    ]


def new_verdicts(final: np.ndarray) -> list[list[str]]:
    return [[d.verdict for d in claim] for claim in new_decisions(final)]


def old_outcome(d: np.ndarray, alpha: float = ALPHA) -> str:
    """:func:`stats.compare`'s outcome of differences ``d`` (higher is better)."""
    if len(d) < stats.min_pairs(alpha):
        return stats.TOO_FEW
    if stats.wilcoxon_p(d) < alpha:
        return stats.BETTER if stats._favours_variant(d, True) else stats.WORSE
    return stats.NO_DIFFERENCE


def old_criterion(outcomes: list[str]) -> str:
    """The rule before Holm: a criterion holds if any one of its metrics is significantly
    better at alpha and none is worse."""
    if stats.WORSE in outcomes:
        return stats.NOT_SUPPORTED
    return stats.SUPPORTED if stats.BETTER in outcomes else stats.NOT_SUPPORTED


def old_verdicts(final: np.ndarray, auc: np.ndarray) -> list[list[str]]:
    return [
        [old_criterion([old_outcome(f), old_outcome(a)]) for f, a in zip(fs, aucs, strict=True)]
        for fs, aucs in zip(final, auc, strict=True)
    ]


def rate(claims: list[list[str]], verdict: str = stats.SUPPORTED) -> float:
    """The fraction of claims with at least one test of ``verdict``."""
    return float(np.mean([verdict in v for v in claims]))


def upper(p: float, n: int, k: float = 3.0) -> float:
    """``p`` plus ``k`` binomial standard errors of a rate over ``n`` trials."""
    return p + k * math.sqrt(p * (1 - p) / n)


def test_the_old_outcome_mirror_is_compare() -> None:
    rng = np.random.default_rng(7)
    for n in (5, 8, 25):
        for shift in (0.0, 0.8, -0.8):
            d = rng.normal(shift, 1.0, n)
            frame = per_run(list(d), [0.0] * n)
            assert old_outcome(d) == stats.compare(frame, "v", "r", "final", ALPHA).outcome


NULL_CLAIMS = 300


def test_under_the_null_false_supported_verdicts_stay_below_alpha_and_the_old_rule_not() -> None:
    """300 claims of 3 envs x 25 seeds, both arms one distribution. The family-wise rate of a
    false *supported* (any of a claim's tests) stays <= alpha, and so does the rate of any
    significant verdict in either direction (what Holm bounds). An any-one-metric rule without
    Holm, on the same data, exceeds alpha by more than 2 of its own standard errors."""
    final, auc = simulated(seed=1, claims=NULL_CLAIMS, seeds=25)
    decisions = new_decisions(final)
    new = [[d.verdict for d in claim] for claim in decisions]
    old = old_verdicts(final, auc)
    new_rate, old_rate = rate(new), rate(old)
    significant = np.mean([any(d.p_holm < ALPHA for d in claim) for claim in decisions])
    assert new_rate <= ALPHA, new_rate
    assert significant <= ALPHA, significant
    se = math.sqrt(old_rate * (1 - old_rate) / NULL_CLAIMS)
    assert old_rate - 2 * se > ALPHA, old_rate
    assert new_rate < old_rate
    # the conjunction over the envs: a false claim as a whole is rarer still
    assert np.mean([stats.all_of(v) == stats.SUPPORTED for v in new]) <= new_rate


def test_power_for_an_effect_of_three_margins_at_fifty_seeds() -> None:
    """An effect of 30 (three margins, 0.71 sd of the differences) in all 3 envs at the
    thesis's 50 seeds: the whole claim (all three tests) is supported in > 90% of 150
    simulated claims and is never not supported."""
    final, _ = simulated(seed=2, claims=150, seeds=50, effect=3 * MARGIN)
    verdicts = new_verdicts(final)
    power = np.mean([stats.all_of(v) == stats.SUPPORTED for v in verdicts])
    assert power > 0.9, power
    assert rate(verdicts, stats.NOT_SUPPORTED) == 0


def test_a_tiny_effect_at_few_seeds_is_undecided_and_none_at_many_seeds_not_supported() -> None:
    """Half a margin (5) at 10 seeds: the CIs hold both 0 and the margin, so most tests are
    undecided and almost none supported; no effect at 200 seeds: the CIs exclude the margin
    and most claims are not supported, none supported."""
    final, _ = simulated(seed=3, claims=100, seeds=10, effect=MARGIN / 2)
    verdicts = [v for claim in new_verdicts(final) for v in claim]
    assert verdicts.count(stats.UNDECIDED) / len(verdicts) > 0.8
    assert verdicts.count(stats.SUPPORTED) / len(verdicts) < ALPHA
    final, _ = simulated(seed=4, claims=60, seeds=200)
    claims = [stats.all_of(v) for v in new_verdicts(final)]
    assert claims.count(stats.NOT_SUPPORTED) / len(claims) > 0.8
    assert stats.SUPPORTED not in claims


def test_an_effect_at_the_margin_is_rarely_called_smaller() -> None:
    """An effect of exactly the margin at 50 seeds: a claim with any *not supported* test (a
    false "reliably smaller") is no more frequent than alpha + 3 standard errors over 200
    claims (the CIs are two-sided at 1 - alpha/m: one side misses alpha/(2m))."""
    final, _ = simulated(seed=5, claims=200, seeds=50, effect=MARGIN)
    verdicts = new_verdicts(final)
    assert rate(verdicts, stats.NOT_SUPPORTED) <= upper(ALPHA, 200)


# The sequential rule.


@pytest.mark.parametrize("spending", list(stats.SPENDING))
def test_look_alphas_spend_alpha_over_the_looks(spending: str) -> None:
    alphas = stats.look_alphas(stats.LOOKS, 0.05, spending)
    assert len(alphas) == 3 and np.all(alphas > 0) and alphas.sum() == pytest.approx(0.05)
    single = stats.look_alphas((100,), 0.05, spending)
    assert single.tolist() == pytest.approx([0.05])


def test_spending_functions_by_hand() -> None:
    z = scipy.stats.norm.isf(0.025)
    obf = stats.look_alphas((25, 50, 100), 0.05, "obrien_fleming")
    cumulative = 2 * scipy.stats.norm.sf(z / np.sqrt([0.25, 0.5]))
    np.testing.assert_allclose(np.cumsum(obf)[:2], cumulative)
    assert obf[0] < obf[1] < obf[2]  # O'Brien-Fleming keeps most of alpha for the last look
    pocock = stats.look_alphas((25, 50, 100), 0.05, "pocock")
    np.testing.assert_allclose(
        np.cumsum(pocock)[:2], 0.05 * np.log(1 + (math.e - 1) * np.array([0.25, 0.5]))
    )
    np.testing.assert_allclose(stats.look_alphas((25, 50, 100), 0.05, "bonferroni"), 0.05 / 3)


def test_sequential_plan_adds_seeds_while_undecided_up_to_the_cap() -> None:
    S, NS, U = stats.SUPPORTED, stats.NOT_SUPPORTED, stats.UNDECIDED
    plan = stats.SequentialPlan()
    assert plan.looks == (25, 50, 100) and plan.spending == "obrien_fleming"
    assert plan.next_seeds(U, 10) == 25 and plan.next_seeds(S, 10) == 25  # before a look
    assert plan.next_seeds(U, 25) == 50 and plan.next_seeds(U, 49) == 50
    assert plan.next_seeds(U, 50) == 100 and plan.next_seeds(U, 60) == 100
    assert plan.next_seeds(U, 100) is None and plan.next_seeds(U, 120) is None  # the cap
    assert plan.next_seeds(S, 25) is None and plan.next_seeds(NS, 50) is None  # decided
    assert [plan.look(n) for n in (24, 25, 49, 50, 99, 100, 500)] == [-1, 0, 0, 1, 1, 2, 2]
    assert [plan.alpha_at(n) for n in (25, 50, 100)] == pytest.approx(plan.alphas.tolist())
    assert plan.alpha_at(60) == plan.alpha_at(50)
    with pytest.raises(ValueError, match="first look is at 25"):
        plan.alpha_at(24)
    with pytest.raises(ValueError, match="verdict='inconclusive'"):
        plan.next_seeds("inconclusive", 25)
    for bad in ({"looks": (50, 25)}, {"looks": ()}, {"looks": (0, 10)}, {"alpha": 1.0},
                {"spending": "haybittle"}):  # fmt: skip
        with pytest.raises(ValueError):
            stats.SequentialPlan(**bad)
    assert stats.SequentialPlan(looks=(10, 20), spending="bonferroni").alphas.tolist() == (
        pytest.approx([0.025, 0.025])
    )


def test_a_figures_plan_starts_at_its_thesis_seeds() -> None:
    """Fig. 4.2 (25 seeds) looks at 25, 50, 100; Figs. 3.x (50) at 50, 100; a level before the
    first look is the plain alpha (a fixed-sample test), at a look the look's spent alpha."""
    four, three = stats.SequentialPlan.starting_at(25), stats.SequentialPlan.starting_at(50)
    assert four.looks == (25, 50, 100) and three.looks == (50, 100)
    assert stats.SequentialPlan.starting_at(120, alpha=0.01).looks == (120,)
    assert three.level(6) == (0.05, None)
    alpha, look = three.level(50)
    assert look == 0 and alpha == pytest.approx(three.alphas[0]) and 0.005 < alpha < 0.006
    assert three.level(100)[1] == 1 and sum(three.alphas) == pytest.approx(0.05)
    assert four.level(25)[0] < 1e-4  # O'Brien-Fleming spends little at the first of 3 looks
    tiny = stats.SequentialPlan.starting_at(25, alpha=1e-300).alphas[0]  # underflows to 0
    assert tiny == 0 and stats.min_pairs(tiny) > 1000  # no pair count can reach it


def sequential_decided(plan_alphas: Sequence[float], claims: int, seed: int) -> float:
    """Under the null, the fraction of single-test claims the sequential rule decides by a
    significant test at some look (25, 50, 100 seeds), each look at its alpha. No margin (NaN),
    so only a significant test stops the sequence; the CIs play no part."""
    final, _ = simulated(seed=seed, claims=claims, seeds=stats.LOOKS[-1])
    plan = stats.SequentialPlan()
    decided = 0
    for d in final[:, 0]:
        seeds = stats.LOOKS[0]
        while seeds is not None:
            (decision,) = stats.decide_family(
                [d[:seeds]], ["final"], [math.nan], plan_alphas[plan.look(seeds)]
            )
            if decision.verdict != stats.UNDECIDED:
                decided += 1
            seeds = plan.next_seeds(decision.verdict, seeds)
    return decided / claims


SEQUENTIAL_CLAIMS = 300


def test_sequential_looks_spend_alpha_and_naive_looks_do_not() -> None:
    """300 null claims looked at 25, 50 and 100 seeds: with the plan's O'Brien-Fleming-type
    levels any significant verdict (either way) stays <= alpha + 3 standard errors; testing
    every look at the full alpha exceeds alpha by more than 2 of its standard errors."""
    planned = sequential_decided(stats.SequentialPlan().alphas, SEQUENTIAL_CLAIMS, seed=6)
    naive = sequential_decided([ALPHA] * 3, SEQUENTIAL_CLAIMS, seed=6)
    assert planned <= upper(ALPHA, SEQUENTIAL_CLAIMS), planned
    se = math.sqrt(naive * (1 - naive) / SEQUENTIAL_CLAIMS)
    assert naive - 2 * se > ALPHA, naive
