"""The report stage on synthetic sweeps written by RunLog with known numbers: the tidy frame,
the statistics (against numpy/scipy by hand), damaged runs, figures and report.md."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import platform
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
import scipy.stats
import yaml
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from hrl_trpo.app.cli import CONF_DIR
from hrl_trpo.app.run import run
from hrl_trpo.logs.mcaplog import EPISODE, ITERATION, RunLog
from hrl_trpo.report import stats
from hrl_trpo.report.build import make_report
from hrl_trpo.report.config import Band, Export, Incomplete, ReportConfig, ReportError, checked
from hrl_trpo.report.figures import band_by_env_steps, plot_curves
from hrl_trpo.report.load import (
    DUPLICATE,
    SALVAGED,
    UNREADABLE,
    Experiment,
    _figure,
    _override_values,
    discover,
    experiment,
    load,
    method_label,
    read_all,
    read_one,
)
from hrl_trpo.report.markdown import CLAIMS_HEADER, shown_path

ITERATIONS = 10
SEEDS = range(7)
THRESHOLD = 100.0
RESAMPLES = 500


def returns_of(algo: str, seed: int) -> np.ndarray:
    """vanilla: 10 i + seed; knn: 10 i + 2 seed + 20 (better by 20 + seed on every iteration)."""
    i = np.arange(ITERATIONS, dtype=float)
    return 10 * i + seed if algo == "vanilla" else 10 * i + 2 * seed + 20


def write_run(
    run_dir: Path,
    algo: str,
    seed: int,
    returns: Sequence[float],
    env: str = "CartPole-v0",
    iterations: int = ITERATIONS,
    experiment: str = "fig3_1",
    steps_per_iteration: int = 100,
    extra: dict[str, Any] | None = None,
    top: dict[str, Any] | None = None,
) -> Path:
    """A run dir as Hydra and hrl_trpo.app.run leave it: .hydra/{config,overrides}.yaml, the log."""
    config = {
        "algo": {"name": algo, "batch_steps": steps_per_iteration, "delta": 0.01, **(extra or {})},
        "env": {"id": env},
        "seed": seed,
        "iterations": iterations,
        **(top or {}),
    }
    overrides = [f"experiment={experiment}", f"algo={algo}", f"seed={seed}", "algo.delta=0.01"]
    (run_dir / ".hydra").mkdir(parents=True)
    (run_dir / ".hydra" / "config.yaml").write_text(yaml.safe_dump(config))
    (run_dir / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(overrides))
    metadata = {"algo": algo, "env": env, "seed": seed, "git_commit": "abc", "version.numpy": "2"}
    with RunLog(run_dir / "metrics.mcap", metadata, yaml.safe_dump(config)) as log:
        for i, ret in enumerate(returns):
            for j in range(2):
                log.write(
                    EPISODE,
                    {
                        "iteration": i,
                        "env_steps": steps_per_iteration * i + 50 * (j + 1),
                        "return": float(ret),
                        "length": 50,
                        "terminated": True,
                    },
                )
            log.write(
                ITERATION,
                {
                    "iteration": i,
                    "env_steps": steps_per_iteration * (i + 1),
                    "return_mean": float(ret),
                    "kl": math.nan if i == 0 else 0.005,
                    "accepted": i > 0,
                    "step_status": "accepted" if i > 0 else "line_search_failed",
                    "option_usage": [0.25, 0.75],
                },
            )
            log.flush()
    return run_dir


def write_sweep(root: Path, algos: Sequence[str] = ("vanilla", "knn")) -> Path:
    root.mkdir(parents=True)
    task = [f"algo={','.join(algos)}", "seed=range(7)", "experiment=fig3_1"]
    (root / "multirun.yaml").write_text(
        yaml.safe_dump({"hydra": {"overrides": {"task": task, "hydra": ["hydra.mode=MULTIRUN"]}}})
    )
    num = 0
    for algo in algos:
        for seed in SEEDS:
            write_run(root / f"{num}_algo={algo},seed={seed}", algo, seed, returns_of(algo, seed))
            num += 1
    return root


def options(*dirs: Path, **kw: Any) -> ReportConfig:
    kw = {"thresholds": {"CartPole-v0": THRESHOLD}, "bootstrap_resamples": RESAMPLES, **kw}
    return ReportConfig(sweep_dirs=[str(d) for d in dirs], **kw)


@pytest.fixture(scope="module")
def sweep_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_sweep(tmp_path_factory.mktemp("sweep") / "11-00-00_ab12cd")


def test_tidy_frame_has_one_row_per_run_and_iteration(sweep_dir: Path) -> None:
    sweep = load([sweep_dir])
    frame = sweep.frame
    assert len(frame) == 2 * len(SEEDS) * ITERATIONS
    assert list(frame.columns[:7]) == [
        "run_dir",
        "figure",
        "algo",
        "method",
        "env",
        "seed",
        "status",
    ]
    for column in ("experiment", "algo.delta", "iteration", "env_steps", "return_mean", "kl"):
        assert column in frame
    assert set(frame["figure"]) == {"fig3_1"} and set(frame["status"]) == {"ok"}
    assert frame["algo.delta"].eq(0.01).all()
    assert {"option_usage_0", "option_usage_1"} <= set(frame.columns)
    run = frame[(frame["method"] == "knn") & (frame["seed"] == 3)]
    np.testing.assert_array_equal(run["iteration"], np.arange(ITERATIONS))
    np.testing.assert_array_equal(run["return_mean"], returns_of("knn", 3))
    np.testing.assert_array_equal(run["env_steps"], 100 * np.arange(1, ITERATIONS + 1))
    assert math.isnan(run["kl"].iloc[0]) and run["kl"].iloc[1] == 0.005
    assert sweep.runs["included"].all() and len(sweep.runs) == 14
    assert sweep.experiments[0].command.startswith("python -m hrl_trpo -m algo=vanilla,knn")
    assert "hydra.mode" not in sweep.experiments[0].command
    pd.testing.assert_frame_equal(load([sweep_dir], workers=2).frame, frame)


def test_statistics_match_numpy_and_scipy(sweep_dir: Path, tmp_path: Path) -> None:
    report = make_report(options(sweep_dir, seed=7), tmp_path / "out")
    (result,) = report.results
    (panel,) = result.panels
    summary = panel.summary.set_index(["method", "metric"])
    seeds = np.array(SEEDS, dtype=float)
    expected = {
        # last 10% of 10 iterations = the last one; AUC = mean over the 10 iterations
        ("vanilla", "final"): 90 + seeds,
        ("knn", "final"): 110 + 2 * seeds,
        ("vanilla", "auc"): 45 + seeds,
        ("knn", "auc"): 65 + 2 * seeds,
        # vanilla never reaches 100 in 10 iterations (censored at 10); knn: at iteration 9 for
        # seeds 0-4 (80 + 2 s + 20 < 100 until i = 8), at 8 for seeds 5, 6 (70 + 2 s + 20 >= 100)
        ("vanilla", "iters_to_threshold"): np.full(len(seeds), 10.0),
        ("knn", "iters_to_threshold"): np.where(90 + 2 * seeds >= 100, 8.0, 9.0),
    }
    for key, x in expected.items():
        row = summary.loc[key]
        assert row["n"] == len(SEEDS)
        assert row["mean"] == pytest.approx(x.mean())
        assert row["std"] == pytest.approx(x.std(ddof=1))
        if np.ptp(x) == 0:
            assert (row["ci_low"], row["ci_high"]) == (x[0], x[0])
            continue
        ci = scipy.stats.bootstrap(
            (x,), np.mean, n_resamples=RESAMPLES, method="BCa", rng=np.random.default_rng(7)
        ).confidence_interval
        assert (row["ci_low"], row["ci_high"]) == pytest.approx((ci.low, ci.high))
    assert summary.loc[("knn", "iters_to_threshold"), "reached"] == len(SEEDS)
    assert summary.loc[("vanilla", "iters_to_threshold"), "reached"] == 0

    comparisons = {c.metric: c for c in panel.comparisons}
    assert set(comparisons) == {"final", "auc", "iters_to_threshold"}
    for metric in ("final", "auc"):
        d = expected[("knn", metric)] - expected[("vanilla", metric)]
        c = comparisons[metric]
        assert (c.variant, c.reference, c.n) == ("knn", "vanilla", len(SEEDS))
        assert c.p_value == pytest.approx(scipy.stats.wilcoxon(d).pvalue)
        assert c.mean_difference == pytest.approx(d.mean())
        assert c.shift == pytest.approx(np.median(stats.walsh_averages(d)))
        assert c.prob_improvement == 1.0 and c.outcome == "better"
    d = expected[("knn", "iters_to_threshold")] - expected[("vanilla", "iters_to_threshold")]
    c = comparisons["iters_to_threshold"]
    assert c.p_value == pytest.approx(scipy.stats.wilcoxon(d).pvalue)
    assert c.prob_improvement == 1.0  # fewer iterations is better

    (claim,) = result.claims
    assert claim.text.startswith("KNN converges faster and ends better")
    assert claim.criteria["CartPole-v0"] == {
        "converges faster": "supported",
        "ends better": "supported",
    }
    assert claim.overall == "supported"
    text = report.markdown.read_text()
    assert "**Claim**: KNN converges faster and ends better" in text and "**supported**" in text
    assert "python -m hrl_trpo -m algo=vanilla,knn" in text
    assert "None: every run found is complete and used." in text


def test_damaged_runs_are_named_and_left_out(sweep_dir: Path, tmp_path: Path) -> None:
    """A cut (footer-less) run and a garbage file: named with their reason, numbers unchanged."""
    bad = tmp_path / "bad"
    bad.mkdir()
    huge = np.full(ITERATIONS, 1000.0)  # would move every mean if it were mixed in
    cut = write_run(bad / "0_algo=knn,seed=7", "knn", 7, huge)
    data = (cut / "metrics.mcap").read_bytes()
    (cut / "metrics.mcap").write_bytes(data[: len(data) // 2])
    garbage = write_run(bad / "1_algo=vanilla,seed=7", "vanilla", 7, huge)
    (garbage / "metrics.mcap").write_bytes(b"not an mcap file at all" * 100)

    good = make_report(options(sweep_dir), tmp_path / "good")
    mixed = make_report(options(sweep_dir, bad), tmp_path / "mixed")
    runs = mixed.sweep.runs.set_index("run_dir")
    assert runs.loc[str(cut.resolve()), "status"] == SALVAGED
    assert "no footer" in runs.loc[str(cut.resolve()), "reason"]
    assert runs.loc[str(garbage.resolve()), "status"] == UNREADABLE
    assert "not an MCAP file" in runs.loc[str(garbage.resolve()), "reason"]
    assert not runs.loc[[str(cut.resolve()), str(garbage.resolve())], "included"].any()
    pd.testing.assert_frame_equal(
        good.results[0].panels[0].summary, mixed.results[0].panels[0].summary
    )
    text = mixed.markdown.read_text()
    section = text[text.index("## Excluded or truncated runs") :]
    assert shown_path(cut) in section and shown_path(garbage) in section  # wherever the cwd is
    assert "not an MCAP file" in section and "salvaged" in section


def test_truncate_policy_cuts_the_panel_to_its_shortest_run(
    sweep_dir: Path, tmp_path: Path
) -> None:
    short = write_run(tmp_path / "short" / "0_x", "knn", 7, returns_of("knn", 7)[:4])
    data = (short / "metrics.mcap").read_bytes()
    (short / "metrics.mcap").write_bytes(data[:-30])  # lose the footer
    report = make_report(
        options(sweep_dir, short.parent, incomplete=Incomplete.truncate), tmp_path / "out"
    )
    runs = report.sweep.runs
    assert runs["included"].all()
    (panel,) = report.results[0].panels
    assert panel.length == 4
    per_run = panel.per_run
    assert len(per_run) == 15
    van = per_run[per_run["method"] == "vanilla"].sort_values("seed")
    np.testing.assert_allclose(van["auc"], 15 + np.array(SEEDS))  # mean of 10 i + s, i < 4
    assert (runs["truncated_to"].dropna() == 4).sum() == 14
    assert "truncated to 4" in report.markdown.read_text()


def test_incomplete_and_duplicate_runs_are_excluded(tmp_path: Path) -> None:
    write_run(tmp_path / "a" / "0_s0", "vanilla", 0, returns_of("vanilla", 0))
    write_run(tmp_path / "b" / "0_s0", "vanilla", 0, returns_of("vanilla", 0))
    write_run(tmp_path / "a" / "1_s1", "vanilla", 1, returns_of("vanilla", 1)[:5])
    (tmp_path / "a" / "2_crashed" / ".hydra").mkdir(parents=True)
    (tmp_path / "a" / "2_crashed" / ".hydra" / "config.yaml").write_text("seed: 2\n")
    runs = load([tmp_path]).runs.set_index("seed")
    assert runs.loc[1, "status"] == "incomplete" and "5 of 10 iterations" in runs.loc[1, "reason"]
    assert runs.loc[2, "status"] == UNREADABLE and "no metrics.mcap" in runs.loc[2, "reason"]
    zero = runs.loc[0]
    assert sorted(zero["status"]) == [DUPLICATE, "ok"]
    assert zero["included"].sum() == 1


def test_a_log_with_missing_iteration_numbers_is_incomplete(tmp_path: Path) -> None:
    run_dir = write_run(tmp_path / "0_s", "vanilla", 0, returns_of("vanilla", 0)[:4], iterations=4)
    (run_dir / "metrics.mcap").unlink()
    config = yaml.safe_dump(yaml.safe_load((run_dir / ".hydra" / "config.yaml").read_text()))
    with RunLog(run_dir / "metrics.mcap", {"seed": "0"}, config) as log:
        for i in (0, 1, 3, 4):
            log.write(ITERATION, {"iteration": i, "env_steps": 100 * (i + 1), "return_mean": 1.0})
            log.flush()
    (row,) = load([tmp_path]).runs.itertuples()
    assert row.status == "incomplete" and row.reason == "iteration numbers are not 0, 1, ..., n-1"
    assert not row.included


def test_runs_of_one_method_with_different_settings_are_not_averaged(tmp_path: Path) -> None:
    for seed in range(2):
        for delta in (0.01, 0.001):
            write_run(
                tmp_path / f"d{delta}_s{seed}",
                "vanilla",
                seed,
                returns_of("vanilla", seed),
                extra={"delta": delta},
            )
    methods = load([tmp_path]).runs["method"]
    assert sorted(set(methods)) == ["vanilla [algo.delta=0.001]", "vanilla [algo.delta=0.01]"]


def test_threads_and_intervals_and_resume_do_not_make_another_method(tmp_path: Path) -> None:
    for seed in range(3):
        top = {"torch_threads": seed + 1, "progress_interval_s": 10.0 * seed,
               "checkpoint_interval_s": [None, 0.0, 60.0][seed], "resume": seed == 1}  # fmt: skip
        write_run(tmp_path / f"{seed}_s", "vanilla", seed, returns_of("vanilla", seed), top=top)
    assert set(load([tmp_path]).runs["method"]) == {"vanilla"}


def test_a_setting_added_since_a_run_was_logged_counts_as_its_default(tmp_path: Path) -> None:
    # seed 0 was logged before policy.init_scale existed; its default (0.0) is what it ran
    policies = [None, {"init_scale": 0.0}, {"init_scale": 0.0}, {"init_scale": 0.1}]
    for seed, policy in enumerate(policies):
        top = {"policy": policy} if policy else None
        write_run(tmp_path / f"{seed}_s", "vanilla", seed % 3, returns_of("vanilla", seed), top=top)
    methods = load([tmp_path]).runs.sort_values("run_dir")["method"].tolist()
    assert methods == ["vanilla [policy.init_scale=0.0]"] * 3 + ["vanilla [policy.init_scale=0.1]"]


def test_method_label() -> None:
    assert method_label({"algo": {"name": "vanilla"}}) == "vanilla"
    assert method_label({"algo": {"name": "wgppi", "baseline": "none"}}) == "wgppi"
    assert method_label({"algo": {"name": "wgppi", "baseline": "knn"}}) == "wgppi+knn"
    assert method_label({"algo": {"name": "knn", "baseline": "knn"}}) == "knn"
    assert method_label({}) == "?" and method_label({"algo": {"baseline": "knn"}}) == "?+knn"


def test_figures_have_one_line_per_method_in_each_panel(sweep_dir: Path, tmp_path: Path) -> None:
    report = make_report(options(sweep_dir), tmp_path / "out")
    (result,) = report.results
    for x, fig in result.figures.items():
        (ax,) = fig.axes
        labels = sorted(line.get_label() for line in ax.get_lines())
        assert labels == ["knn (n=7)", "vanilla (n=7)"], x
        assert ax.get_title() == "CartPole-v0"
        for path in result.files[x]:
            assert path.is_file() and path.stat().st_size > 1000
            assert f"]({path.name})" in report.markdown.read_text()
    curves = report.sweep.curves()
    two = pd.concat([curves.assign(env="CartPole-v1"), curves])
    fig = plot_curves(two, "iteration", ["CartPole-v0", "CartPole-v1"], ["knn", "vanilla"], "t")
    assert [len(ax.get_lines()) for ax in fig.axes] == [2, 2]


def test_env_steps_band_interpolates_each_run_onto_a_common_grid() -> None:
    runs = pd.DataFrame(
        {
            "run_dir": ["a"] * 3 + ["b"] * 2,
            "env_steps": [100.0, 200.0, 300.0, 150.0, 250.0],
            "return_mean": [1.0, 2.0, 3.0, 10.0, 20.0],
        }
    )
    band = band_by_env_steps(runs, points=5)
    grid = np.linspace(150, 250, 5)  # covered by both runs
    a, b = np.interp(grid, [100, 200, 300], [1, 2, 3]), np.interp(grid, [150, 250], [10, 20])
    np.testing.assert_allclose(band["x"], grid)
    np.testing.assert_allclose(band["mean"], (a + b) / 2)
    np.testing.assert_allclose(band["sd"], np.std([a, b], axis=0, ddof=1))


def test_export_and_bad_options(sweep_dir: Path, tmp_path: Path) -> None:
    report = make_report(options(sweep_dir, export=Export.parquet), tmp_path / "out")
    back = pd.read_parquet(tmp_path / "out" / "iterations.parquet")
    assert len(back) == len(report.sweep.frame)
    np.testing.assert_array_equal(back["return_mean"], report.sweep.frame["return_mean"])
    assert len(pd.read_parquet(tmp_path / "out" / "runs.parquet")) == 14
    make_report(options(sweep_dir, export=Export.csv), tmp_path / "csv")
    assert len(pd.read_csv(tmp_path / "csv" / "iterations.csv")) == len(report.sweep.frame)

    assert checked(ReportConfig(sweep_dirs=str(sweep_dir))).sweep_dirs == (sweep_dir,)
    with pytest.raises(ReportError, match="no such directory"):
        make_report(options(tmp_path / "nowhere"), tmp_path / "x")
    with pytest.raises(ReportError, match="holds no run"):
        make_report(options(tmp_path / "out"), tmp_path / "x")
    with pytest.raises(ReportError, match="figure='fig9'"):
        checked(options(sweep_dir, figure="fig9"))
    with pytest.raises(ReportError, match=r"name='\.\./x'"):
        checked(options(sweep_dir, name="../x"))
    assert checked(options(sweep_dir, name="quick/fig3_1", figure="demo")).figure == "demo"
    with pytest.raises(ReportError, match="last_fraction"):
        checked(options(sweep_dir, last_fraction=0.0))


def test_swimmer_figure_gives_the_best_100_episode_average(tmp_path: Path) -> None:
    for seed in range(2):
        returns = np.arange(60.0) + seed
        write_run(
            tmp_path / f"{seed}_s", "vanilla", seed, returns, "Swimmer-v5", 60, experiment="fig2_3"
        )
    report = make_report(options(tmp_path, bootstrap_resamples=50), tmp_path / "out")
    (result,) = report.results
    assert result.spec.key == "fig2_3" and result.claims == []
    best = result.best_100_episode.set_index("seed")["best_100_episode"]
    # two episodes per iteration, each with that iteration's return: the best window is the last
    expected = [np.repeat(np.arange(60.0) + s, 2)[-100:].mean() for s in range(2)]
    assert best.sort_index().tolist() == pytest.approx(expected)
    text = report.markdown.read_text()
    assert "Best 100-episode average return per run" in text and "211.06" in text
    assert f"- vanilla, by seed: 0: {expected[0]:.2f}, 1: {expected[1]:.2f} (0 of 2 runs" in text
    claims = (tmp_path / "out" / "claims.md").read_text()
    assert "vanilla reaches a best 100-episode average of 211.06" in claims
    assert "**not reproduced**" in claims
    assert f"best run {expected[1]:.2f}; thesis (one run) 211.06" in claims
    assert set(load([tmp_path], figure="fig3_2").runs["figure"]) == {"fig3_2"}


@pytest.mark.parametrize(
    "offsets,verdict",
    [((0, 0, 300), "**reached by 1 of 3 runs**"), ((200, 250, 300), "**reproduced**")],
)
def test_the_best_100_episode_claim_counts_the_runs_reaching_it(
    tmp_path: Path, offsets: tuple[int, ...], verdict: str
) -> None:
    for seed, offset in enumerate(offsets):
        returns = np.full(60, float(offset))
        write_run(tmp_path / f"{seed}_s", "vanilla", seed, returns, "Swimmer-v5", 60,
                  experiment="fig2_3")  # fmt: skip
    make_report(options(tmp_path, bootstrap_resamples=50), tmp_path / "out")
    claims = (tmp_path / "out" / "claims.md").read_text()
    assert verdict in claims and "| 3 | 60 |" in claims


def test_the_config_logged_in_the_mcap_file_wins_over_hydra_files(tmp_path: Path) -> None:
    """A real run of ``hrl_trpo.app.run`` whose ``.hydra/config.yaml`` is then edited to claim
    another algo, seed and batch size: the report reads the resolved config of the MCAP log."""
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose("config", ["seed=3", "iterations=2", "algo.batch_steps=100"])
    run_dir = tmp_path / "0_seed=3"
    run(cfg, run_dir, progress=False)
    wrong = OmegaConf.to_container(cfg)
    wrong["algo"] |= {"name": "knn", "baseline": "knn", "batch_steps": 5000}
    wrong["seed"] = 99
    (run_dir / ".hydra").mkdir()
    (run_dir / ".hydra" / "config.yaml").write_text(yaml.safe_dump(wrong))
    overrides = ["seed=3", "iterations=2", "algo.batch_steps=100"]
    (run_dir / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(overrides))

    sweep = load([tmp_path])
    frame = sweep.frame
    assert len(frame) == 2 and set(frame["status"]) == {"ok"}
    assert set(frame["algo"]) == {"vanilla"} and set(frame["method"]) == {"vanilla"}
    assert set(frame["seed"]) == {3} and frame["algo.batch_steps"].eq(100).all()
    assert (frame["env_steps"] >= 100).all() and (frame["env_steps"] < 5000).all()
    config = sweep.configs[str(run_dir.resolve())]
    assert config["algo"]["batch_steps"] == 100 and config["seed"] == 3


def test_hydra_config_is_used_when_the_log_holds_none(tmp_path: Path) -> None:
    run_dir = write_run(tmp_path / "0_s", "knn", 4, returns_of("knn", 4))
    (run_dir / "metrics.mcap").unlink()
    with RunLog(run_dir / "metrics.mcap", {"algo": "?", "seed": "0"}, "") as log:
        for i, ret in enumerate(returns_of("knn", 4)):
            log.write(ITERATION, {"iteration": i, "env_steps": 100 * (i + 1), "return_mean": ret})
            log.flush()
    (row,) = load([tmp_path]).runs.itertuples()
    assert (row.status, row.method, row.seed, row.env) == ("ok", "knn", 4, "CartPole-v0")
    assert row.algo == "knn"  # the Hydra config wins over the metadata's "?"


def test_best_100_episode_average_is_the_best_full_window(tmp_path: Path) -> None:
    """Two episodes per iteration. 50 iterations: exactly one window of 100, whose mean is
    the answer even though the first episodes are higher. 60 iterations peaking at iteration
    30: the best window is not the last one."""
    exact = 50 - np.arange(50.0)
    peaked = 100 - np.abs(np.arange(60.0) - 30)
    write_run(tmp_path / "0_a", "vanilla", 0, exact, "Swimmer-v5", 50, "fig2_3")
    write_run(tmp_path / "1_b", "vanilla", 1, peaked, "Swimmer-v5", 60, "fig2_3")
    write_run(tmp_path / "2_c", "vanilla", 2, exact[:49], "Swimmer-v5", 49, "fig2_3")
    best = load([tmp_path]).runs.set_index("seed")["best_100_episode"]
    assert best[0] == pytest.approx(exact.mean())
    episodes = np.repeat(peaked, 2)
    windows = np.convolve(episodes, np.full(100, 0.01), mode="valid")
    assert len(windows) == 21 and windows.argmax() not in (0, 20)
    assert best[1] == pytest.approx(windows.max())
    assert math.isnan(best[2])  # 98 episodes: no full window


def test_override_columns_take_the_resolved_config_value(tmp_path: Path) -> None:
    """``algo.delta=1e-2`` is the string '1e-2' to YAML; the column holds the config's 0.01.
    ``+experiment=`` (an appended override) still names the figure."""
    run_dir = write_run(tmp_path / "0_s", "vanilla", 0, returns_of("vanilla", 0))
    overrides = ["+experiment=fig3_2", "algo.delta=1e-2", "seed=0", "note=hello", "hydra.x=1"]
    (run_dir / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(overrides))
    frame = load([tmp_path]).frame
    assert frame["algo.delta"].map(type).eq(float).all() and frame["algo.delta"].eq(0.01).all()
    assert set(frame["figure"]) == {"fig3_2"} and set(frame["experiment"]) == {"fig3_2"}
    assert set(frame["note"]) == {"hello"} and "hydra.x" not in frame


def test_panels_are_per_figure_and_env(tmp_path: Path) -> None:
    """One method on two envs and two figures, with different lengths and settings per panel:
    neither split into labelled methods, nor marked duplicates, nor cut to another's length."""
    panels = [("fig3_1", "CartPole-v0", 10, 200), ("fig3_1", "Acrobot-v1", 6, 200)]
    panels.append(("fig3_2", "CartPole-v0", 8, 100))
    for f, env, iterations, steps in panels:
        for seed in range(2):
            write_run(
                tmp_path / f"{f}_{env}_{seed}",
                "vanilla",
                seed,
                returns_of("vanilla", seed)[:iterations],
                env,
                iterations,
                f,
                steps_per_iteration=steps,
            )
    sweep = load([tmp_path])
    runs = sweep.runs
    assert runs["included"].all() and set(runs["status"]) == {"ok"}
    assert set(runs["method"]) == {"vanilla"}
    assert runs["truncated_to"].isna().all()
    lengths = runs.groupby(["figure", "env"])["length"].unique()
    assert {k: v.tolist() for k, v in lengths.items()} == {
        (f, env): [iterations] for f, env, iterations, _ in panels
    }
    assert len(sweep.curves()) == 2 * (10 + 6 + 8)


