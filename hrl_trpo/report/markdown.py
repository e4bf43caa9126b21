"""``report.md``: claims, per-figure tables and figures, the experiments' commands and configs,
package versions, and every run left out of (or cut in) the curves with its reason."""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pandas as pd
import yaml

from hrl_trpo.report import stats
from hrl_trpo.report.catalog import CRITERIA, PRIMARY, SESOI_FRACTION
from hrl_trpo.report.load import OK, Sweep
from hrl_trpo.shared import plural

if TYPE_CHECKING:
    from hrl_trpo.report.config import ReportConfig
    from hrl_trpo.report.results import ClaimResult, ClaimTest, FigureResult, Panel

VERDICT_MARK = {
    stats.SUPPORTED: "**supported**",
    stats.NOT_SUPPORTED: "**not supported**",
    stats.UNDECIDED: "**undecided**",
}


def num(x: Any, digits: int = 1) -> str:
    """``x`` with ``digits`` decimals; a dash for None/NaN."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    return f"{x:.{digits}f}"


def ci(low: float, high: float) -> str:
    """``[low, high]``, an unbounded side as ``∞`` (a signed-rank CI of too few pairs)."""
    bound = [("-∞" if x < 0 else "∞") if math.isinf(x) else num(x) for x in (low, high)]
    return f"[{bound[0]}, {bound[1]}]"


def shown_path(path: str | Path) -> str:
    """``path`` relative to the current directory (``runs/multirun/...``), as report.md shows
    every directory: the report reads the same wherever the runs' checkout lives."""
    return Path(os.path.relpath(Path(path).absolute())).as_posix()


def pval(p: float) -> str:
    return "–" if not math.isfinite(p) else f"{p:.3g}"


