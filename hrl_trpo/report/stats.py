"""Per-run summary metrics of a learning curve, bootstrap CIs, paired comparisons, verdicts.

Definitions (the report repeats them):

- ``final``: mean batch return over the last ``ceil(last_fraction * L)`` of a run's L iterations.
- ``auc``: mean batch return over all L iterations (area under the return-vs-iteration curve
  per iteration, rectangle rule), so it is in return units and comparable across figures.
- ``iters_to_threshold``: iterations until the batch mean return first reaches the threshold
  (1-based). A run that never reaches it is censored: it counts as L (a lower bound), and the
  tables give the fraction of runs that reached it.
- CIs of a method's mean over runs: bootstrap (``scipy.stats.bootstrap``, BCa, seeded; 95% by
  default).
- Paired comparison of a variant and its reference over the seeds both have: the Wilcoxon
  signed-rank test (two-sided, exact for small n without ties) of the per-seed differences and
  the probability of improvement ``P(X_variant better than X_ref)`` (ties count 1/2). Its effect
  is the shift the test is centred on, the Hodges-Lehmann median of the Walsh averages, with the
  CI of the same test (the shifts it does not reject); the mean difference is shown beside it.
- Claims (docs/statistics.md): each criterion is decided on one primary metric; a claim's
  primary tests form a family, Holm-corrected, with CIs at ``1 - alpha/m``; each test is
  *supported*, *not supported* or *undecided* against the claim's smallest effect of interest.
  :class:`SequentialPlan` adds seeds in blocks with the significance level split over the looks.
"""

from __future__ import annotations

import math
import sys
import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd
import scipy.stats

from hrl_trpo.sweeps.objective import curve_metrics

METRICS = {
    "final": "final return",
    "auc": "AUC (mean return)",
    "iters_to_threshold": "iterations to threshold",
}
HIGHER_IS_BETTER = {"final": True, "auc": True, "iters_to_threshold": False}

SUPPORTED, NOT_SUPPORTED, UNDECIDED = "supported", "not supported", "undecided"
VERDICTS = (SUPPORTED, NOT_SUPPORTED, UNDECIDED)
# per-metric outcomes of a paired test
BETTER, WORSE, NO_DIFFERENCE, TOO_FEW = "better", "worse", "no significant difference", "too few"


def run_metrics(curves: pd.DataFrame, last_fraction: float, threshold: float) -> pd.DataFrame:
    """One row per run (index ``run_dir``) with ``method``, ``seed``, ``final``, ``auc``,
    ``iters_to_threshold``, ``reached`` (and ``steps_to_threshold`` when ``curves`` has
    ``env_steps``), from rows ``run_dir, method, seed, iteration, return_mean`` of runs of one
    equal length L (:func:`hrl_trpo.sweeps.objective.curve_metrics`, which a run's objective
    uses)."""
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
    """Fewest pairs at which the exact two-sided Wilcoxon test can give p < alpha: 2^(1-n) (an
    early look's level may underflow to 0: the smallest positive float stands in for it)."""
    return math.floor(1 + math.log2(1 / max(alpha, sys.float_info.min))) + 1


@dataclass(frozen=True)
class Comparison:
    """A variant against its reference on one metric, over the seeds both have."""

    variant: str
    reference: str
    metric: str
    n: int
    mean_difference: float
    shift: float
    ci_low: float
    ci_high: float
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
    per_run: pd.DataFrame,
    variant: str,
    reference: str,
    metric: str,
    alpha: float,
    confidence: float = 0.95,
) -> Comparison:
    """Paired test of ``variant`` against ``reference``, its shift's signed-rank CI at
    ``confidence``; ``outcome`` is ``better`` or ``worse`` (p < alpha, by the signed-rank
    direction), ``no significant difference``, or ``too few`` (fewer pairs than
    :func:`min_pairs`, or no finite value)."""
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
        hodges_lehmann(d),
        *signed_rank_ci(d, confidence),
        p,
        prob_improvement(d, higher),
        outcome,
    )


def walsh_averages(d: np.ndarray) -> np.ndarray:
    """The ``n(n+1)/2`` averages ``(d_i + d_j)/2``, ``i <= j``, sorted: the signed-rank statistic of
    ``d - theta`` counts those above ``theta``."""
    d = np.asarray(d, dtype=float)
    i, j = np.triu_indices(len(d))
    return np.sort((d[i] + d[j]) / 2)