def test_duplicates_keep_the_first_run_in_natural_order(tmp_path: Path) -> None:
    for num in (10, 9, 100):
        write_run(tmp_path / f"{num}_seed=0", "vanilla", 0, returns_of("vanilla", 0))
    found = discover([tmp_path])
    assert [d.name for d in found] == ["9_seed=0", "10_seed=0", "100_seed=0"]
    runs = load([tmp_path]).runs.set_index("run_dir")
    first = str((tmp_path / "9_seed=0").resolve())
    assert runs.loc[first, "status"] == "ok" and runs["included"].sum() == 1
    for num in (10, 100):
        row = runs.loc[str((tmp_path / f"{num}_seed=0").resolve())]
        assert row["status"] == DUPLICATE and row["reason"].endswith(first)


def test_experiment_reads_sweeper_parameters_and_launcher(tmp_path: Path) -> None:
    hydra = {
        "overrides": {
            "task": ["seed=0,1"],
            "hydra": ["hydra.mode=MULTIRUN", "hydra/launcher=x", "hydra.sweep.dir=/s"],
        },
        "sweeper": {"params": {"seed": "range(2)"}},
        "launcher": {"_target_": "hydra_plugins.joblib.JoblibLauncher"},
    }
    (tmp_path / "multirun.yaml").write_text(yaml.safe_dump({"hydra": hydra}))
    exp = experiment(tmp_path, ["a", "b"], [])
    assert exp.command == "python -m hrl_trpo -m seed=0,1 hydra/launcher=x hydra.sweep.dir=/s"
    assert exp.sweeper_params == {"seed": "range(2)"} and exp.run_dirs == ("a", "b")
    assert exp.launcher == "hydra_plugins.joblib.JoblibLauncher"
    single = experiment(tmp_path / "run", ["r"], ["seed=3", "algo=knn"])
    assert single.command == "python -m hrl_trpo seed=3 algo=knn" and not single.sweeper_params
    assert single == Experiment(tmp_path / "run", single.command, {}, "", ("r",))
    assert exp.root == tmp_path
    odd = tmp_path / "odd"  # a multirun.yaml without the hydra section
    odd.mkdir()
    (odd / "multirun.yaml").write_text("other: 1\n")
    assert experiment(odd, ["a"], ["seed=1"]) == Experiment(
        odd, "python -m hrl_trpo -m", {}, "", ("a",)
    )


