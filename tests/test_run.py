"""End-to-end runs in-process: determinism, learning, metadata, and output-directory safety."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from hydra import compose, initialize_config_dir

from hrl_trpo.cli import CONF_DIR
from hrl_trpo.config import ConfigError
from hrl_trpo.logs.mcaplog import read_run
from hrl_trpo.run import METRICS_FILE, env_seeds, run

TIMING = ("wall_time", "sample_seconds", "update_seconds")
ITERATION_FIELDS = {
    "iteration",
    "env_steps",
    "episodes",
    "return_mean",
    "return_std",
    "return_min",
    "return_max",
    "surrogate_before",
    "surrogate_after",
    "kl",
    "step_size",
    "backtracks",
    "accepted",
    "grad_norm",
    "entropy",
    "wall_time",
}


def make_cfg(*overrides: str):
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose("config", overrides=list(overrides))


def run_records(tmp_path, name: str, *overrides: str):
    run(make_cfg(*overrides), tmp_path / name, progress=False)
    return read_run(tmp_path / name / METRICS_FILE)


def test_same_seed_logs_identical_records_and_seeds_differ(tmp_path) -> None:
    args = ("iterations=4", "algo.batch_steps=400", "env=acrobot")
    a = run_records(tmp_path, "a", "seed=7", *args)
    b = run_records(tmp_path, "b", "seed=7", *args)
    c = run_records(tmp_path, "c", "seed=8", *args)
    pd.testing.assert_frame_equal(
        a.iterations.drop(columns=list(TIMING)), b.iterations.drop(columns=list(TIMING))
    )
    pd.testing.assert_frame_equal(a.episodes, b.episodes)
    assert not a.episodes["return"].equals(c.episodes["return"])


@pytest.mark.parametrize("env", ["acrobot", "cartpole_v1"])
def test_sub_envs_are_seeded_from_the_run_seed(tmp_path, env: str) -> None:
    """``env.num_envs=4`` (the array backend): the same seed logs the same records, another seed
    others; the batches keep the quota with whole episodes, and differ from one env's."""
    args = ("iterations=3", "algo.batch_steps=600", f"env={env}")
    a = run_records(tmp_path, "a", "seed=3", "env.num_envs=4", *args)
    b = run_records(tmp_path, "b", "seed=3", "env.num_envs=4", *args)
    c = run_records(tmp_path, "c", "seed=4", "env.num_envs=4", *args)
    one = run_records(tmp_path, "one", "seed=3", *args)
    pd.testing.assert_frame_equal(
        a.iterations.drop(columns=list(TIMING)), b.iterations.drop(columns=list(TIMING))
    )
    pd.testing.assert_frame_equal(a.episodes, b.episodes)
    for other in (c, one):  # Acrobot's first returns are all -500: compare the gradients
        assert not a.iterations["grad_norm"].equals(other.iterations["grad_norm"])
    for _, it in a.iterations.iterrows():
        lengths = a.episodes.loc[a.episodes["iteration"] == it["iteration"], "length"]
        assert it["batch_steps"] == lengths.sum() >= 600 > lengths.sum() - lengths.iloc[-1]


def test_sub_env_seeds_keep_the_first_one() -> None:
    """Sub-env 0 keeps the seed a one-env run has; the others are distinct."""
    first = env_seeds(np.random.SeedSequence(5).spawn(3)[0], 1)
    many = env_seeds(np.random.SeedSequence(5).spawn(3)[0], 8)
    assert many[0] == first[0] and len(set(many)) == 8


def test_gaussian_policy_run_is_deterministic(tmp_path) -> None:
    args = ("iterations=2", "algo.batch_steps=300", "env=swimmer", "env.max_episode_steps=100")
    a = run_records(tmp_path, "a", "seed=1", *args)
    b = run_records(tmp_path, "b", "seed=1", *args)
    pd.testing.assert_frame_equal(
        a.iterations.drop(columns=list(TIMING)), b.iterations.drop(columns=list(TIMING))
    )


def test_log_holds_the_interface_fields_metadata_and_config(tmp_path) -> None:
    data = run_records(tmp_path, "r", "iterations=3", "algo.batch_steps=300", "seed=3")
    it, ep = data.iterations, data.episodes
    assert set(it.columns) >= ITERATION_FIELDS
    assert {"env_steps", "return", "length", "iteration"} <= set(ep.columns)
    assert list(it["iteration"]) == [0, 1, 2]
    assert (it["batch_steps"] >= 300).all()
    assert it["env_steps"].iloc[-1] == ep["length"].sum() == ep["env_steps"].iloc[-1]
    assert it["episodes"].iloc[-1] == len(ep)
    first = ep[ep["iteration"] == 0]["return"]
    assert it["return_mean"].iloc[0] == pytest.approx(first.mean())
    assert it["return_std"].iloc[0] == pytest.approx(first.std(ddof=0))
    assert (it.loc[it["accepted"], "kl"] <= 0.01).all()
    meta = data.metadata["run"]
    assert (meta["algo"], meta["env"], meta["seed"]) == ("vanilla", "CartPole-v0", "3")
    assert meta["version.torch"].startswith("2.") and meta["git_commit"]
    assert data.config["algo"]["batch_steps"] == 300 and data.config["seed"] == 3
    assert not data.salvaged


def test_existing_log_is_never_overwritten(tmp_path) -> None:
    cfg = make_cfg("iterations=1", "algo.batch_steps=100")
    run(cfg, tmp_path, progress=False)
    before = (tmp_path / METRICS_FILE).read_bytes()
    with pytest.raises(ConfigError, match="already exists"):
        run(cfg, tmp_path, progress=False)
    assert (tmp_path / METRICS_FILE).read_bytes() == before


def test_bad_values_fail_before_anything_is_written(tmp_path) -> None:
    for override in ("algo.delta=-1", "env.id=Nope-v9", "algo.gamma=2"):
        with pytest.raises(ConfigError):
            run(make_cfg(override), tmp_path / "x", progress=False)
    assert not (tmp_path / "x" / METRICS_FILE).exists()


@pytest.mark.slow
def test_vanilla_trpo_learns_cartpole_v0(tmp_path) -> None:
    """Issue 2: batch 5000, delta 0.01 reaches a mean batch return >= 190 within 30 iterations.

    Measured: seeds 0-2 reach 190 at iterations 19-23 (of 30) and all end at 200.
    """
    first_hit = []
    for seed in range(3):
        it = run_records(tmp_path, f"s{seed}", f"seed={seed}", "iterations=30").iterations
        hits = np.flatnonzero(it["return_mean"].to_numpy() >= 190)
        assert hits.size, f"seed {seed} never reached 190: best {it['return_mean'].max():.1f}"
        first_hit.append(int(hits[0]))
    assert max(first_hit) < 30
