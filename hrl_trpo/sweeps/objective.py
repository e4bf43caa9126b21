"""A run's scalar objective (``objective=auc|final|iters_to_threshold|steps_to_threshold``),
computed from its per-iteration mean returns exactly as the report computes its metrics: the
report's :func:`hrl_trpo.report.stats.run_metrics` calls :func:`curve_metrics` too. numpy only,
so a run computes it without the report's imports."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from omegaconf import OmegaConf

OBJECTIVES = {
    "auc": "maximize",
    "final": "maximize",
    "iters_to_threshold": "minimize",
    "steps_to_threshold": "minimize",
}
"""Each objective and the direction a search optimises it in."""

OBJECTIVE_FILE = "objective.json"
STUDY_FILE = "study.db"
"""A search's Optuna study, in its sweep directory (the default storage)."""


def curve_metrics(
    returns: np.ndarray, steps: np.ndarray | None, last_fraction: float, threshold: float
) -> dict[str, np.ndarray]:
    """Per run (row of ``returns``, runs x iterations, one length L): ``final`` (mean of the
    last ``ceil(last_fraction * L)`` iterations), ``auc`` (mean of all), ``reached`` (some
    iteration's mean return >= ``threshold``), ``iters_to_threshold`` (the first such
    iteration, counted from 1; L when never: censored) and, with ``steps`` (env steps so far at
    each iteration), ``steps_to_threshold`` (env steps then; all of the run's when never)."""
    r = np.asarray(returns, dtype=float)
    length = r.shape[1]
    tail = max(1, math.ceil(last_fraction * length))
    hit = r >= threshold
    reached = hit.any(axis=1)
    first = hit.argmax(axis=1)
    out = {
        "final": np.nanmean(r[:, -tail:], axis=1),
        "auc": np.nanmean(r, axis=1),
        "iters_to_threshold": (
            np.where(reached, first + 1, length).astype(float)
            if math.isfinite(threshold)
            else np.full(len(r), np.nan)
        ),
        "reached": reached,
    }
    if steps is not None:
        s = np.asarray(steps, dtype=float)
        at = np.where(reached, first, length - 1)
        out["steps_to_threshold"] = (
            s[np.arange(len(s)), at] if math.isfinite(threshold) else np.full(len(r), np.nan)
        )
    return out


@dataclass(frozen=True)
class ReportSettings:
    """What the report's metrics depend on (``conf/report.yaml``): per-env thresholds, one
    threshold for every env (overrides them), and the final-performance fraction."""

    thresholds: dict[str, float]
    threshold: float | None
    last_fraction: float

    @classmethod
    def load(cls, conf_dir: Path) -> ReportSettings:
        cfg = OmegaConf.load(conf_dir / "report.yaml")
        return cls(
            {str(k): float(v) for k, v in cfg.thresholds.items()},
            None if cfg.threshold is None else float(cfg.threshold),
            float(cfg.last_fraction),
        )

    def threshold_of(self, env_id: str) -> float:
        return env_threshold(env_id, self.threshold, self.thresholds)


def env_threshold(env_id: str, threshold: float | None, thresholds: Mapping[str, float]) -> float:
    """``threshold`` if set, else the env's entry of ``thresholds``, else NaN (no threshold
    metric): the one rule of the report and of a run's objective."""
    if threshold is not None:
        return float(threshold)
    return float(thresholds.get(env_id, math.nan))


def run_objective(
    name: str, returns: np.ndarray, steps: np.ndarray, env_id: str, settings: ReportSettings
) -> float:
    """Objective ``name`` of one run from its per-iteration mean returns and env steps."""
    metrics = curve_metrics(
        returns[None], steps[None], settings.last_fraction, settings.threshold_of(env_id)
    )
    return float(metrics[name][0])
