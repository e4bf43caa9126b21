"""``make_report``: load sweeps, compute each figure's statistics, draw it, write ``report.md``."""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import re
import secrets
import shutil
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from hrl_trpo.report import figures, grid, stats
from hrl_trpo.report.catalog import CRITERIA, FIGURES, PRIMARY, Claim, FigureSpec, figure_spec
from hrl_trpo.report.config import Band, Export, ReportConfig, ReportError, checked
from hrl_trpo.report.load import Sweep, config_value, load
from hrl_trpo.report.markdown import claims_table, render
from hrl_trpo.report.results import (
    ClaimResult,
    ClaimTest,
    FigureResult,
    Look,
    Panel,
    claims_records,
)

X_AXES = ("iteration", "env_steps")
OWNED = (
    "report.md", "claims.md", "claims.json", "iterations.csv", "iterations.parquet", "runs.csv",
    "runs.parquet", *(f"*_return_vs_{x}.{ext}" for x in X_AXES for ext in ("png", "pdf")),
    "grid_*.png", "grid_*.pdf",
)  # fmt: skip
"""The files a report writes into its directory (glob patterns): what a new report of the same
name removes before it moves its own in; anything else there is kept."""

log = logging.getLogger("hrl_trpo.report")


@dataclass
class Report:
    out_dir: Path
    sweep: Sweep
    results: list[FigureResult]
    markdown: Path
    grids: list[grid.Grid] = field(default_factory=list)


def base_method(label: str) -> str:
    """``vanilla [algo.delta=0.01]`` -> ``vanilla``."""
    return label.split(" [", 1)[0]


def _ordered(present: Sequence[str], preferred: Sequence[str], key=lambda v: v) -> list[str]:
    rank = {p: i for i, p in enumerate(preferred)}
    return sorted(present, key=lambda v: (rank.get(key(v), len(rank)), v))


def _pairs(spec: FigureSpec, methods: Sequence[str]) -> list[tuple[str, str]]:
    """(variant, reference) labels to compare: every variant against every reference run."""
    if spec.reference is None:
        return []
    refs = [m for m in methods if base_method(m) == spec.reference]
    variants = [
        m
        for m in methods
        if m not in refs and (not spec.variants or base_method(m) in spec.variants)
    ]
    controls = [m for m in variants if base_method(m) == spec.control]
    treated = [m for m in variants if m not in controls]
    return [(v, r) for v in variants for r in refs] + [(v, c) for v in treated for c in controls]


def _natural(label: str) -> list[Any]:
    """``label`` split into text and numbers, so that 0.99 sorts before 0.9999 and 2 before 10."""
    parts = re.split(r"(-?\d+(?:\.\d+)?(?:e-?\d+)?)", label)
    return [(0, float(p), "") if i % 2 else (1, 0.0, p) for i, p in enumerate(parts)]


def _split_pairs(methods: Sequence[str]) -> list[tuple[str, str]]:
    """(variant, reference) labels of the arms of one method split by an override
    (``vanilla [algo.gamma=0.9999]`` vs ``vanilla [algo.gamma=0.99]``): each arm against
    every arm before it, the overrides' values in numeric order, paired by seed as any
    variant and its reference."""
    arms: dict[str, list[str]] = {}
    for m in methods:
        if m != base_method(m):
            arms.setdefault(base_method(m), []).append(m)
    ordered = [sorted(split, key=_natural) for split in arms.values()]
    return [(v, r) for split in ordered for i, v in enumerate(split) for r in split[:i]]


def _parameters(
    spec: FigureSpec, run_dirs: Sequence[str], configs: dict[str, dict[str, Any]]
) -> list[tuple[str, str, str]]:
    out = []
    for p in spec.parameters:
        values = {config_value(configs[r], p.key) for r in run_dirs} - {None}
        shown = ", ".join(str(v) for v in sorted(values, key=str)) or "–"
        out.append((p.label, shown, "–" if p.thesis is None else str(p.thesis)))
    return out


def _panel(
    curves: pd.DataFrame,
    env: str,
    methods: Sequence[str],
    pairs: Sequence[tuple[str, str]],
    cfg: ReportConfig,
) -> Panel:
    threshold = cfg.threshold_for(env)
    per_run = stats.run_metrics(curves, cfg.last_fraction, threshold)
    summary = stats.summarize(per_run, cfg.bootstrap_resamples, cfg.confidence, cfg.seed)
    rank = {m: i for i, m in enumerate(methods)}
    summary = summary.sort_values("method", key=lambda m: m.map(rank), kind="stable")
    comparisons = [
        stats.compare(per_run, v, r, metric, cfg.alpha, cfg.confidence)
        for v, r in pairs
        for metric in stats.METRICS
        if math.isfinite(threshold) or metric != "iters_to_threshold"
    ]
    length = int(curves["iteration"].max()) + 1
    return Panel(env, threshold, length, per_run, summary, comparisons)


