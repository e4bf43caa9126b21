"""Per-run summary metrics of a learning curve, bootstrap CIs, paired comparisons, verdicts.

Definitions (the report repeats them):

- ``final``: mean batch return over the last ``ceil(last_fraction * L)`` of a run's L iterations.
- ``auc``: mean batch return over all L iterations (area under the return-vs-iteration curve
  per iteration, rectangle rule), so it is in return units and comparable across figures.
- ``iters_to_threshold``: iterations until the batch mean return first reaches the threshold
  (1-based). A run that never reaches it is censored: it counts as L (a lower bound), and the
  tables give the fraction of runs that reached it.
- CIs: bootstrap (``scipy.stats.bootstrap``, BCa, seeded; 95% by default) of the mean over runs.
- Paired comparison of a variant and its reference over the seeds both have: the Wilcoxon
  signed-rank test (two-sided, exact for small n without ties) of the per-seed differences and
  the probability of improvement ``P(X_variant better than X_ref)`` (ties count 1/2).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd
import scipy.stats

from hrl_trpo.objective import curve_metrics

METRICS = {
    "final": "final return",
    "auc": "AUC (mean return)",
    "iters_to_threshold": "iterations to threshold",
}
HIGHER_IS_BETTER = {"final": True, "auc": True, "iters_to_threshold": False}

SUPPORTED, NOT_SUPPORTED, INCONCLUSIVE = "supported", "not supported", "inconclusive"
# per-metric outcomes of a paired test
BETTER, WORSE, NO_DIFFERENCE, TOO_FEW = "better", "worse", "no significant difference", "too few"


def run_metrics(curves: pd.DataFrame, last_fraction: float, threshold: float) -> pd.DataFrame:
    """One row per run (index ``run_dir``) with ``method``, ``seed``, ``final``, ``auc``,
    ``iters_to_threshold``, ``reached`` (and ``steps_to_threshold`` when ``curves`` has
    ``env_steps``), from rows ``run_dir, method, seed, iteration, return_mean`` of runs of one
    equal length L (:func:`hrl_trpo.objective.curve_metrics`, which a run's objective uses)."""
    index = ["run_dir", "method", "seed"]
    wide = curves.pivot_table(index=index, columns="iteration", values="return_mean")
    steps = None
    if "env_steps" in curves:
        steps = (
            curves.pivot_table(index=index, columns="iteration", values="env_steps")
            .reindex(index=wide.index, columns=wide.columns)
            .to_numpy(dtype=float)
        )
    metrics = curve_metrics(wide.to_numpy(dtype=float), steps, last_fraction, threshold)
    out = pd.DataFrame(metrics, index=wide.index)
    return out.reset_index(["method", "seed"]).sort_values(["method", "seed"], kind="stable")


MIN_CI_RUNS = 3
"""Fewer runs give no bootstrap CI: two values resample to three distinct means at most, a CI
of nothing."""


def bootstrap_ci(
    x: np.ndarray, resamples: int, confidence: float, seed: int
) -> tuple[float, float]:
    """BCa bootstrap CI of the mean (percentile where BCa is undefined); ``(v, v)`` when all
    values are equal, NaN for fewer than :data:`MIN_CI_RUNS` values."""
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if len(x) < MIN_CI_RUNS:
        return math.nan, math.nan
    if np.ptp(x) == 0:
        return float(x[0]), float(x[0])
    for method in ("BCa", "percentile"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # BCa's degenerate-data warning: retried below
            ci = scipy.stats.bootstrap(
                (x,),
                np.mean,
                n_resamples=resamples,
                confidence_level=confidence,
                method=method,
                rng=np.random.default_rng(seed),
            ).confidence_interval
        if math.isfinite(ci.low) and math.isfinite(ci.high):
            break
    return float(ci.low), float(ci.high)


def summarize(per_run: pd.DataFrame, resamples: int, confidence: float, seed: int) -> pd.DataFrame:
    """Per method and metric: ``n``, ``mean``, ``std`` (ddof 1), ``ci_low``, ``ci_high``, and
    ``reached`` (runs that reached the threshold; for ``iters_to_threshold`` only). Runs are
    taken in seed order, so a CI does not depend on how the run directories are named."""
    rows = []
    for method, group in per_run.sort_values("seed", kind="stable").groupby("method", sort=False):
        for metric in METRICS:
            x = group[metric].to_numpy(dtype=float)
            x = x[np.isfinite(x)]
            low, high = bootstrap_ci(x, resamples, confidence, seed)
            rows.append(
                {
                    "method": method,
                    "metric": metric,
                    "n": len(x),
                    "mean": x.mean() if len(x) else math.nan,
                    "std": x.std(ddof=1) if len(x) > 1 else math.nan,
                    "ci_low": low,
                    "ci_high": high,
                    "reached": int(group["reached"].sum())
                    if metric == "iters_to_threshold" and len(x)
                    else None,
                }
            )
    return pd.DataFrame(rows)


def min_pairs(alpha: float) -> int:
    """Fewest pairs at which the exact two-sided Wilcoxon test can give p < alpha: 2^(1-n)."""
    return math.floor(1 + math.log2(1 / alpha)) + 1


@dataclass(frozen=True)
class Comparison:
    """A variant against its reference on one metric, over the seeds both have."""

    variant: str
    reference: str
    metric: str
    n: int
    mean_difference: float
    p_value: float
    prob_improvement: float
    outcome: str


def paired_differences(
    per_run: pd.DataFrame, variant: str, reference: str, metric: str
) -> pd.Series:
    """``variant - reference`` of ``metric`` per common seed (finite values only)."""
    v = per_run[per_run["method"] == variant].set_index("seed")[metric]
    r = per_run[per_run["method"] == reference].set_index("seed")[metric]
    d = (v - r).dropna()
    return d[np.isfinite(d)]


def wilcoxon_p(d: np.ndarray) -> float:
    """Two-sided Wilcoxon signed-rank p of differences ``d``: 1 if all are 0, NaN if none."""
    d = np.asarray(d, dtype=float)
    if len(d) == 0:
        return math.nan
    if np.all(d == 0):
        return 1.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # n = 1: scipy's normal approximation
        return float(scipy.stats.wilcoxon(d).pvalue)


def prob_improvement(d: np.ndarray, higher_is_better: bool = True) -> float:
    """Fraction of pairs where the variant is better, ties counting 1/2."""
    d = np.asarray(d, dtype=float) * (1 if higher_is_better else -1)
    if len(d) == 0:
        return math.nan
    return float(np.mean((d > 0) + 0.5 * (d == 0)))


def _favours_variant(d: np.ndarray, higher_is_better: bool) -> bool | None:
    """The side with the larger signed-rank sum (the direction the Wilcoxon test sees)."""
    d = np.asarray(d, dtype=float) * (1 if higher_is_better else -1)
    d = d[d != 0]
    ranks = scipy.stats.rankdata(np.abs(d))
    plus, minus = ranks[d > 0].sum(), ranks[d < 0].sum()
    return None if plus == minus else bool(plus > minus)


def compare(
    per_run: pd.DataFrame, variant: str, reference: str, metric: str, alpha: float
) -> Comparison:
    """Paired test of ``variant`` against ``reference``; ``outcome`` is ``better`` or ``worse``
    (p < alpha, by the signed-rank direction), ``no significant difference``, or ``too few``
    (fewer pairs than :func:`min_pairs`, or no finite value)."""
    d = paired_differences(per_run, variant, reference, metric).to_numpy()
    higher = HIGHER_IS_BETTER[metric]
    p = wilcoxon_p(d)
    if len(d) < min_pairs(alpha):
        outcome = TOO_FEW
    elif p < alpha:
        outcome = BETTER if _favours_variant(d, higher) else WORSE
    else:
        outcome = NO_DIFFERENCE
    return Comparison(
        variant,
        reference,
        metric,
        len(d),
        float(d.mean()) if len(d) else math.nan,
        p,
        prob_improvement(d, higher),
        outcome,
    )


def criterion_verdict(outcomes: Sequence[str]) -> str:
    """A criterion holds if one of its metrics is significantly better and none is worse;
    it is inconclusive when no metric could be tested."""
    if WORSE in outcomes:
        return NOT_SUPPORTED
    if BETTER in outcomes:
        return SUPPORTED
    if all(o == TOO_FEW for o in outcomes):
        return INCONCLUSIVE
    return NOT_SUPPORTED


def all_of(verdicts: Sequence[str]) -> str:
    """A conjunction: supported if every part is, not supported if any part is not."""
    if verdicts and all(v == SUPPORTED for v in verdicts):
        return SUPPORTED
    if NOT_SUPPORTED in verdicts:
        return NOT_SUPPORTED
    return INCONCLUSIVE
