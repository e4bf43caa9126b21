"""A run's objective: computed as the report computes its metrics, returned and written."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir

from hrl_trpo.app.run import run
from hrl_trpo.config import CONF_DIR, ConfigError
from hrl_trpo.report import stats
from hrl_trpo.report.load import load
from hrl_trpo.sweeps.objective import OBJECTIVE_FILE, OBJECTIVES, ReportSettings, curve_metrics


def make_cfg(*overrides: str):
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose("config", overrides=list(overrides))


def test_curve_metrics_by_hand() -> None:
    r = np.array([[10.0, 20.0, 30.0, 40.0], [1.0, 2.0, 3.0, 4.0]])
    steps = np.array([[100, 200, 300, 400], [50, 100, 150, 200]])
    m = curve_metrics(r, steps, last_fraction=0.5, threshold=25.0)
    assert m["final"].tolist() == [35.0, 3.5] and m["auc"].tolist() == [25.0, 2.5]
    assert m["reached"].tolist() == [True, False]
    assert m["iters_to_threshold"].tolist() == [3.0, 4.0]  # the second censored at L
    assert m["steps_to_threshold"].tolist() == [300.0, 200.0]  # and at all its steps
    assert np.isnan(curve_metrics(r, steps, 0.5, math.nan)["steps_to_threshold"]).all()


@pytest.mark.parametrize("objective", OBJECTIVES)
def test_a_runs_objective_is_the_reports_metric_of_its_records(tmp_path: Path, objective) -> None:
    args = ("iterations=8", "algo.batch_steps=400", f"objective={objective}", "seed=4")
    summary = run(make_cfg(*args), tmp_path / "r", progress=False)
    written = json.loads((tmp_path / "r" / OBJECTIVE_FILE).read_text())
    assert written["objective"] == objective and written["direction"] == OBJECTIVES[objective]
    sweep = load([tmp_path])
    report = ReportSettings.load(CONF_DIR)
    per_run = stats.run_metrics(
        sweep.curves(), report.last_fraction, report.threshold_of("CartPole-v0")
    )
    expected = float(per_run[objective].iloc[0])
    assert summary.objective == expected == written["value"]


def test_a_threshold_is_reached_in_a_run_that_learns(tmp_path: Path) -> None:
    """At batch 5000 vanilla TRPO passes CartPole-v0's 195 within 30 iterations (seed 0): the
    threshold objectives are then not censored."""
    args = ("iterations=30", "objective=iters_to_threshold", "seed=0")
    summary = run(make_cfg(*args), tmp_path / "r", progress=False)
    assert 1 <= summary.objective < 30


def test_an_unknown_objective_is_refused() -> None:
    from hrl_trpo.config import validate

    with pytest.raises(ConfigError, match="objective='median' is invalid: must be one of auc"):
        validate(make_cfg("objective=median"))
