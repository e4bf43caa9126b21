"""Grid sweeps in the report: runs of one method whose configs differ in swept values (e.g.
``-m algo=wgppi algo.beta=50,500,5000 'seed=range(10)'``) grouped by each swept key's values,
with the report's ``objective`` per value (mean, sd over seeds, bootstrap CI) as a table and a
plot. With several swept keys, each key's table averages over the others' values."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from hrl_trpo.config import flatten_config
from hrl_trpo.report import stats
from hrl_trpo.report.config import ReportConfig
from hrl_trpo.report.load import NOT_RUN_DEFINING, Sweep


@dataclass
class Grid:
    """One swept key of one method in one figure's env: ``table`` has one row per value."""

    figure: str
    env: str
    method: str
    key: str
    others: list[str]
    table: pd.DataFrame
    files: dict[str, Path] = field(default_factory=dict)


def _sort_key(value: Any) -> tuple[int, Any]:
    return (0, float(value)) if isinstance(value, int | float) else (1, str(value))


def grids(sweep: Sweep, curves: pd.DataFrame, cfg: ReportConfig) -> list[Grid]:
    """Every swept key of every method (runs of one ``algo.name`` and figure, per env)."""
    out = []
    for (figure, env), panel in curves.groupby(["figure", "env"], sort=True):
        per_run = stats.run_metrics(panel, cfg.last_fraction, cfg.threshold_for(env))
        per_run["base"] = per_run["method"].str.split(" [", n=1, regex=False).str[0]
        for base, group in per_run.groupby("base", sort=True):
            flat = pd.DataFrame(
                [flatten_config(sweep.configs[r]) for r in group.index], index=group.index
            ).drop(columns=list(NOT_RUN_DEFINING), errors="ignore")
            varying = [c for c in flat if flat[c].astype(str).nunique() > 1]
            for key in varying:
                table = _table(group[cfg.objective], flat[key], cfg)
                others = [k for k in varying if k != key]
                out.append(Grid(str(figure), str(env), str(base), key, others, table))
    return out


def _table(values: pd.Series, keys: pd.Series, cfg: ReportConfig) -> pd.DataFrame:
    rows = []
    for value in sorted(keys.unique(), key=_sort_key):
        x = values[keys == value].to_numpy(dtype=float)
        x = x[np.isfinite(x)]
        low, high = stats.bootstrap_ci(x, cfg.bootstrap_resamples, cfg.confidence, cfg.seed)
        rows.append(
            {
                "value": value,
                "n": len(x),
                "mean": float(x.mean()) if len(x) else math.nan,
                "sd": float(x.std(ddof=1)) if len(x) > 1 else math.nan,
                "ci_low": low,
                "ci_high": high,
            }
        )
    return pd.DataFrame(rows)


def plot(grid: Grid, objective: str, confidence: float) -> Any:
    """The objective against the key's values: mean with its CI, and ± 1 sd."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = grid.table
    numeric = all(isinstance(v, int | float) for v in t["value"])
    x = t["value"].astype(float).to_numpy() if numeric else np.arange(len(t))
    fig, ax = plt.subplots(figsize=(5, 3.5))
    mean = t["mean"].to_numpy(dtype=float)
    ci = np.stack([mean - t["ci_low"].to_numpy(float), t["ci_high"].to_numpy(float) - mean])
    ax.errorbar(x, mean, yerr=np.nan_to_num(ci), fmt="o-", capsize=4,
                label=f"mean, {int(confidence * 100)}% CI")  # fmt: skip
    sd = t["sd"].to_numpy(dtype=float)
    ax.fill_between(x, mean - sd, mean + sd, alpha=0.2, label="± 1 sd")
    if numeric and (x > 0).all() and x.max() / x.min() >= 100:
        ax.set_xscale("log")
    if not numeric:
        ax.set_xticks(x, [str(v) for v in t["value"]])
    ax.set_xlabel(grid.key)
    ax.set_ylabel(objective)
    ax.set_title(f"{grid.method}, {grid.env}")
    ax.legend()
    fig.tight_layout()
    return fig


def markdown(grid_list: list[Grid], objective: str, confidence: float, out_dir: Path) -> str:
    """The report's "Grid sweeps" section (empty without swept keys)."""
    if not grid_list:
        return ""
    level = int(confidence * 100)
    lines = [
        "",
        "## Grid sweeps",
        "",
        f"The `{objective}` of each run (as in the tables above), by swept value: mean, sd "
        f"over seeds and {level}% bootstrap CI (from {stats.MIN_CI_RUNS} seeds).",
    ]
    for g in grid_list:
        note = f" (averaged over {', '.join(f'`{k}`' for k in g.others)})" if g.others else ""
        lines += ["", f"### {g.figure}: `{g.method}` on {g.env}, by `{g.key}`{note}", ""]
        lines += [f"| `{g.key}` | n | mean | sd | {level}% CI |", "|---|---|---|---|---|"]
        for r in g.table.itertuples(index=False):
            lines.append(
                f"| {r.value} | {r.n} | {_g(r.mean)} | {_g(r.sd)} | "
                f"[{_g(r.ci_low)}, {_g(r.ci_high)}] |"
            )
        if "png" in g.files:
            lines += ["", f"![{g.key}]({g.files['png'].relative_to(out_dir)})"]
    return "\n".join(lines) + "\n"


def _g(v: float) -> str:
    return "–" if not math.isfinite(v) else f"{v:.4g}"