def test_discover_errors_name_the_sweep_dir(tmp_path: Path) -> None:
    missing = tmp_path / "nowhere"
    with pytest.raises(ReportError) as e:
        discover([missing])
    assert str(e.value) == f"sweep dir {str(missing)!r} does not exist or is not a directory"
    (tmp_path / "empty").mkdir()
    with pytest.raises(ReportError) as e:
        discover([tmp_path / "empty"])
    assert str(e.value) == (
        f"sweep dir {str(tmp_path / 'empty')!r} holds no run (metrics.mcap or .hydra/config.yaml)"
    )


def test_discover_orders_runs_by_sweep_then_job_number(tmp_path: Path) -> None:
    """Job numbers sort numerically even when the override part holds underscores, and each
    sweep's runs stay together (``b/0`` after ``a/10``). A run with only a log is found too."""
    names = ["a/10_algo.batch_steps=1", "a/9_algo.batch_steps=1", "b/0_torch_threads=1", "b/x"]
    for name in names:
        (tmp_path / name / ".hydra").mkdir(parents=True)
        (tmp_path / name / ".hydra" / "config.yaml").write_text("seed: 0\n")
    (tmp_path / "b" / "log_only").mkdir()
    (tmp_path / "b" / "log_only" / "metrics.mcap").write_bytes(b"")
    found = [str(p.relative_to(tmp_path.resolve())) for p in discover([tmp_path])]
    assert found == [
        "a/9_algo.batch_steps=1",
        "a/10_algo.batch_steps=1",
        "b/0_torch_threads=1",
        "b/log_only",
        "b/x",
    ]


