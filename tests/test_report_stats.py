"""Report statistics: per-run metrics, bootstrap CIs, paired tests and the verdict rules."""

from __future__ import annotations

import math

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
    low, high = stats.bootstrap_ci(np.array([1.0, 2.0]), 999, 0.95, 0)
    assert 1.0 <= low <= high <= 2.0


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
    # only common seeds are paired
    assert stats.compare(per_run(better[:6], ref), "v", "r", "final", 0.05).n == 6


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