def hodges_lehmann(d: np.ndarray) -> float:
    """The median of the Walsh averages (Hodges & Lehmann, 1963): the shift of ``d`` the
    signed-rank test is centred on; NaN for no value."""
    return float(np.median(walsh_averages(d))) if len(d) else math.nan


def _signed_rank_null(n: int) -> np.ndarray:
    """P(T+ = t), t = 0..n(n+1)/2, of n untied signed ranks under the null (the counts of the
    subsets of 1..n summing to t, over 2^n)."""
    counts = np.zeros(n * (n + 1) // 2 + 1)
    counts[0] = 1.0
    for i in range(1, n + 1):
        counts[i:] = counts[i:] + counts[:-i].copy()
    return counts / 2.0**n


def _probe_p(d: np.ndarray, probes: np.ndarray, above: np.ndarray) -> np.ndarray:
    """:func:`wilcoxon_p` of ``d - theta`` at each theta of ``probes``, none a Walsh average
    (so no difference is 0 and ties are only where ``d`` ties), whose statistic T+ is ``above``
    (the Walsh averages above theta): scipy's method, by its formula, for all at once."""
    n, total = len(d), len(d) * (len(d) + 1) / 2
    groups = np.unique(d, return_counts=True)[1]
    if n <= 50 and groups.max() == 1:  # scipy's exact null distribution
        null = _signed_rank_null(n)
        cdf = np.cumsum(null)
        p = 2 * np.minimum(cdf[above], (1 - cdf + null)[above])
    elif n <= 13:  # scipy's permutation test: all 2^n signs of the midranks
        shifted = d[None, :] - probes[:, None]
        ranks = scipy.stats.rankdata(np.abs(shifted), axis=1)
        t = (ranks * (shifted > 0)).sum(axis=1)
        null = (np.arange(2**n)[:, None] >> np.arange(n) & 1) @ ranks.T
        tol = 1e-14 * np.abs(t)  # scipy's relative tolerance of a tie with the observed value
        p = 2 * np.minimum((null >= t - tol).mean(axis=0), (null <= t + tol).mean(axis=0))
    else:  # the normal approximation, ties corrected
        se = math.sqrt(n * (n + 1) * (2 * n + 1) / 24 - (groups**3 - groups).sum() / 48)
        p = 2 * scipy.stats.norm.sf(np.abs(above - total / 2) / se)
    return np.minimum(p, 1.0)


def signed_rank_ci(d: np.ndarray, confidence: float) -> tuple[float, float]:
    """The shifts theta that the Wilcoxon test of ``d - theta`` (:func:`wilcoxon_p`'s) does not
    reject at ``1 - confidence``: the Hodges-Lehmann interval, between two Walsh averages. At
    a theta that is no Walsh average it holds theta exactly when the test's p >= 1 -
    confidence; a side is infinite where no shift is rejected (too few pairs); the point
    ``(shift, shift)`` where ties leave only the Hodges-Lehmann shift unrejected (equal values)
    and NaN where they leave none, or with no value."""
    d = np.asarray(d, dtype=float)
    d = d[np.isfinite(d)]
    if len(d) == 0:
        return math.nan, math.nan
    w = walsh_averages(d)
    u = np.unique(w)
    spread = max(float(u[-1] - u[0]), float(np.abs(u).max()), 1.0)
    # probe k is a theta inside (u[k-1], u[k]), the ends below and above every average
    probes = np.concatenate([[u[0] - spread], (u[:-1] + u[1:]) / 2, [u[-1] + spread]])
    above = len(w) - np.searchsorted(w, probes, side="right")
    kept = np.flatnonzero(_probe_p(d, probes, above) >= 1 - confidence)
    if len(kept) == 0:
        shift = float(np.median(w))
        return (shift, shift) if wilcoxon_p(d - shift) >= 1 - confidence else (math.nan, math.nan)
    a, b = kept[0], kept[-1]
    return float(u[a - 1]) if a else -math.inf, float(u[b]) if b < len(u) else math.inf


@dataclass(frozen=True)
class Effect:
    """A paired effect of a variant over its reference on one metric, from the per-seed
    differences (variant - reference): their Hodges-Lehmann ``shift`` with the signed-rank CI
    at ``confidence`` (:func:`signed_rank_ci`: the test's own interval), their ``mean``, the
    Wilcoxon p and the side the signed ranks favour (True: the variant's, None: neither)."""

    metric: str
    n: int
    shift: float
    mean: float
    ci_low: float
    ci_high: float
    confidence: float
    p_value: float
    favours_variant: bool | None


def paired_effect(d: np.ndarray, metric: str, confidence: float) -> Effect:
    """The :class:`Effect` of per-seed differences ``d`` on ``metric``."""
    d = np.asarray(d, dtype=float)
    low, high = signed_rank_ci(d, confidence)
    return Effect(
        metric,
        len(d),
        hodges_lehmann(d),
        float(d.mean()) if len(d) else math.nan,
        low,
        high,
        confidence,
        wilcoxon_p(d),
        _favours_variant(d, HIGHER_IS_BETTER[metric]) if len(d) else None,
    )


def holm(p_values: Sequence[float] | np.ndarray) -> np.ndarray:
    """Holm's (1979) step-down adjusted p-values: rejecting where the adjusted p < alpha keeps
    the family-wise error rate <= alpha under any dependence. The i-th smallest of m p-values
    is scaled by m - i + 1, then made monotone; an untestable (NaN) p counts in m as 1, so the
    family is the one planned, and stays NaN."""
    p = np.asarray(p_values, dtype=float)
    filled = np.where(np.isnan(p), 1.0, p)
    order = np.argsort(filled, kind="stable")
    scaled = (len(p) - np.arange(len(p))) * filled[order]
    adjusted = np.empty_like(filled)
    adjusted[order] = np.minimum(1.0, np.maximum.accumulate(scaled))
    return np.where(np.isnan(p), math.nan, adjusted)


def family_confidence(alpha: float, m: int) -> float:
    """The CI level of a family of ``m`` primary tests, ``1 - alpha/m`` (Bonferroni): the m CIs
    cover their true effects together with probability >= 1 - alpha."""
    return 1 - alpha / max(m, 1)


def primary_verdict(effect: Effect, p_holm: float, margin: float, alpha: float) -> str:
    """One primary test's verdict against the smallest effect of interest ``margin`` (> 0, in
    the metric's better direction): *supported* if the Holm-adjusted p < alpha on the variant's
    side; *not supported* if so on the reference's side, or if the CI's bound on the better side
    is below the margin (the effect is reliably smaller); *undecided* otherwise, and with fewer
    pairs than :func:`min_pairs` (no test could decide)."""
    if effect.n < min_pairs(alpha) or not math.isfinite(p_holm):
        return UNDECIDED
    if p_holm < alpha and effect.favours_variant is not None:
        return SUPPORTED if effect.favours_variant else NOT_SUPPORTED
    best = effect.ci_high if HIGHER_IS_BETTER[effect.metric] else -effect.ci_low
    return NOT_SUPPORTED if best < margin else UNDECIDED  # a NaN bound or margin: undecided


@dataclass(frozen=True)
class Decision:
    """A primary test of a claim: its effect (CI at the family's level), the margin it was
    judged against, its Holm-adjusted p and its verdict."""

    effect: Effect
    margin: float
    p_holm: float
    verdict: str


def decide_family(
    differences: Sequence[np.ndarray],
    metrics: Sequence[str],
    margins: Sequence[float],
    alpha: float,
) -> list[Decision]:
    """The verdicts of one claim's m primary tests (per-seed differences, metric and margin
    each): Holm over the m Wilcoxon p-values, signed-rank CIs at :func:`family_confidence`."""
    confidence = family_confidence(alpha, len(differences))
    effects = [
        paired_effect(d, metric, confidence) for d, metric in zip(differences, metrics, strict=True)
    ]
    adjusted = holm([e.p_value for e in effects])
    return [
        Decision(e, float(margin), float(p), primary_verdict(e, float(p), float(margin), alpha))
        for e, p, margin in zip(effects, adjusted, margins, strict=True)
    ]


def all_of(verdicts: Sequence[str]) -> str:
    """A conjunction: supported if every part is, not supported if any part is not, else
    undecided (also with no part)."""
    if verdicts and all(v == SUPPORTED for v in verdicts):
        return SUPPORTED
    if NOT_SUPPORTED in verdicts:
        return NOT_SUPPORTED
    return UNDECIDED


LOOKS = (25, 50, 100)
"""The planned seed counts of a sequential reproduction: a claim still undecided at one look
gets seeds up to the next; 100 is the cap."""


def _spend_obrien_fleming(t: np.ndarray, alpha: float) -> np.ndarray:
    z = scipy.stats.norm.isf(alpha / 2)
    return 2 * scipy.stats.norm.sf(z / np.sqrt(t))


def _spend_pocock(t: np.ndarray, alpha: float) -> np.ndarray:
    return alpha * np.log1p((math.e - 1) * t)


def _spend_equal(t: np.ndarray, alpha: float) -> np.ndarray:
    return alpha * np.arange(1, len(t) + 1) / len(t)


SPENDING = {
    "obrien_fleming": _spend_obrien_fleming,
    "pocock": _spend_pocock,
    "bonferroni": _spend_equal,
}
"""Cumulative alpha spent by the k-th of K looks at information fractions ``t = n_k / n_K``:
Lan & DeMets's (1983) O'Brien-Fleming-type ``2 - 2 Phi(z_{alpha/2} / sqrt(t))`` and Pocock-type
``alpha ln(1 + (e - 1) t)``, or an equal split (``alpha k / K``)."""


def look_alphas(looks: Sequence[int], alpha: float, spending: str) -> np.ndarray:
    """Each look's significance level: the increments of the cumulative spending, summing to
    alpha. Testing look k at its level keeps P(a false *supported* at any look) <= alpha by
    Bonferroni's bound over the looks (conservative: it ignores their positive correlation)."""
    n = np.asarray(looks, dtype=float)
    cumulative = SPENDING[spending](n / n[-1], alpha)
    cumulative[-1] = alpha  # exact at t = 1
    return np.diff(cumulative, prepend=0.0)


@dataclass(frozen=True)
class SequentialPlan:
    """Seeds added in blocks (``looks``, e.g. 25 -> 50 -> 100, the last the cap) while a claim
    stays undecided; each look's verdict is computed at :meth:`alpha_at` (the report's
    ``alpha``), so alpha is spent over the looks rather than at each."""

    looks: tuple[int, ...] = LOOKS
    alpha: float = 0.05
    spending: str = "obrien_fleming"

    def __post_init__(self) -> None:
        looks = np.asarray(self.looks)
        if len(looks) == 0 or looks[0] < 1 or np.any(np.diff(looks) <= 0):
            raise ValueError(f"looks={self.looks!r}: give increasing seed counts >= 1")
        if not 0 < self.alpha < 1:
            raise ValueError(f"alpha={self.alpha!r}: must be in (0, 1)")
        if self.spending not in SPENDING:
            raise ValueError(f"spending={self.spending!r}: one of {', '.join(SPENDING)}")

    @property
    def alphas(self) -> np.ndarray:
        """Each look's significance level (:func:`look_alphas`)."""
        return look_alphas(self.looks, self.alpha, self.spending)

    def look(self, seeds: int) -> int:
        """The index of the look ``seeds`` paired seeds have reached (the largest look <=
        seeds), -1 before the first."""
        return int(np.searchsorted(np.asarray(self.looks), seeds, side="right")) - 1

    def alpha_at(self, seeds: int) -> float:
        """The significance level of the verdict at ``seeds`` paired seeds."""
        k = self.look(seeds)
        if k < 0:
            raise ValueError(f"{seeds} seeds: the first look is at {self.looks[0]}")
        return float(self.alphas[k])

    @classmethod
    def starting_at(cls, first: int, alpha: float = 0.05) -> SequentialPlan:
        """The plan of a claim first tested at ``first`` paired seeds (its thesis's count):
        that look, then each of :data:`LOOKS` above it (25 -> 50 -> 100, 50 -> 100)."""
        return cls((first, *(n for n in LOOKS if n > first)), alpha)

    def level(self, seeds: int) -> tuple[float, int | None]:
        """The significance level of a verdict at ``seeds`` paired seeds and the look it is
        (0-based); before the first look, ``alpha`` and None: a fixed-sample test, not a look."""
        k = self.look(seeds)
        return (self.alpha, None) if k < 0 else (float(self.alphas[k]), k)

    def next_seeds(self, verdict: str, seeds: int) -> int | None:
        """How many seeds the claim needs next: the first look's count before it, the next
        look's while ``verdict`` (computed at :meth:`alpha_at`) is undecided, None when it is
        decided or the cap is reached (it then stays undecided)."""
        if verdict not in VERDICTS:
            raise ValueError(f"verdict={verdict!r}: one of {', '.join(VERDICTS)}")
        k = self.look(seeds)
        if k < 0:
            return self.looks[0]
        if verdict != UNDECIDED or k == len(self.looks) - 1:
            return None
        return self.looks[k + 1]