def _claims(
    spec: FigureSpec,
    claimed: Sequence[tuple[str, str, Claim, bool]],
    panels: Sequence[Panel],
    cfg: ReportConfig,
) -> list[ClaimResult]:
    """Each pair's verdict on its claim (:func:`_claimed`, :func:`_claim_result`). The figure's
    claim follows the sequential rule from the thesis's seeds; a split claim has one look."""
    figure_plan = None
    if cfg.sequential and spec.thesis_seeds:
        figure_plan = stats.SequentialPlan.starting_at(spec.thesis_seeds, cfg.alpha)
    return [
        _claim_result(variant, reference, claim, None if split else figure_plan, panels, cfg)
        for variant, reference, claim, split in claimed
    ]


def _claim_result(
    variant: str,
    reference: str,
    claim: Claim,
    plan: stats.SequentialPlan | None,
    panels: Sequence[Panel],
    cfg: ReportConfig,
) -> ClaimResult:
    """One pair's verdict on ``claim``: its primary tests (every criterion in every env) as one
    Holm family at ``plan``'s level for its seeds (the report's ``alpha`` without a plan), the
    criteria per env, then all envs together; and the secondary metrics' effects at the
    report's confidence, unadjusted."""
    family = [(panel, name) for panel in panels for name in claim.criteria]
    differences = [
        stats.paired_differences(panel.per_run, variant, reference, PRIMARY[name])
        .sort_index()
        .to_numpy()
        for panel, name in family
    ]
    seeds = min(len(d) for d in differences)
    alpha, look = plan.level(seeds) if plan else (cfg.alpha, None)
    decisions = stats.decide_family(
        differences,
        [PRIMARY[name] for _, name in family],
        [claim.margin(panel.env, _bounds(cfg, panel.env)) for panel, _ in family],
        alpha,
    )
    tests = [
        ClaimTest(panel.env, name, decision)
        for (panel, name), decision in zip(family, decisions, strict=True)
    ]
    criteria = {panel.env: {} for panel in panels}
    for test in tests:
        criteria[test.env][test.criterion] = test.decision.verdict
    per_env = {env: stats.all_of(list(v.values())) for env, v in criteria.items()}
    primary = {PRIMARY[name] for name in claim.criteria}
    secondary = [m for name in claim.criteria for m in CRITERIA[name] if m not in primary]
    effects = {
        panel.env: _effects(panel, variant, reference, dict.fromkeys(secondary), cfg)
        for panel in panels
    }
    overall = stats.all_of(list(per_env.values()))
    at = Look(alpha)
    if plan is not None:
        at = Look(alpha, look, plan.looks, plan.next_seeds(overall, seeds))
    return ClaimResult(
        claim.text, variant, reference, criteria, per_env, overall, tests, effects, at
    )


def _claimed(
    spec: FigureSpec, pairs: Sequence[tuple[str, str]], methods: Sequence[str]
) -> list[tuple[str, str, Claim, bool]]:
    """``(variant, reference, claim, split)``: each pair on the figure's claim (its control
    claim against the control arm), then each split claim whose two arms were run."""
    out = []
    if spec.claim is not None:
        for variant, reference in pairs:
            claim = spec.claim
            if spec.control_claim is not None and base_method(reference) == spec.control:
                claim = spec.control_claim
            out.append((variant, reference, claim, False))
    for split in spec.split_claims:
        variant, reference = split.labels()
        if variant in methods and reference in methods:
            out.append((variant, reference, split.claim, True))
    return out


def _effects(
    panel: Panel, variant: str, reference: str, metrics: Iterable[str], cfg: ReportConfig
) -> list[stats.Effect]:
    """The pair's paired effects on ``metrics`` in ``panel`` (a metric without pairs left out),
    CIs at the report's confidence."""
    out = []
    for metric in metrics:
        d = stats.paired_differences(panel.per_run, variant, reference, metric).sort_index()
        if len(d):
            out.append(stats.paired_effect(d.to_numpy(), metric, cfg.confidence))
    return out


