"""Thesis-style learning curves: one panel per env, one line per method, mean ± 1 sd band.

Figures are built as ``matplotlib.figure.Figure`` objects (no pyplot, so no global state and
no display backend; PNG is rendered by Agg). Against env steps, each run is first linearly
interpolated onto a common grid, since runs differ in steps per iteration. A curve of one point
(runs of one iteration) is a marker with its band as an error bar; titles are wrapped to the
figure's width.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pandas as pd
import seaborn as sns
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import RendererAgg
from matplotlib.figure import Figure
from matplotlib.font_manager import FontProperties
from matplotlib.ticker import EngFormatter, MaxNLocator

GRID_POINTS = 200
X_LABELS = {"iteration": "iteration", "env_steps": "env steps"}


TITLE_SIZE = "medium"
TITLE_WIDTH = 0.94
"""The share of the figure's width a title line may take."""


def smoothed(curves: pd.DataFrame, window: int) -> pd.DataFrame:
    """``curves`` with each run's ``return_mean`` replaced by its mean over a trailing window of
    ``window`` iterations (fewer at a run's start); unchanged for ``window`` <= 1."""
    if window <= 1:
        return curves
    out = curves.sort_values(["run_dir", "iteration"], kind="stable").copy()
    out["return_mean"] = out.groupby("run_dir", sort=False)["return_mean"].transform(
        lambda s: s.rolling(window, min_periods=1).mean()
    )
    return out


def wrap_to_width(text: str, width_in: float, dpi: float, size: str | float = TITLE_SIZE) -> str:
    """``text`` with each of its lines broken at spaces so that none is wider than
    ``width_in`` inches in matplotlib's default font at ``size`` (measured by Agg)."""
    renderer = RendererAgg(1, 1, dpi)
    font = FontProperties(size=size)
    limit = width_in * dpi

    def width(s: str) -> float:
        return renderer.get_text_width_height_descent(s, font, ismath=False)[0]

    lines = []
    for paragraph in text.split("\n"):
        line = ""
        for word in paragraph.split(" "):
            trial = f"{line} {word}" if line else word
            if line and width(trial) > limit:
                lines.append(line)
                line = word
            else:
                line = trial
        lines.append(line)
    return "\n".join(lines)


def band_by_iteration(runs: pd.DataFrame) -> pd.DataFrame:
    """Mean, sd (ddof 1) and n of ``return_mean`` per iteration over the runs of one method."""
    band = runs.groupby("iteration")["return_mean"].agg(mean="mean", sd="std", n="count")
    return band.rename_axis("x").reset_index()


def band_by_env_steps(runs: pd.DataFrame, points: int = GRID_POINTS) -> pd.DataFrame:
    """Mean and sd over runs of ``return_mean`` interpolated onto a grid of env steps that
    every run covers (from the latest first point to the earliest last point)."""
    curves = [g.sort_values("env_steps") for _, g in runs.groupby("run_dir", sort=False)]
    start = max(float(c["env_steps"].iloc[0]) for c in curves)
    stop = min(float(c["env_steps"].iloc[-1]) for c in curves)
    grid = np.linspace(start, stop, points) if stop > start else np.array([stop])
    y = np.stack([np.interp(grid, c["env_steps"], c["return_mean"]) for c in curves])
    sd = y.std(axis=0, ddof=1) if len(curves) > 1 else np.full(len(grid), np.nan)
    return pd.DataFrame({"x": grid, "mean": y.mean(axis=0), "sd": sd, "n": len(curves)})


def matrix(runs: pd.DataFrame, x: str) -> np.ndarray:
    """``return_mean`` as runs x points, on the points :func:`band_by_iteration` or
    :func:`band_by_env_steps` uses."""
    if x == "iteration":
        return runs.pivot_table(
            index="run_dir", columns="iteration", values="return_mean"
        ).to_numpy()
    curves = [g.sort_values("env_steps") for _, g in runs.groupby("run_dir", sort=False)]
    grid = band_by_env_steps(runs)["x"].to_numpy()
    return np.stack([np.interp(grid, c["env_steps"], c["return_mean"]) for c in curves])


def ci_band(y: np.ndarray, confidence: float, resamples: int = 1000, seed: int = 0) -> tuple:
    """Percentile bootstrap CI of the mean of each column of ``y`` (runs x points), the same
    resampled runs for every point; NaN below 3 runs (as the report's tables)."""
    n = len(y)
    if n < 3:
        nan = np.full(y.shape[1], np.nan)
        return nan, nan
    picks = np.random.default_rng(seed).integers(0, n, size=(resamples, n))
    means = np.empty((resamples, y.shape[1]))
    for k in range(0, resamples, 100):  # chunks: resamples x runs x points at most 100 deep
        means[k : k + 100] = y[picks[k : k + 100]].mean(axis=1)
    tail = (1 - confidence) / 2 * 100
    return np.percentile(means, tail, axis=0), np.percentile(means, 100 - tail, axis=0)