def table(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    """A GitHub-flavoured Markdown table (``|`` in cells escaped)."""

    def cell(v: Any) -> str:
        return str(v).replace("|", "\\|").replace("\n", " ")

    lines = ["| " + " | ".join(map(cell, header)) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(map(cell, row)) + " |" for row in rows]
    return "\n".join(lines)


def seed_ranges(seeds: Iterable[Any]) -> str:
    """``0-4, 7`` for seeds 0, 1, 2, 3, 4, 7."""
    values = sorted({int(s) for s in seeds if s is not None and not pd.isna(s)})
    parts, start = [], None
    for i, s in enumerate(values):
        if start is None:
            start = s
        if i + 1 == len(values) or values[i + 1] != s + 1:
            parts.append(str(s) if s == start else f"{start}-{s}")
            start = None
    return ", ".join(parts) or "–"


def definitions(cfg: ReportConfig) -> str:
    """The report's definitions of its metrics, tests and verdicts."""
    pct = f"{100 * cfg.last_fraction:g}%"
    primaries = "; ".join(f'"{name}" on {stats.METRICS[m]}' for name, m in PRIMARY.items())
    conf = f"{100 * cfg.confidence:g}%"
    return f"""## Definitions

- **final**: mean batch return over the last {pct} of a run's iterations (at least one).
- **AUC**: mean batch return over all iterations of the run (area under the return-vs-iteration
  curve divided by its length), in return units.
- **iterations to threshold**: iterations until the batch mean return first reaches the
  env's threshold. A run that never reaches it is censored and counts as its length (a lower
  bound); *reached* gives how many runs did.
- Tables give mean ± sd over runs and a {conf} bootstrap CI of the mean
  (`scipy.stats.bootstrap`, BCa, {cfg.bootstrap_resamples} resamples, seed {cfg.seed}).
- **Paired comparison** over the seeds both methods ran: Wilcoxon signed-rank test of the
  per-seed differences (two-sided), their mean, their *shift* (the Hodges-Lehmann estimate,
  the median of the Walsh averages (d_i + d_j)/2: the shift the test is centred on, which a
  few outlying seeds move far less than the mean) and P(improvement), the fraction of seeds on
  which the variant is better (ties count 1/2); the shift's CI ({conf}) is the shifts the test
  does not reject. The arms of one method split by an override (`vanilla [algo.gamma=0.99]`)
  are compared so too, each against every arm listed before it. *better*/*worse*: p <
  {cfg.alpha} in that direction (the side with the larger signed-rank sum), unadjusted for
  multiple tests, so descriptive; *too few*: fewer than {stats.min_pairs(cfg.alpha)} pairs,
  where no outcome can reach p < {cfg.alpha}.
- **Claims** (the repository's docs/statistics.md):
  - Each criterion is decided on one primary metric, fixed in advance:
    {primaries}. The other metrics are shown, not tested for the verdict.
  - A claim's primary tests (each criterion in each environment, m in all) form one family
    tested at a level a (below): their Wilcoxon p-values are Holm-adjusted (step-down: the
    family-wise error rate stays <= a), and their CIs are at level 1 - a/m (Bonferroni). The
    effect and CI are the test's own: the shift, and the shifts s the signed-rank test of the
    differences minus s does not reject at a/m (the Hodges-Lehmann interval), so a CI excludes 0
    exactly when the unadjusted p < a/m (up to differences of exactly 0, which the test drops);
    the mean difference is shown beside them.
  - {_levels(cfg)}
  - Each test is judged against the claim's smallest effect of interest, the *margin*
    ({100 * SESOI_FRACTION:g}% of the env's return range): *supported* if the Holm-adjusted
    p < a with the variant ahead; *not supported* if it is < a with the reference ahead, or
    if the CI's better-side bound is below the margin (the effect is reliably smaller than the
    margin); *undecided* otherwise: the CI holds both 0 and the margin, or the test cannot
    confirm what the CI shows (at n pairs the smallest two-sided Wilcoxon p is 2/2^n, which
    Holm multiplies by up to m, so n must exceed log2(2m/a)).
  - A claim is supported if all its tests are, not supported if any is not, undecided
    otherwise.
"""


def _levels(cfg: ReportConfig) -> str:
    """The method section's sentence on the level ``a`` a claim is tested at."""
    if not cfg.sequential:
        return f"One fixed-sample test per claim: a = {cfg.alpha}."
    return (
        "Seeds come in looks: a claim is tested at the thesis's seed count and, while it is "
        f"undecided, again at {' and '.join(map(str, stats.LOOKS[1:]))} paired seeds (the "
        f"cap). Look k is tested at a = alpha_k, O'Brien-Fleming spending of alpha = "
        f"{cfg.alpha} over the planned looks (the alpha_k sum to alpha), so testing at every "
        "look keeps the chance of a false *supported* <= alpha; the claims table gives each "
        "claim's a and look. With fewer seeds than the first look, a = alpha (a fixed-sample "
        "test, no look)."
    )


def _estimate(r: pd.Series) -> str:
    """``mean ± sd [ci_low, ci_high]`` of one summary row."""
    if r["n"] == 0:
        return "–"
    return f"{num(r['mean'])} ± {num(r['std'])} [{num(r['ci_low'])}, {num(r['ci_high'])}]"


def _censored(r: pd.Series) -> str:
    """Iterations to threshold, its censoring shown: a run that never reached the threshold
    counts as its length, so with none reached there is no estimate, only a bound."""
    if r["n"] == 0:
        return "–"
    missed = int(r["n"]) - int(r["reached"])
    if missed == int(r["n"]):
        return f"censored: none reached it in {plural(int(r['mean']), 'iteration')}"
    if missed:
        return f"{_estimate(r)} ({missed} censored at their length: a lower bound)"
    return _estimate(r)


def _summary_table(panel: Panel) -> str:
    s = panel.summary.set_index(["method", "metric"])
    rows = []
    for method in dict.fromkeys(panel.summary["method"]):
        thr = s.loc[(method, "iters_to_threshold")]
        reached = "–" if thr["n"] == 0 else f"{int(thr['reached'])}/{int(thr['n'])}"
        cells = [_estimate(s.loc[(method, m)]) for m in stats.METRICS]
        cells[list(stats.METRICS).index("iters_to_threshold")] = _censored(thr)
        rows.append([method, int(s.loc[(method, "final"), "n"]), *cells, reached])
    return table(["method", "runs", "final", "AUC", "iterations to threshold", "reached"], rows)


def _comparison_table(panel: Panel, confidence: float) -> str:
    rows = [
        [
            f"{c.variant} vs {c.reference}",
            stats.METRICS[c.metric],
            c.n,
            num(c.mean_difference, 2),
            f"{num(c.shift, 2)} {ci(c.ci_low, c.ci_high)}",
            pval(c.p_value),
            num(c.prob_improvement, 2),
            c.outcome,
        ]
        for c in panel.comparisons
    ]
    shift = f"shift [{100 * confidence:g}% CI]"
    head = ["pair", "metric", "pairs", "mean difference", shift, "Wilcoxon p", "P(improvement)"]
    return table([*head, "outcome"], rows)


def _figure_section(result: FigureResult, out_dir: Path, confidence: float) -> str:
    spec = result.spec
    lines = [f"## {spec.title}", ""]
    if spec.caption:
        lines += [f"Thesis caption: *{spec.caption}*", ""]
    seeds = ", ".join(f"{m}: {n}" for m, n in result.seeds.items())
    thesis = f" (thesis: {spec.thesis_seeds} per method)" if spec.thesis_seeds else ""
    lines += [f"Runs per method: {seeds}{thesis}.", ""]
    if result.parameters:
        lines += [
            table(["parameter", "these runs", "thesis"], result.parameters),
            "",
        ]
    lines += list(spec.notes) + ([""] if spec.notes else [])
    for x, paths in result.files.items():
        png, pdf = (p.relative_to(out_dir).as_posix() for p in paths)
        lines += [f"![{spec.title}, return vs {x}]({png}) ([PDF]({pdf}))", ""]
    for claim in result.claims:
        lines += [
            f"**Claim**: {claim.text} ({claim.variant} vs {claim.reference}): "
            f"{VERDICT_MARK[claim.overall]}.",
            "",
        ]
        rows = [[env, *(claim.criteria[env].values()), claim.per_env[env]] for env in claim.per_env]
        first = [f"{c}: {stats.METRICS[PRIMARY[c]]}" for c in next(iter(claim.criteria.values()))]
        lines += [table(["env", *first, "verdict"], rows), ""]
    if result.best_100_episode is not None:
        lines += _best_100(result)
    for panel in result.panels:
        thr = num(panel.threshold, 0) if math.isfinite(panel.threshold) else "none set"
        lines += [
            f"### {panel.env}",
            "",
            f"{plural(panel.length, 'iteration')} per run; threshold {thr}.",
            "",
            _summary_table(panel),
            "",
        ]
        if panel.comparisons:
            lines += [_comparison_table(panel, confidence), ""]
    return "\n".join(lines)


def _best_100(result: FigureResult) -> list[str]:
    best = result.best_100_episode
    values = best["best_100_episode"].dropna()
    thesis = result.spec.thesis_best_100_episode
    rows = [
        [
            method,
            len(g["best_100_episode"].dropna()),
            num(g["best_100_episode"].mean(), 2),
            num(g["best_100_episode"].std(), 2),
            num(g["best_100_episode"].max(), 2),
            num(thesis, 2),
        ]
        for method, g in best.groupby("method")
    ]
    note = "" if len(values) else " (no run has 100 episodes yet)"
    per_run = [
        f"- {method}, by seed: "
        + ", ".join(f"{int(r.seed)}: {num(r.best_100_episode, 2)}" for r in g.itertuples())
        + f" ({reaching(g['best_100_episode'], thesis)} of {plural(len(g), 'run')} reach "
        + f"{num(thesis, 2)})"
        for method, g in best.sort_values("seed").groupby("method")
    ]
    return [
        f"Best 100-episode average return per run (gym's measure: the best mean of 100 "
        f"consecutive episodes){note}:",
        "",
        table(["method", "runs", "mean", "sd", "best run", "thesis (one run)"], rows),
        "",
        *per_run,
        "",
    ]


def reaching(values: pd.Series, thesis: float | None) -> int:
    """How many runs' best 100-episode averages reach the thesis's."""
    return int((values >= thesis).sum()) if thesis is not None else 0


def _experiments(sweep: Sweep) -> str:
    lines = ["## Experiments", ""]
    runs = sweep.runs.set_index("run_dir")
    for exp in sweep.experiments:
        here = runs.loc[list(exp.run_dirs)]
        lines += [
            f"### `{shown_path(exp.root)}`",
            "",
            f"{plural(len(here), 'run')}; command:",
            "",
            "```sh",
            exp.command,
            "```",
            "",
        ]
        if exp.sweeper_params:
            lines += [
                "Sweeper parameters: "
                + ", ".join(f"`{k}={v}`" for k, v in exp.sweeper_params.items()),
                "",
            ]
        if exp.launcher:
            lines += [f"Launcher: `{exp.launcher}`.", ""]
        for (env, method), group in here.groupby(["env", "method"], dropna=False):
            config = sweep.configs.get(group.index[0]) or {}
            shown = {k: v for k, v in config.items() if k != "seed"}
            lines += [
                "<details>",
                f"<summary>{method} on {env}: seeds {seed_ranges(group['seed'])} "
                "(resolved config of the first run, seed aside)</summary>",
                "",
                "```yaml",
                yaml.safe_dump(shown, sort_keys=False).rstrip(),
                "```",
                "",
                "</details>",
                "",
            ]
    return "\n".join(lines)


def _versions(sweep: Sweep) -> str:
    used = sweep.runs.loc[sweep.runs["included"], "run_dir"]
    meta = pd.DataFrame([sweep.metadata.get(r, {}) for r in used])
    rows = []
    for key in sorted(c for c in meta if c.startswith("version.") or c == "git_commit"):
        counts = meta[key].value_counts()
        rows.append(
            [
                key.removeprefix("version."),
                ", ".join(
                    f"{v} ({plural(n, 'run')})" if len(counts) > 1 else str(v)
                    for v, n in counts.items()
                ),
            ]
        )
    return "\n".join(
        ["## Versions (from the runs' MCAP metadata)", "", table(["package", "version"], rows), ""]
    )


def _use(included: bool, truncated_to: float) -> str:
    if not included:
        return "excluded"
    if pd.isna(truncated_to):
        return "used"
    return f"truncated to {plural(int(truncated_to), 'iteration')}"


def _problems(sweep: Sweep) -> str:
    bad = sweep.problems
    lines = ["## Excluded or truncated runs", ""]
    if bad.empty:
        return "\n".join([*lines, "None: every run found is complete and used.", ""])
    rows = [
        [
            shown_path(r.run_dir),
            r.status,
            _use(r.included, r.truncated_to),
            r.reason,
        ]
        for r in bad.itertuples()
    ]
    return "\n".join([*lines, table(["run", "status", "use", "reason"], rows), ""])


CLAIMS_HEADER = (
    "figure", "claim", "pair", "env", "seeds", "iterations", "criterion", "primary metric",
    "margin", "effect (variant - reference): shift [signed-rank CI] against 0 and the margin; "
    "mean", "level (look)", "Holm p (Wilcoxon)", "verdict", "claim verdict",
)  # fmt: skip


def claims_table(results: Sequence[FigureResult], cfg: ReportConfig) -> str:
    """Each thesis claim's primary tests, a row each: the pair, env and criterion, the seeds
    and iterations it was tested at, the primary metric, the margin, the paired shift with the
    signed-rank CI at the family's level (the test's own, on which the verdict rests) and where
    it lies against 0 and the margin, and the mean difference; the Holm-adjusted p, the test's
    and the claim's verdict, and the criterion's secondary metrics (CI at the report's
    confidence, unadjusted p). Written to ``claims.md`` too."""
    rows = []
    for result in results:
        lengths = {p.env: p.length for p in result.panels}
        for claim in result.claims:
            rows += [
                [result.spec.key, claim.text, f"{claim.variant} vs {claim.reference}", test.env,
                 str(test.decision.effect.n), str(lengths[test.env]), test.criterion,
                 stats.METRICS[test.decision.effect.metric], num(test.decision.margin),
                 _primary_effect(test.decision), _level(claim), _p(test.decision.p_holm),
                 VERDICT_MARK[test.decision.verdict], VERDICT_MARK[claim.overall],
                 _secondary(claim, test)]
                for test in claim.tests
            ]  # fmt: skip
        if result.best_100_episode is not None:
            rows += _best_100_claims(result, cfg)
    if not rows:
        return ""
    level = f"{100 * cfg.confidence:g}%"
    return table([*CLAIMS_HEADER, f"secondary (variant - reference): shift [{level} CI], p"], rows)


def _level(claim: ClaimResult) -> str:
    """``a (look k of K, next: n seeds)``: the level the claim was tested at."""
    at = claim.look
    if at.index is None:
        return f"{at.alpha:.3g}"
    seeds = "/".join(map(str, at.looks))
    nxt = f"; undecided: {at.next_seeds} seeds next" if at.next_seeds else ""
    return f"{at.alpha:.3g} (look {at.index + 1} of {seeds}{nxt})"


def _primary_effect(decision: stats.Decision) -> str:
    """``shift [low, high] (level CI): where; mean m`` of a primary test's effect."""
    e = decision.effect
    if e.n == 0:
        return "–"
    where = _against(e, decision.margin)
    level = f"{100 * e.confidence:.3g}%"
    return f"{num(e.shift)} {ci(e.ci_low, e.ci_high)} ({level} CI){where}; mean {num(e.mean)}"


def _against(effect: stats.Effect, margin: float) -> str:
    """Where the CI lies against 0 and the margin, on the metric's better side."""
    low, high = effect.ci_low, effect.ci_high
    if not stats.HIGHER_IS_BETTER[effect.metric]:
        low, high = -high, -low
    if not (math.isfinite(low) and math.isfinite(high)):
        return ""
    if high < 0:
        return ": below 0"
    if not math.isfinite(margin):
        return ": above 0" if low > 0 else ": holds 0"
    if low > margin:
        return ": above the margin"
    if low > 0:
        return ": above 0, below the margin" if high < margin else ": above 0, holds the margin"
    return ": holds 0, below the margin" if high < margin else ": holds 0 and the margin"


def _secondary(claim: ClaimResult, test: ClaimTest) -> str:
    """The test's criterion's other metrics in its env: ``metric shift [low, high], p = p``."""
    metrics = CRITERIA[test.criterion]
    return (
        "; ".join(
            f"{stats.METRICS[e.metric]} {num(e.shift)} {ci(e.ci_low, e.ci_high)}, "
            f"p = {_p(e.p_value)}"
            for e in claim.secondary.get(test.env, [])
            if e.metric in metrics
        )
        or "–"
    )


def _best_100_claims(result: FigureResult, cfg: ReportConfig) -> list[list[str]]:
    """The thesis's one-run best 100-episode average as a claim: reproduced when the runs'
    mean reaches it, reached by some runs only when at least one does."""
    thesis = result.spec.thesis_best_100_episode
    lengths = {p.env: p.length for p in result.panels}
    rows = []
    for (method, env), g in result.best_100_episode.groupby(["method", "env"]):
        values = g["best_100_episode"].dropna().to_numpy()
        if not len(values):
            continue
        k = reaching(g["best_100_episode"], thesis)
        runs = plural(len(values), "run")
        verdict = "**reproduced**" if values.mean() >= thesis else (
            f"**reached by {k} of {runs}**" if k else "**not reproduced**")  # fmt: skip
        effect = f"best 100-episode average {num(values.mean(), 2)}"
        if len(values) >= stats.MIN_CI_RUNS:
            low, high = stats.bootstrap_ci(
                values, cfg.bootstrap_resamples, cfg.confidence, cfg.seed
            )
            effect += f" [{num(low, 2)}, {num(high, 2)}]"
        effect += f", best run {num(values.max(), 2)}; thesis (one run) {num(thesis, 2)}"
        rows.append(
            [result.spec.key, f"{method} reaches a best 100-episode average of {num(thesis, 2)}",
             method, env, str(len(values)), str(lengths.get(env, "–")), "–",
             "best 100-episode average", "–", effect, "–", verdict, verdict, "–"]
        )  # fmt: skip
    return rows


def _p(p: float) -> str:
    if not math.isfinite(p):
        return "–"
    return f"{p:.2g}" if p >= 0.001 else f"{p:.1e}"


def _claims_summary(results: Sequence[FigureResult], cfg: ReportConfig) -> str:
    text = claims_table(results, cfg)
    if not text:
        return ""
    return "\n".join(["## Thesis claims", "", text, ""])


def render(
    cfg: ReportConfig,
    sweep: Sweep,
    results: Sequence[FigureResult],
    out_dir: Path,
    command: str = "",
) -> str:
    """The whole ``report.md``."""
    runs = sweep.runs
    used = int(runs["included"].sum())
    header = [
        f"# Report `{cfg.name}`",
        "",
        *([f"Made by `{command}`.", ""] if command else []),
        f"{plural(len(runs), 'run')} found under "
        f"{', '.join(f'`{shown_path(d)}`' for d in cfg.sweep_dirs)}; "
        f"{used} used in the curves and statistics, "
        f"{int((runs['status'] != OK).sum())} left out "
        "(see [Excluded or truncated runs](#excluded-or-truncated-runs)).",
        "",
    ]
    parts = [
        "\n".join(header),
        _claims_summary(results, cfg),
        definitions(cfg),
        *(_figure_section(r, out_dir, cfg.confidence) for r in results),
        _experiments(sweep),
        _versions(sweep),
        _problems(sweep),
    ]
    return "\n".join(p for p in parts if p)