def test_runs_that_cannot_be_used_say_why(tmp_path: Path) -> None:
    """Bad Hydra YAML, no config anywhere, a log cut right after its header (no metadata),
    a log that is not MCAP: each a row with the reason, nothing raised."""
    bad_yaml = write_run(tmp_path / "0_bad_yaml", "vanilla", 0, returns_of("vanilla", 0))
    (bad_yaml / ".hydra" / "config.yaml").write_text("algo: [unclosed\n")
    no_config = tmp_path / "1_no_config"
    no_config.mkdir()
    with RunLog(no_config / "metrics.mcap", {"algo": "knn", "seed": "5"}, "") as log:
        log.write(ITERATION, {"iteration": 0, "env_steps": 100, "return_mean": 1.0})
    header_only = write_run(tmp_path / "2_header_only", "knn", 2, returns_of("knn", 2))
    log_bytes = (header_only / "metrics.mcap").read_bytes()
    (header_only / "metrics.mcap").write_bytes(log_bytes[:33])  # magic + header record
    not_mcap = write_run(tmp_path / "3_not_mcap", "knn", 3, returns_of("knn", 3))
    (not_mcap / "metrics.mcap").write_bytes(b"garbage" * 10)
    runs = load([tmp_path]).runs.set_index("run_dir")
    reason = {Path(d).name: r for d, r in runs["reason"].items()}
    assert set(runs["status"]) == {UNREADABLE} and not runs["included"].any()
    assert reason["0_bad_yaml"].startswith("bad .hydra files (ParserError: ")
    assert reason["1_no_config"] == "no config (.hydra/config.yaml nor MCAP attachment)"
    assert reason["2_header_only"] == (
        "no /iteration record; "
        "no footer: the file ends early (the run was killed or is still running)"
    )
    assert reason["3_not_mcap"] == "not an MCAP file (bad magic bytes)"
    row = runs.loc[str(header_only.resolve())]
    assert (row["method"], row["seed"], row["git_commit"]) == ("knn", 2, None)
    # no config at all: the method is the log's algo, else "?"
    assert runs.loc[str(no_config.resolve()), "method"] == "knn"
    assert runs.loc[str(bad_yaml.resolve()), "method"] == "?"


def test_run_rows_take_the_log_metadata(tmp_path: Path) -> None:
    run_dir = write_run(tmp_path / "0_s", "knn", 4, returns_of("knn", 4))
    (row,) = load([tmp_path]).runs.itertuples()
    assert row.git_commit == "abc" and row.sweep == str(run_dir.resolve())
    assert read_one(run_dir).figure == "fig3_1"
    assert read_all([run_dir])[0].figure == "fig3_1"


def test_curves_keep_the_frame_columns(sweep_dir: Path) -> None:
    sweep = load([sweep_dir])
    curves = sweep.curves()
    assert list(curves.columns) == list(sweep.frame.columns)
    pd.testing.assert_index_equal(curves.index, pd.RangeIndex(len(curves)))


def test_list_valued_settings_split_methods(tmp_path: Path) -> None:
    for seed in range(2):
        for hidden in ([32], [64, 64]):
            write_run(
                tmp_path / f"h{len(hidden)}_s{seed}",
                "vanilla",
                seed,
                returns_of("vanilla", seed),
                extra={"hidden_sizes": hidden},
            )
    methods = load([tmp_path]).runs["method"]
    assert sorted(set(methods)) == [
        "vanilla [algo.hidden_sizes=(32,)]",
        "vanilla [algo.hidden_sizes=(64, 64)]",
    ]


def test_a_finished_log_without_iterations_is_unreadable(tmp_path: Path) -> None:
    write_run(tmp_path / "0_s", "knn", 1, [])
    (row,) = load([tmp_path]).runs.itertuples()
    assert (row.status, row.reason) == (UNREADABLE, "no /iteration record")


def test_algo_falls_back_to_the_log_metadata(tmp_path: Path) -> None:
    run_dir = tmp_path / "0_s"
    run_dir.mkdir()
    metadata = {"algo": "knn", "env": "E", "seed": "5"}
    with RunLog(run_dir / "metrics.mcap", metadata, "x: 1\n") as log:
        log.write(ITERATION, {"iteration": 0, "env_steps": 100, "return_mean": 1.0})
    (row,) = load([tmp_path]).runs.itertuples()
    assert (row.algo, row.env, row.seed, row.figure) == ("knn", "E", 5, "runs")