def _bounds(cfg: ReportConfig, env: str) -> tuple[float, float] | None:
    """``return_bounds`` of ``env``: the return range of an env the catalog does not know."""
    bounds = cfg.return_bounds.get(env)
    return (float(bounds[0]), float(bounds[1])) if bounds else None


def figure_result(sweep: Sweep, key: str, curves: pd.DataFrame, cfg: ReportConfig) -> FigureResult:
    """Statistics and figures of one figure's included runs (``curves`` = its rows)."""
    spec = figure_spec(key)
    envs = _ordered(curves["env"].unique().tolist(), spec.envs)
    methods = _ordered(curves["method"].unique().tolist(), spec.methods, base_method)
    pairs = _pairs(spec, methods)
    compared = pairs + [p for p in _split_pairs(methods) if p not in pairs]
    panels = [_panel(curves[curves["env"] == env], env, methods, compared, cfg) for env in envs]
    run_dirs = curves["run_dir"].unique().tolist()
    runs = sweep.runs[sweep.runs["run_dir"].isin(run_dirs)]
    best = None
    if spec.thesis_best_100_episode is not None:
        best = runs[["run_dir", "method", "env", "seed", "best_100_episode"]]
    result = FigureResult(
        spec=spec,
        envs=envs,
        methods=methods,
        parameters=_parameters(spec, run_dirs, sweep.configs),
        seeds=runs.groupby("method")["run_dir"].nunique().to_dict(),
        panels=panels,
        claims=_claims(spec, _claimed(spec, pairs, methods), panels, cfg),
        best_100_episode=best,
    )
    shown = [f"{label} {value}" for label, value, _ in result.parameters if value != "–"]
    subtitle = "; ".join([*shown, band_caption(cfg, curves, envs)])
    for x in X_AXES:
        result.figures[x] = figures.plot_curves(
            curves, x, envs, methods, spec.title, subtitle, cfg.band.value, cfg.return_bounds,
            cfg.confidence, cfg.smooth,
        )  # fmt: skip
    return result


def band_caption(cfg: ReportConfig, curves: pd.DataFrame, envs: Sequence[str]) -> str:
    """What a figure's curves and bands show: the mean and its band (clipped to which envs'
    return bounds), or only the mean where too few runs give no band (one run per method, or
    fewer than 3 for a CI); and the smoothing window, if any."""
    counts = curves.groupby(["env", "method"])["run_dir"].nunique()
    fewest, most = int(counts.min()), int(counts.max())
    if cfg.band is Band.ci:
        level = f"{100 * cfg.confidence:g}%"
        if most < stats.MIN_CI_RUNS:
            text = f"mean over seeds (no CI band: fewer than {stats.MIN_CI_RUNS} runs)"
        else:
            text = f"mean and its {level} bootstrap CI over seeds"
            if fewest < stats.MIN_CI_RUNS:
                text += f" (none below {stats.MIN_CI_RUNS} runs)"
    elif most == 1:
        text = "one run per method (no band)"
    else:
        text = "mean ± 1 sd over seeds"
        clipped = [env for env in envs if env in cfg.return_bounds]
        if cfg.band is not Band.raw and clipped:
            where = ", ".join(
                f"{env} [{cfg.return_bounds[env][0]:g}, {cfg.return_bounds[env][1]:g}]"
                for env in clipped
            )
            text += f", clipped to the return's bounds ({where})"
        if fewest == 1:
            text += " (no band for one run)"
    if cfg.smooth > 1:
        text = f"each run smoothed over a trailing window of {cfg.smooth} iterations; {text}"
    return text