def plot_curves(
    curves: pd.DataFrame,
    x: str,
    envs: Sequence[str],
    methods: Sequence[str],
    title: str,
    subtitle: str = "",
    kind: str = "sd",
    bounds: Mapping[str, Sequence[float]] | None = None,
    confidence: float = 0.95,
    smooth: int = 0,
) -> Figure:
    """One panel per env (in ``envs`` order), one line per method present, its mean and a band:
    ``kind`` ``sd`` or ``clipped`` (± 1 sd within the env's ``bounds``, the least and most a
    return can be, where known), ``raw`` (± 1 sd, never clipped) or ``ci`` (the bootstrap CI of
    the mean, :func:`ci_band`). ``smooth`` > 1 first averages each run over a trailing window of
    that many iterations (:func:`smoothed`).

    ``curves`` holds rows ``run_dir, env, method, iteration, env_steps, return_mean``. The legend
    gives each method's number of seeds.
    """
    bounds = bounds or {}
    curves = smoothed(curves, smooth)
    fig = Figure(figsize=(5.0 * len(envs), 4.0), layout="constrained")
    axes = fig.subplots(1, len(envs), squeeze=False)[0]
    colors = dict(zip(methods, sns.color_palette("colorblind", len(methods)), strict=True))
    band = band_by_iteration if x == "iteration" else band_by_env_steps
    for ax, env in zip(axes, envs, strict=True):
        panel = curves[curves["env"] == env]
        for method in methods:
            runs = panel[panel["method"] == method]
            if not runs.empty:
                label = f"{method} (n={runs['run_dir'].nunique()})"
                limits = bounds.get(env) if kind in ("sd", "clipped") else None
                _draw_method(ax, runs, band(runs), x, colors[method], label, kind, limits,
                             confidence)  # fmt: skip
        _label_panel(ax, panel, env, x)
    text = f"{title}\n{subtitle}" if subtitle else title
    width = fig.get_figwidth() * TITLE_WIDTH
    fig.suptitle(wrap_to_width(text, width, fig.dpi), fontsize=TITLE_SIZE)
    return fig


def _draw_method(
    ax: Axes,
    runs: pd.DataFrame,
    b: pd.DataFrame,
    x: str,
    color: object,
    label: str,
    kind: str,
    limits: Sequence[float] | None,
    confidence: float,
) -> None:
    """One method's mean line of ``runs`` (their band ``b``) and its band, ± 1 sd clipped to
    ``limits`` when given, or the bootstrap CI (``kind`` ``ci``); a single point is a marker
    with an error bar."""
    low, high = b["mean"] - b["sd"], b["mean"] + b["sd"]
    if limits is not None:
        low, high = (np.clip(v, *limits) for v in (low, high))
    elif kind == "ci":
        low, high = ci_band(matrix(runs, x), confidence)
    if len(b) == 1:
        mean = b["mean"].to_numpy()
        spread = np.nan_to_num([mean - np.asarray(low), np.asarray(high) - mean])
        ax.errorbar(b["x"], mean, yerr=spread, fmt="o", capsize=4, color=color, label=label)
        return
    ax.plot(b["x"], b["mean"], color=color, label=label)
    ax.fill_between(b["x"], low, high, color=color, alpha=0.2)


def _label_panel(ax: Axes, panel: pd.DataFrame, env: str, x: str) -> None:
    """An env's panel titled and labelled, its x ticks whole iterations or engineering steps
    (one tick where its runs have one point), with a grid and a legend."""
    ax.set_title(env)
    ax.set_xlabel(X_LABELS[x])
    if x == "env_steps":
        ax.xaxis.set_major_formatter(EngFormatter(sep=""))
    else:
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    if panel[x].nunique() == 1:  # runs of one iteration: one tick, at their point
        ax.set_xticks(panel[x].unique()[:1])
    ax.set_ylabel("batch mean return")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize="small")


def save(fig: Figure, stem: Path) -> list[Path]:
    """Write ``stem.png`` (150 dpi) and ``stem.pdf``; returns the two paths."""
    paths = [stem.with_suffix(".png"), stem.with_suffix(".pdf")]
    for path in paths:
        fig.savefig(path, dpi=150)
    return paths