def test_metric_columns_keep_strings_and_make_lists_float(tmp_path: Path) -> None:
    """A string metric stays one column; list entries are float columns even when the lists
    hold ints, and an iteration without the list gets NaN entries."""
    run_dir = write_run(tmp_path / "0_s", "vanilla", 0, [], iterations=3)
    (run_dir / "metrics.mcap").unlink()
    config = (run_dir / ".hydra" / "config.yaml").read_text()
    with RunLog(run_dir / "metrics.mcap", {"seed": "0"}, config) as log:
        for i in range(3):
            record = {"iteration": i, "env_steps": 10 * i, "return_mean": 1.0, "status": "ok"}
            record |= {"pair": [i, i + 1]} | ({"counts": [i, 2 * i], "flag": i > 1} if i else {})
            log.write(ITERATION, record)
    frame = load([tmp_path]).frame
    assert frame["status"].tolist() == ["ok"] * 3
    assert frame["counts_0"].dtype == "float64" and frame["counts_1"].dtype == "float64"
    np.testing.assert_array_equal(frame["counts_0"], [math.nan, 1.0, 2.0])
    np.testing.assert_array_equal(frame["counts_1"], [math.nan, 2.0, 4.0])
    assert frame["pair_0"].dtype == "float64" and frame["pair_1"].tolist() == [1.0, 2.0, 3.0]
    assert frame["flag"].tolist() == [None, False, True]


def test_worker_processes_read_the_same_runs(tmp_path: Path) -> None:
    """16 runs in 2 processes (chunks of 2) and in one per core: the same frame as one
    process, with the figure given to every worker."""
    for seed in range(16):
        write_run(tmp_path / f"{seed}_s", "vanilla", seed, [1.0 * seed, 2.0], iterations=2)
    serial = load([tmp_path], figure="fig3_2")
    assert set(serial.frame["figure"]) == {"fig3_2"} and len(serial.frame) == 32
    pd.testing.assert_frame_equal(load([tmp_path], figure="fig3_2", workers=2).frame, serial.frame)
    pd.testing.assert_frame_equal(load([tmp_path], figure="fig3_2", workers=0).frame, serial.frame)


def test_override_values_and_figure_by_hand() -> None:
    config = {"algo": {"delta": 0.01, "sub": {"a": 1}}, "seed": 3}
    overrides = [
        "algo.delta=1e-2",  # the config's value, not YAML's string '1e-2'
        "note=a=b",
        "bad=[unclosed",  # not YAML: the text
        "layers=[1,2]",
        "opts={a: 1}",
        "Xtra=1",
        "~gone",
        "hydra.job.chdir=true",
        "seed=3",
        "algo.sub=x",  # a config group: the text
        "+new=2",
    ]
    assert _override_values(overrides, config) == {
        "algo.delta": 0.01,
        "note": "a=b",
        "bad": "[unclosed",
        "layers": "[1, 2]",
        "opts": "{'a': 1}",
        "Xtra": 1,
        "algo.sub": "x",
        "new": 2,
    }
    assert _figure(["algo=knn", "seed=1", "+experiment=fig3_2"], "auto") == "fig3_2"
    assert _figure(["experiment=a=b"], "auto") == "a=b"
    assert _figure(["Xexperiment=fig3_1", "experiment="], "auto") == "runs"
    assert _figure(["experiment=fig3_1"], "demo") == "demo"


def test_runs_table_and_frame_layout_by_hand(tmp_path: Path) -> None:
    """An unreadable run sorted before two good ones: the good runs' rows are all in the
    frame, whose columns are the run columns, the sorted overrides, then the metrics in
    first-seen order (``iteration``, ``env_steps`` first); the runs table takes the last
    ``env_steps`` and ``wall_time`` and the configured iterations."""
    bad = tmp_path / "0_bad"
    (bad / ".hydra").mkdir(parents=True)
    (bad / ".hydra" / "config.yaml").write_text("algo: [unclosed\n")
    good = []
    for seed in (1, 2):
        run_dir = tmp_path / f"{seed}_good"
        config = {"algo": {"name": "knn"}, "env": {"id": "E"}, "seed": seed, "iterations": 3}
        (run_dir / ".hydra").mkdir(parents=True)
        overrides = [f"seed={seed}", "experiment=fig3_1", "algo.k=5", "+note=x"]
        (run_dir / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(overrides))
        with RunLog(run_dir / "metrics.mcap", {"git_commit": "abc"}, yaml.safe_dump(config)) as log:
            for i in range(3):
                record = {"return_mean": float(i), "env_steps": 100 * (i + 1), "iteration": i}
                log.write(ITERATION, record | {"wall_time": 1.5 * (i + 1), "kl": 0.1})
        good.append(str(run_dir.resolve()))
    sweep = load([tmp_path])
    runs = sweep.runs.set_index("run_dir")
    row = runs.loc[good[0]]
    assert (row["iterations"], row["logged"]) == (3, 3)
    assert (row["env_steps"], row["wall_time"]) == (300, 4.5)
    row = runs.loc[str(bad.resolve())]
    assert row["logged"] == 0 and math.isnan(row["env_steps"]) and math.isnan(row["wall_time"])
    assert pd.isna(row["iterations"])
    frame = sweep.frame
    assert list(frame.columns) == [
        *("run_dir", "figure", "algo", "method", "env", "seed", "status"),
        *("algo.k", "experiment", "note"),
        *("iteration", "env_steps", "return_mean", "wall_time", "kl"),
    ]
    assert frame["run_dir"].tolist() == [good[0]] * 3 + [good[1]] * 3
    pd.testing.assert_index_equal(frame.index, pd.RangeIndex(6))
    assert frame["iteration"].tolist() == [0, 1, 2, 0, 1, 2]
    assert sweep.metadata[good[1]] == {"git_commit": "abc"}


def test_labels_of_a_method_split_by_two_settings(tmp_path: Path) -> None:
    """The split method's runs are not the first rows: each gets its own label."""
    write_run(tmp_path / "0_knn", "knn", 0, returns_of("knn", 0))
    for seed, (delta, k) in enumerate([(0.01, 1), (0.02, 2)]):
        extra = {"delta": delta, "k": k}
        returns = returns_of("vanilla", seed)
        write_run(tmp_path / f"{seed + 1}_v", "vanilla", seed, returns, extra=extra)
    assert load([tmp_path]).runs["method"].tolist() == [
        "knn",
        "vanilla [algo.delta=0.01, algo.k=1]",
        "vanilla [algo.delta=0.02, algo.k=2]",
    ]


def test_truncate_keeps_an_incomplete_run_of_one_iteration(tmp_path: Path) -> None:
    write_run(tmp_path / "0_a", "vanilla", 0, returns_of("vanilla", 0))
    write_run(tmp_path / "1_b", "vanilla", 1, returns_of("vanilla", 1)[:1])
    runs = load([tmp_path], incomplete=Incomplete.truncate).runs.set_index("seed")
    assert runs.loc[1, "status"] == "incomplete" and runs["included"].all()
    assert runs["length"].tolist() == [1, 1] and runs.loc[0, "truncated_to"] == 1


def test_a_run_failed_at_a_bad_value_is_named_with_it(tmp_path: Path) -> None:
    run_dir = write_run(tmp_path / "0_s", "vanilla", 0, returns_of("vanilla", 0)[:4], iterations=4)
    (run_dir / "metrics.mcap").unlink()
    config = (run_dir / ".hydra" / "config.yaml").read_text()
    with RunLog(run_dir / "metrics.mcap", {"seed": "0"}, config) as log:
        for i in range(3):
            log.write(ITERATION, {"iteration": i, "env_steps": 100 * (i + 1), "return_mean": 1.0})
        log.write("/fault", {"iteration": 3, "env_steps": 320, "length": 20,
                             "detail": "reward nan at step 2", "action": "failed"})  # fmt: skip
    (row,) = load([tmp_path]).runs.itertuples()
    assert row.status == "incomplete" and not row.included
    assert row.reason == "3 of 4 iterations (failed at a bad value: reward nan at step 2)"