def make_report(cfg: ReportConfig, out_dir: Path, command: str = "") -> Report:
    """Build ``out_dir/report.md`` with its figures (and the tidy data if ``cfg.export``).

    The report is written into a new directory beside ``out_dir`` and moved in once complete:
    a report that fails leaves ``out_dir`` as it was, and one that replaces an earlier report of
    the same name leaves none of the earlier one's files (:data:`OWNED`) behind."""
    cfg = checked(cfg)
    log.info("reading the runs under %s", ", ".join(map(str, cfg.sweep_dirs)))
    sweep = load(cfg.sweep_dirs, cfg.figure, cfg.incomplete, cfg.workers)
    curves = sweep.curves()
    if curves.empty:
        reasons = "; ".join(
            f"{Path(r.run_dir).name}: {r.reason}" for r in sweep.runs.head(3).itertuples()
        )
        raise ReportError(
            f"no usable run among the {len(sweep.runs)} found under "
            f"{', '.join(map(str, cfg.sweep_dirs))} ({reasons})"
        )
    if out_dir.exists() and not out_dir.is_dir():
        raise ReportError(f"out_dir={str(out_dir)!r} is a file, not a directory")
    made = [d for d in (out_dir.parent, *out_dir.parent.parents) if not d.exists()]
    try:
        out_dir.parent.mkdir(parents=True, exist_ok=True)
        staging = out_dir.parent / f".{out_dir.name or 'report'}.{secrets.token_hex(4)}.new"
        staging.mkdir()
    except OSError as e:
        raise ReportError(f"out_dir={str(out_dir)!r} cannot be created: {e.strerror}") from None
    try:
        report = _write(cfg, sweep, curves, staging, command)
        _move_in(staging, out_dir)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        for d in made:  # the directories made for it, deepest first, if still empty
            with contextlib.suppress(OSError):
                d.rmdir()
        raise
    return _moved(report, staging, out_dir)


def _write(
    cfg: ReportConfig, sweep: Sweep, curves: pd.DataFrame, out_dir: Path, command: str
) -> Report:
    """Every file of the report, into ``out_dir``; ``claims.md`` and ``claims.json`` only when
    a figure has a claim."""
    results = []
    for key in sorted(curves["figure"].unique(), key=lambda k: (k not in FIGURES, k)):
        log.info("%s: statistics and figures", key)
        result = figure_result(sweep, key, curves[curves["figure"] == key], cfg)
        for x, fig in result.figures.items():
            result.files[x] = figures.save(fig, out_dir / f"{key}_return_vs_{x}")
        results.append(result)
    swept = grid.grids(sweep, curves, cfg)
    for g in swept:
        fig = grid.plot(g, cfg.objective, cfg.confidence)
        name = f"grid_{g.figure}_{g.env}_{g.method}_{g.key}"
        stem = out_dir / name.replace("/", "_").replace(".", "-")
        g.files["png"], g.files["pdf"] = figures.save(fig, stem)
    if cfg.export is not Export.none:
        _export(sweep, out_dir, cfg.export)
    path = out_dir / "report.md"
    text = render(cfg, sweep, results, out_dir, command)
    claims = claims_table(results, cfg)
    if claims:
        (out_dir / "claims.md").write_text(claims)
        commits = sorted({str(c) for c in sweep.runs.get("git_commit", pd.Series()).dropna()})
        records = claims_records(results, commits)
        (out_dir / "claims.json").write_text(json.dumps(records, indent=1, allow_nan=True) + "\n")
    path.write_text(text + grid.markdown(swept, cfg.objective, cfg.confidence, out_dir))
    return Report(out_dir, sweep, results, path, swept)


def _move_in(staging: Path, out_dir: Path) -> None:
    """The finished report in ``staging`` made ``out_dir``: renamed if there is none yet, else
    the earlier report's files (:data:`OWNED`) removed and the new ones moved in, anything
    else in ``out_dir`` (a user's notes, other reports below it) kept."""
    if not out_dir.exists():
        staging.rename(out_dir)
        return
    for pattern in OWNED:
        for old in out_dir.glob(pattern):
            if old.is_file() or old.is_symlink():
                old.unlink()
    for new in staging.iterdir():
        os.replace(new, out_dir / new.name)
    staging.rmdir()


def _moved(report: Report, staging: Path, out_dir: Path) -> Report:
    """``report`` with its paths in ``staging`` made the same paths in ``out_dir``."""

    def move(path: Path) -> Path:
        return out_dir / path.relative_to(staging)

    for result in report.results:
        result.files = {x: [move(p) for p in paths] for x, paths in result.files.items()}
    for g in report.grids:
        g.files = {k: move(p) for k, p in g.files.items()}
    return Report(out_dir, report.sweep, report.results, move(report.markdown), report.grids)


def _export(sweep: Sweep, out_dir: Path, how: Export) -> None:
    """``iterations.<ext>`` (the tidy frame) and ``runs.<ext>`` (one row per run, with status)."""
    if how is Export.parquet:
        sweep.frame.to_parquet(out_dir / "iterations.parquet", index=False)
        sweep.runs.to_parquet(out_dir / "runs.parquet", index=False)
    else:
        sweep.frame.to_csv(out_dir / "iterations.csv", index=False)
        sweep.runs.to_csv(out_dir / "runs.csv", index=False)