def test_a_sweep_whose_runs_were_all_killed_is_refused_in_one_line(tmp_path: Path) -> None:
    for seed in range(2):
        run_dir = write_run(tmp_path / f"{seed}_s", "vanilla", seed, returns_of("vanilla", seed))
        data = (run_dir / "metrics.mcap").read_bytes()
        (run_dir / "metrics.mcap").write_bytes(data[: data.rindex(b"PAR1") // 2])  # no footer
    with pytest.raises(ReportError, match=r"^no usable run among the 2 found under .*salvaged"):
        make_report(options(tmp_path), tmp_path / "out")


def test_the_runs_own_log_is_the_source_of_its_config_and_command(tmp_path: Path) -> None:
    """The report reads a run's config and overrides from its metrics.mcap: an edited
    .hydra/overrides.yaml does not move the run to another figure."""
    overrides = ["experiment=fig3_2", "seed=3", "iterations=2", "algo.batch_steps=50"]
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose("config", overrides=overrides)
    run_dir = tmp_path / "0_seed=3"
    run(cfg, run_dir, progress=False, overrides=overrides)
    (run_dir / ".hydra").mkdir()
    (run_dir / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(["experiment=fig3_1"]))
    (row,) = load([tmp_path]).runs.itertuples()
    assert row.figure == "fig3_2" and row.seed == 3


def test_a_two_value_two_seed_grid_is_grouped_by_value_with_its_table(tmp_path: Path) -> None:
    """``algo.beta=50,500`` x 2 seeds (and a second swept key): each value's AUC is the mean of
    its runs, a table row and a point of the plot; the other key is averaged over."""
    for beta, memory, seed in [(b, m, s) for b in (50.0, 500.0) for m in (10, 20) for s in (0, 1)]:
        returns = np.full(ITERATIONS, beta / 10 + memory + seed)
        write_run(tmp_path / f"b{beta}_m{memory}_s{seed}", "wgppi", seed, returns,
                  extra={"beta": beta, "memory": memory})  # fmt: skip
    report = make_report(options(tmp_path), tmp_path / "out")
    by_key = {g.key: g for g in report.grids}
    assert sorted(by_key) == ["algo.beta", "algo.memory"]
    beta = by_key["algo.beta"]
    assert (beta.method, beta.env, beta.others) == ("wgppi", "CartPole-v0", ["algo.memory"])
    assert beta.table["value"].tolist() == [50.0, 500.0]
    assert beta.table["n"].tolist() == [4, 4]
    assert beta.table["mean"].tolist() == [5 + 15 + 0.5, 50 + 15 + 0.5]
    low, high = beta.table.loc[0, ["ci_low", "ci_high"]]
    assert low < 20.5 < high
    assert by_key["algo.memory"].table["mean"].tolist() == [27.5 + 10 + 0.5, 27.5 + 20 + 0.5]
    text = report.markdown.read_text()
    assert (
        "### fig3_1: `wgppi` on CartPole-v0, by `algo.beta` (averaged over `algo.memory`)" in text
    )
    assert "| 50.0 | 4 | 20.5 |" in text and beta.files["png"].is_file()


def test_no_grid_section_without_swept_values(sweep_dir: Path, tmp_path: Path) -> None:
    report = make_report(options(sweep_dir), tmp_path / "out")
    assert report.grids == [] and "## Grid sweeps" not in report.markdown.read_text()


def test_a_clipped_band_stays_within_the_returns_bounds(tmp_path: Path) -> None:
    """CartPole-v0 returns at most 200: runs at 180 and 200 give a band of 190 ± 11.5 that
    crosses 200 as a raw ± sd, not as the default sd band (clipped), nor as a CI of the mean."""
    frame = pd.DataFrame(
        [
            {
                "run_dir": f"r{s}",
                "env": "CartPole-v0",
                "method": "vanilla",
                "iteration": i,
                "env_steps": 100 * (i + 1),
                "return_mean": 180.0 + 20 * (s % 2),
            }
            for s in range(4)
            for i in range(3)
        ]
    )
    bounds = {"CartPole-v0": [0.0, 200.0]}

    def top(kind: str) -> float:
        fig = plot_curves(frame, "iteration", ["CartPole-v0"], ["vanilla"], "t", "", kind, bounds)
        (band,) = fig.axes[0].collections
        return max(path.vertices[:, 1].max() for path in band.get_paths())

    assert top("raw") == pytest.approx(190 + np.std([180, 200, 180, 200], ddof=1))
    assert top("sd") == top("clipped") == 200.0
    assert 190 < top("ci") <= 200.0  # a CI of the mean: within the runs' range


def test_ci_band_is_the_bootstrap_of_the_mean_and_empty_below_three_runs() -> None:
    from hrl_trpo.report.figures import ci_band

    rng = np.random.default_rng(0)
    y = rng.normal(size=(20, 5))
    low, high = ci_band(y, 0.95, resamples=2000)
    mean, se = y.mean(axis=0), y.std(axis=0, ddof=1) / np.sqrt(20)
    assert np.all(low < mean) and np.all(mean < high)
    assert np.allclose(high - low, 2 * 1.96 * se, rtol=0.25)  # the normal approximation
    assert np.isnan(ci_band(y[:2], 0.95)[0]).all()


def test_a_censored_iterations_to_threshold_is_shown_as_censored(tmp_path: Path) -> None:
    """No run reaches the threshold: not "10.0 ± 0.0" but censored; some do: a lower bound."""
    for seed in range(3):
        write_run(tmp_path / f"v{seed}", "vanilla", seed, np.full(ITERATIONS, 1.0))
        reach = np.where(np.arange(ITERATIONS) >= 4, THRESHOLD + 1, 1.0) if seed else np.ones(10)
        write_run(tmp_path / f"k{seed}", "knn", seed, reach)
    text = make_report(options(tmp_path), tmp_path / "out").markdown.read_text()
    assert f"censored: none reached it in {ITERATIONS} iterations" in text
    assert "(1 censored at their length: a lower bound)" in text


def test_fig4_2_compares_alg4_with_its_control_arm_too(tmp_path: Path) -> None:
    """Alg. 3, Alg. 4 and Alg. 4 with memory 1: both Alg. 4 arms against Alg. 3 on the thesis's
    claim, and Alg. 4 against its control on the control claim."""
    for seed in range(6):
        base = np.linspace(0, 100, ITERATIONS)
        write_run(tmp_path / f"h{seed}", "hier", seed, base + seed, experiment="fig4_2")
        for algo, lift in (("hier_wgppi", 30.0), ("hier_wgppi_control", 10.0)):
            write_run(tmp_path / f"{algo}_{seed}", algo, seed, base + seed + lift,
                      experiment="fig4_2")  # fmt: skip
    (result,) = make_report(options(tmp_path), tmp_path / "out").results
    pairs = {(c.variant, c.reference): c for c in result.claims}
    assert set(pairs) == {
        ("hier_wgppi", "hier"),
        ("hier_wgppi_control", "hier"),
        ("hier_wgppi", "hier_wgppi_control"),
    }
    control = pairs[("hier_wgppi", "hier_wgppi_control")]
    assert control.text.startswith("WGPPI itself helps Alg. 4") and control.overall == "supported"
    assert pairs[("hier_wgppi_control", "hier")].text == "WGPPI helps hierarchical TRPO"


def claims_rows(out: Path) -> list[list[str]]:
    """The cells of ``claims.md``'s rows, its header checked."""
    lines = (out / "claims.md").read_text().splitlines()
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    assert header == [*CLAIMS_HEADER, "secondary (variant - reference): shift [95% CI], p"]
    return [[c.strip() for c in line.strip("|").split("|")] for line in lines[2:]]


def test_the_claims_table_gives_seeds_iterations_effect_ci_and_p(
    sweep_dir: Path, tmp_path: Path
) -> None:
    """knn - vanilla is 20 + seed at every iteration, seeds 0-6: both primary effects (AUC for
    "converges faster", final for "ends better") are 23, their CIs at 1 - 0.05/2 inside
    [20, 26], above the margin 10 (5% of CartPole-v0's 200); the exact Wilcoxon p of 7 positive
    differences, 2 / 2^7, Holm-adjusted over the family of 2: 4 / 2^7."""
    make_report(options(sweep_dir), tmp_path / "out")
    rows = claims_rows(tmp_path / "out")
    assert [r[6] for r in rows] == ["converges faster", "ends better"]
    for row, metric in zip(rows, ("AUC (mean return)", "final return"), strict=True):
        assert row[:6] == ["fig3_1", row[1], "knn vs vanilla", "CartPole-v0", "7", "10"]
        assert row[7:9] == [metric, "10.0"]
        assert row[10] == "0.05"  # 7 seeds: before the plan's first look (50), a = alpha
        assert row[12:14] == ["**supported**", "**supported**"]
        cell = re.fullmatch(
            r"([\d.]+) \[([\d.]+), ([\d.]+)\] \(97\.5% CI\): (.*); mean (.*)", row[9]
        )
        effect, low, high = (float(v) for v in cell.groups()[:3])
        assert effect == 23.0 and 20 <= low < 23 < high <= 26
        assert cell.group(4) == "above the margin" and cell.group(5) == "23.0"
        assert float(row[11]) == pytest.approx(4 / 2**7, abs=1e-3)
    # the secondary metric of "converges faster": iterations to threshold, unadjusted
    assert re.fullmatch(
        r"iterations to threshold -[\d.]+ \[-[\d.]+, -[\d.]+\], p = .+", rows[0][14]
    )
    assert rows[1][14] == "–"
    text = (tmp_path / "out" / "report.md").read_text()
    assert "## Thesis claims" in text and "Holm-adjusted" in text and "*undecided*" in text
    assert "| env | converges faster: AUC (mean return) | ends better: final return |" in text
    data = json.loads((tmp_path / "out" / "claims.json").read_text())
    assert [t["criterion"] for t in data["tests"]] == ["converges faster", "ends better"]
    for test, row in zip(data["tests"], rows, strict=True):  # the table's numbers, unrounded
        assert (test["seeds"], test["margin"], test["confidence"]) == (7, 10.0, 0.975)
        assert test["effect"] == 23.0 and test["ci_low"] <= 23.0 <= test["ci_high"]
        # the extreme Walsh averages: only 7 signs alike give p = 2/2^7 < 0.025
        assert (test["ci_low"], test["ci_high"]) == (20.0, 26.0)
        assert test["mean_difference"] == 23.0
        assert f"{test['p_holm']:.2g}" == row[11] and test["verdict"] == "supported"
        assert (test["alpha"], test["look"], test["looks"]) == (0.05, None, [50, 100])
        assert test["next_seeds"] == 50  # the plan's first look
    assert len(data["commits"]) == 1  # the runs' commit, for sittings set side by side
    assert data["machine"].endswith(f"({platform.machine()}, {os.cpu_count()} cores)")
    assert re.fullmatch(r"\d{4}-\d\d-\d\d", data["date"])


def write_pairs(root: Path, figure: str, algos: tuple[str, str], offsets: Sequence[float],
                envs: Sequence[str] = ("CartPole-v0",)) -> Path:  # fmt: skip
    """Per env and seed, ``algos[1]`` returns 10 i + 5 seed and ``algos[0]`` that plus the
    seed's offset, at every iteration."""
    for env in envs:
        for seed, offset in enumerate(offsets):
            base = 10 * np.arange(ITERATIONS, dtype=float) + 5 * seed
            for algo, lift in zip(algos, (offset, 0.0), strict=True):
                write_run(root / f"{env}_{algo}_{seed}", algo, seed, base + lift, env,
                          experiment=figure)  # fmt: skip
    return root


SPREAD = np.round(8 + 25 * np.random.default_rng(1).normal(size=50), 1)
"""50 per-seed AUC differences with mean 7.1 and Wilcoxon p = 0.012: below alpha = 0.05,
above the first look's O'Brien-Fleming level (0.0056 at 50 of 50, 100 seeds)."""


@pytest.mark.parametrize(
    ("sequential", "verdict", "level", "next_seeds"),
    [(True, "undecided", "0.00557 (look 1 of 50/100; undecided: 100 seeds next)", 100),
     (False, "supported", "0.05", None)],
)  # fmt: skip
def test_a_claim_is_tested_at_its_look_and_says_how_many_seeds_it_needs_next(
    tmp_path: Path, sequential: bool, verdict: str, level: str, next_seeds: int | None
) -> None:
    """Fig. 3.2's claim at its thesis's 50 seeds: at the first look's level the effect is not
    significant, so it is undecided and needs 100 seeds; one fixed-sample test at 0.05 calls
    it supported."""
    write_pairs(tmp_path / "runs", "fig3_2", ("wgppi", "vanilla"), SPREAD)
    opts = options(tmp_path / "runs", sequential=sequential)
    (claim,) = make_report(opts, tmp_path / "out").results[0].claims
    assert claim.overall == verdict and claim.look.next_seeds == next_seeds
    (row,) = claims_rows(tmp_path / "out")
    assert row[10] == level
    (test,) = json.loads((tmp_path / "out" / "claims.json").read_text())["tests"]
    assert test["next_seeds"] == next_seeds and test["look"] == (0 if sequential else None)
    method = "O'Brien-Fleming spending" if sequential else "One fixed-sample test per claim"
    assert method in (tmp_path / "out" / "report.md").read_text()


@pytest.mark.parametrize(
    ("offsets", "verdict", "where"),
    [
        # a mean of 6.7 with a wide spread: the CI holds 0 and the margin
        ((30.0, -25.0, 20.0, -15.0, 40.0, -10.0), "undecided", "holds 0 and the margin"),
        # a mean of 0 within +-2: reliably smaller than the margin of 10
        ((1.0, -1.0, 0.5, -0.5, 2.0, -2.0), "not supported", "holds 0, below the margin"),
        # all 6 ahead (p = 2/64): the CI spans them, from the smallest, 10, the margin
        ((30.0, 25.0, 20.0, 15.0, 40.0, 10.0), "supported", "above 0, holds the margin"),
        ((30.0, 25.0, 20.0, 15.0, 40.0, 11.0), "supported", "above the margin"),
    ],
)
def test_a_claim_is_supported_not_supported_or_undecided_against_its_margin(
    tmp_path: Path, offsets: tuple[float, ...], verdict: str, where: str
) -> None:
    """Fig. 3.2's claim (AUC, margin 10 on CartPole-v0) at 6 seeds, one test."""
    write_pairs(tmp_path / "runs", "fig3_2", ("wgppi", "vanilla"), offsets)
    report = make_report(options(tmp_path / "runs"), tmp_path / "out")
    (claim,) = report.results[0].claims
    (test,) = claim.tests
    assert (test.env, test.criterion, test.decision.effect.metric) == (
        "CartPole-v0", "converges faster", "auc"
    )  # fmt: skip
    assert test.decision.margin == 10.0 and test.decision.effect.confidence == pytest.approx(0.95)
    assert test.decision.effect.mean == pytest.approx(np.mean(offsets))
    assert claim.overall == test.decision.verdict == verdict
    (row,) = claims_rows(tmp_path / "out")
    assert row[9].endswith(f": {where}; mean {np.mean(offsets):.1f}")
    assert row[12] == row[13] == f"**{verdict}**"
    assert f"(wgppi vs vanilla): **{verdict}**." in report.markdown.read_text()


def test_the_arms_of_a_split_method_get_the_paired_comparison(tmp_path: Path) -> None:
    """Fig. 2.3's vanilla at algo.gamma 0.99 and 0.9999, 8 seeds each (no reference): the
    0.9999 arm against the 0.99 arm, paired by seed, on each metric, as a variant against its
    reference: its per-seed differences (the offsets, one negative) give the mean, the shift,
    its signed-rank CI and the Wilcoxon p; the table shows them. The catalog's split claim on
    these arms (γ = 0.9999 ends better) is decided in one look at alpha: p = 4/256 < 0.05."""
    offsets = np.array([30.0, 45, -12, 60, 25, 50, 35, 40])
    for seed, offset in enumerate(offsets):
        base = 10 * np.arange(ITERATIONS, dtype=float) + 5 * seed
        for gamma, lift in ((0.99, 0.0), (0.9999, offset)):
            write_run(tmp_path / "runs" / f"g{gamma}_{seed}", "vanilla", seed, base + lift,
                      experiment="fig2_3", extra={"gamma": gamma})  # fmt: skip
    report = make_report(options(tmp_path / "runs"), tmp_path / "out")
    (result,) = report.results
    (claim,) = result.claims
    assert claim.text == "γ = 0.9999 ends better than the preset's γ = 0.99"
    assert (claim.variant, claim.reference) == (
        "vanilla [algo.gamma=0.9999]",
        "vanilla [algo.gamma=0.99]",
    )
    (test,) = claim.tests
    assert test.criterion == "ends better" and test.decision.effect.metric == "final"
    assert test.decision.p_holm == pytest.approx(4 / 256) and claim.look.looks == ()
    assert claim.overall == "supported"
    low, high = stats.signed_rank_ci(offsets, 0.95)
    (panel,) = result.panels
    for metric in ("final", "auc"):
        (c,) = [c for c in panel.comparisons if c.metric == metric]
        assert (c.variant, c.reference) == (
            "vanilla [algo.gamma=0.9999]",
            "vanilla [algo.gamma=0.99]",
        )
        assert c.n == 8 and c.mean_difference == pytest.approx(offsets.mean())
        assert c.shift == pytest.approx(stats.hodges_lehmann(offsets))
        assert (c.ci_low, c.ci_high) == pytest.approx((low, high)) and low > 0
        assert c.p_value == pytest.approx(scipy.stats.wilcoxon(offsets).pvalue)
        assert c.p_value == pytest.approx(4 / 256) and c.outcome == "better"
        assert c.prob_improvement == 7 / 8
    text = report.markdown.read_text()
    row = "| vanilla [algo.gamma=0.9999] vs vanilla [algo.gamma=0.99] | final return | 8 | 34.12 |"
    assert row in text and "shift [95% CI]" in text


def test_a_split_claim_needs_both_of_its_arms(tmp_path: Path) -> None:
    """Fig. 2.3 split by another key (algo.delta), or with γ = 0.9999 against 0.999: the
    comparison is made, but the catalog's γ claim names other arms, so no claim is decided."""
    for key, values in (("delta", (0.01, 0.02)), ("gamma", (0.999, 0.9999))):
        runs = tmp_path / key / "runs"
        for seed in range(6):
            for value in values:
                curve = 10 * np.arange(ITERATIONS, dtype=float) + seed + 1000 * value
                write_run(runs / f"{value}_{seed}", "vanilla", seed, curve,
                          experiment="fig2_3", extra={key: value})  # fmt: skip
        report = make_report(options(runs), tmp_path / key / "out")
        (result,) = report.results
        assert result.claims == []
        assert {c.metric for c in result.panels[0].comparisons} >= {"final", "auc"}


def test_a_claim_over_three_envs_is_one_holm_family(tmp_path: Path) -> None:
    """Fig. 3.1's claim in its three envs at 7 seeds: 6 primary tests, each with the smallest
    p 7 pairs can give (1/64 < 0.05), which Holm lifts to 6/64 > 0.05 for all; the CIs are at
    1 - 0.05/6, where 1/64 rejects no shift, so they are unbounded: every test is undecided,
    none not supported."""
    envs = ("CartPole-v0", "CartPole-v1", "Acrobot-v1")
    write_pairs(tmp_path / "runs", "fig3_1", ("knn", "vanilla"), 100.0 + np.arange(7), envs)
    (result,) = make_report(options(tmp_path / "runs"), tmp_path / "out").results
    (claim,) = result.claims
    assert [(t.env, t.criterion) for t in claim.tests] == [
        (env, c) for env in envs for c in ("converges faster", "ends better")
    ]
    for test in claim.tests:
        d = test.decision
        assert d.effect.p_value == pytest.approx(1 / 64) and d.p_holm == pytest.approx(6 / 64)
        assert d.effect.confidence == pytest.approx(1 - 0.05 / 6)
        assert d.effect.shift == pytest.approx(103.0) and d.verdict == "undecided"
        assert (d.effect.ci_low, d.effect.ci_high) == (-math.inf, math.inf)
    assert [t.decision.margin for t in claim.tests] == [10.0, 10.0, 25.0, 25.0, 25.0, 25.0]
    assert claim.per_env == dict.fromkeys(envs, "undecided") and claim.overall == "undecided"
    rows = claims_rows(tmp_path / "out")
    assert [r[3] for r in rows] == [env for env in envs for _ in range(2)]
    assert all(r[11] == "0.094" and r[9] == "103.0 [-∞, ∞] (99.2% CI); mean 103.0" for r in rows)


def test_the_schema_defaults_are_conf_report_yaml() -> None:
    """``ReportConfig()`` (the Python API, ``--help``) has the defaults the CLI composes."""
    with initialize_config_dir(str(CONF_DIR), version_base="1.3"):
        composed = OmegaConf.to_container(compose("report", ["sweep_dirs=x"]))
    for f in dataclasses.fields(ReportConfig):
        if f.name == "sweep_dirs":
            continue
        default = getattr(ReportConfig(), f.name)
        assert composed[f.name] == default, f.name


def suptitle(fig: Any) -> str:
    """A figure's title and caption as one line (unwrapped)."""
    return " ".join(fig._suptitle.get_text().split())


def test_a_reused_name_replaces_the_earlier_report_and_keeps_other_files(
    tmp_path: Path,
) -> None:
    """A grid sweep's report, then a report without grids (and without a claim) of the same
    name: none of the first one's figures, grids or claims are left; a file of the user's and
    a report below it are kept; no staging directory is left beside it."""
    grid_runs = tmp_path / "grid"
    for beta, seed in [(b, s) for b in (50.0, 500.0) for s in (0, 1)]:
        write_run(grid_runs / f"b{beta}_s{seed}", "wgppi", seed, np.full(ITERATIONS, beta),
                  extra={"beta": beta}, experiment="fig3_2")  # fmt: skip
        write_run(grid_runs / f"v{beta}_s{seed}", "vanilla", seed, np.full(ITERATIONS, 1.0),
                  experiment="fig3_2")  # fmt: skip
    out = tmp_path / "reports" / "same"
    first = make_report(options(grid_runs), out)
    assert first.grids and list(out.glob("grid_*.png")) and (out / "claims.md").is_file()
    (out / "notes.txt").write_text("mine")
    (out / "below").mkdir()
    (out / "below" / "report.md").write_text("another report")
    plain = tmp_path / "plain"
    write_run(plain / "0_v", "vanilla", 0, np.arange(3.0), iterations=3, experiment="demo")
    second = make_report(options(plain), out)
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted(
        ["below", "notes.txt", "report.md"]
        + [f"demo_return_vs_{x}.{e}" for x in ("iteration", "env_steps") for e in ("png", "pdf")]
    )
    assert (out / "below" / "report.md").read_text() == "another report"
    assert [p.name for p in out.parent.iterdir()] == ["same"]
    assert second.markdown == out / "report.md" and second.markdown.is_file()
    assert all(
        p.parent == out and p.is_file() for ps in second.results[0].files.values() for p in ps
    )
    assert "No thesis claim" not in second.markdown.read_text()


def test_a_failed_report_leaves_the_earlier_one_and_writes_nothing(
    sweep_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "reports" / "r"
    make_report(options(sweep_dir), out)
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    def broken(*args: Any, **kwargs: Any) -> None:
        raise RuntimeError("disk full")

    monkeypatch.setattr("hrl_trpo.report.build.render", broken)
    with pytest.raises(RuntimeError, match="disk full"):
        make_report(options(sweep_dir), out)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert [p.name for p in out.parent.iterdir()] == ["r"]
    with pytest.raises(RuntimeError, match="disk full"):
        make_report(options(sweep_dir), tmp_path / "new" / "deep" / "r")
    assert not (tmp_path / "new").exists()


def test_report_md_shows_directories_relative_to_the_cwd(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    write_sweep(tmp_path / "runs" / "sweep")
    write_run(tmp_path / "runs" / "sweep" / "99_broken", "vanilla", 99, [1.0, 2.0], iterations=5)
    report = make_report(options(tmp_path / "runs" / "sweep"), tmp_path / "reports" / "r")
    text = report.markdown.read_text()
    assert re.search(r"^### `runs/sweep`$", text, re.M), text
    assert "| runs/sweep/99_broken |" in text
    assert str(tmp_path) not in text


def test_one_iteration_and_one_run_are_drawn_and_said_as_such(tmp_path: Path) -> None:
    """Runs of one iteration: "1 iteration", each method a marker (its sd an error bar);
    one run per method: no "mean ± 1 sd" in the caption."""
    for algo in ("vanilla", "knn"):
        for seed in (0, 1):
            write_run(tmp_path / "two" / f"{algo}{seed}", algo, seed, [10.0 + 5 * seed],
                      iterations=1)  # fmt: skip
        write_run(tmp_path / "one" / algo, algo, 0, [10.0, 20.0], iterations=2)
    report = make_report(options(tmp_path / "two"), tmp_path / "out2")
    text = report.markdown.read_text()
    assert "1 iteration per run;" in text and "1 iterations" not in text
    (result,) = report.results
    for fig in result.figures.values():
        (ax,) = fig.axes
        points = [c for c in ax.containers if c.get_label().endswith("(n=2)")]
        assert len(points) == 2  # an error bar each: the point and its ± 1 sd
        for point in points:
            line, _, (bar,) = point.lines
            assert line.get_marker() == "o" and len(line.get_xdata()) == 1
            (segment,) = bar.get_segments()
            assert np.ptp(segment[:, 1]) == pytest.approx(2 * np.std([10, 15], ddof=1))
        assert "mean ± 1 sd over seeds" in suptitle(fig)
    (result,) = make_report(options(tmp_path / "one"), tmp_path / "out1").results
    for fig in result.figures.values():
        caption = suptitle(fig)
        assert "one run per method (no band)" in caption and "± 1 sd" not in caption


def test_the_caption_names_the_clipping_and_the_smoothing(sweep_dir: Path, tmp_path: Path) -> None:
    """The sd band is clipped to CartPole-v0's bounds by default (the caption says so), not
    with band=raw; smooth=3 plots each run's trailing 3-iteration mean and says so."""
    (result,) = make_report(options(sweep_dir), tmp_path / "sd").results
    clip = "mean ± 1 sd over seeds, clipped to the return's bounds (CartPole-v0 [0, 200])"
    assert clip in suptitle(result.figures["iteration"])
    (result,) = make_report(options(sweep_dir, band=Band.raw), tmp_path / "raw").results
    assert "clipped" not in suptitle(result.figures["iteration"])
    (result,) = make_report(options(sweep_dir, smooth=3), tmp_path / "smooth").results
    fig = result.figures["iteration"]
    assert "each run smoothed over a trailing window of 3 iterations" in suptitle(fig)
    (line,) = [ln for ln in fig.axes[0].get_lines() if ln.get_label().startswith("vanilla")]
    raw = np.stack([returns_of("vanilla", s) for s in SEEDS])
    expected = pd.DataFrame(raw.T).rolling(3, min_periods=1).mean().mean(axis=1).to_numpy()
    np.testing.assert_allclose(line.get_ydata(), expected)
    with pytest.raises(ReportError, match="smooth=-1"):
        checked(options(sweep_dir, smooth=-1))


def test_long_titles_fit_the_canvas(sweep_dir: Path) -> None:
    """Fig. 4.2's title on a one-panel figure: every line of the title within the figure."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    from hrl_trpo.report.catalog import FIGURES

    curves = load([sweep_dir]).curves()
    for title in (FIGURES["fig4_2"].title, FIGURES["puddle"].title):
        fig = plot_curves(curves, "iteration", ["CartPole-v0"], ["knn", "vanilla"], title,
                          "batch 100; δ 0.001; mean ± 1 sd over seeds, clipped to the return's "
                          "bounds (CartPole-v0 [0, 200])")  # fmt: skip
        canvas = FigureCanvasAgg(fig)
        canvas.draw()
        box = fig._suptitle.get_window_extent(canvas.get_renderer())
        assert box.x0 >= 0 and box.x1 <= fig.bbox.width, (title, box)
        assert suptitle(fig).startswith(title)
