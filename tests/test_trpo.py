"""The flat TRPO loop: baselines and WGPPI plug into vanilla TRPO without changing it."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException

from hrl_trpo.cli import CONF_DIR
from hrl_trpo.mcaplog import read_run
from hrl_trpo.run import METRICS_FILE, run
from hrl_trpo.trpo import normalize

CORE = [
    "return_mean",
    "surrogate_before",
    "surrogate_after",
    "kl",
    "step_size",
    "grad_norm",
    "accepted",
    "backtracks",
    "entropy",
    "env_steps",
]


def records(tmp_path, name: str, *overrides: str) -> pd.DataFrame:
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose("config", overrides=list(overrides))
    run(cfg, tmp_path / name, progress=False)
    return read_run(tmp_path / name / METRICS_FILE).iterations


SMALL = ("iterations=6", "algo.batch_steps=150", "algo.delta=0.001", "seed=5")


@pytest.mark.parametrize("limit", ["algo.beta=inf", "algo.memory=1"])
def test_wgppi_in_its_limits_is_exactly_vanilla_trpo(tmp_path, limit: str) -> None:
    """beta -> inf or a memory of one batch gives the vanilla gradient, hence the same run."""
    vanilla = records(tmp_path, "v", "algo=vanilla", *SMALL)
    wgppi = records(tmp_path, "w", "algo=wgppi", limit, *SMALL)
    pd.testing.assert_frame_equal(vanilla[CORE], wgppi[CORE])
    assert (wgppi["wgppi_current_weight"] == 1.0).all()


def test_wgppi_weights_past_batches(tmp_path) -> None:
    it = records(tmp_path, "w", "algo=wgppi", "algo.beta=0", *SMALL)
    assert list(it["wgppi_memory"]) == [1, 2, 3, 4, 5, 6]
    np.testing.assert_allclose(it["wgppi_current_weight"], 1 / it["wgppi_memory"])
    np.testing.assert_allclose(it["wgppi_ess"], it["wgppi_memory"])


def test_memory_is_capped(tmp_path) -> None:
    it = records(tmp_path, "w", "algo=wgppi", "algo.memory=3", *SMALL)
    assert list(it["wgppi_memory"]) == [1, 2, 3, 3, 3, 3]
    assert (it["wgppi_ess"] >= 1).all() and (it["wgppi_ess"] <= 3 + 1e-9).all()
    assert (it.loc[it["accepted"], "kl"] <= 0.001).all()


@pytest.mark.parametrize("algo", ["knn", "linear", "mlp"])
def test_baselines_log_how_much_variance_they_explain(tmp_path, algo: str) -> None:
    it = records(tmp_path, algo, f"algo={algo}", "iterations=3", "algo.batch_steps=400")
    ev = it["baseline_explained_variance"]
    assert ev.notna().all() and (ev <= 1).all()
    np.testing.assert_allclose(it["advantage_variance"] / it["q_variance"], 1 - ev, rtol=1e-9)


def test_vanilla_has_no_baseline_to_switch_on() -> None:
    with (
        initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"),
        pytest.raises(ConfigCompositionException),
    ):
        compose("config", overrides=["algo=vanilla", "algo.baseline=knn"])


def test_vanilla_logs_no_explained_variance(tmp_path) -> None:
    it = records(tmp_path, "v", "iterations=1", "algo.batch_steps=100")
    assert it["baseline_explained_variance"].isna().all()


def test_wgppi_composes_with_a_baseline(tmp_path) -> None:
    it = records(tmp_path, "wk", "algo=wgppi", "algo.baseline=knn", *SMALL)
    assert it["baseline_explained_variance"].notna().all() and it["wgppi_memory"].iloc[-1] == 6


def test_normalize_options() -> None:
    q = np.array([1.0, 2.0, 6.0])
    assert normalize(q, "none") is q
    np.testing.assert_allclose(normalize(q, "center"), q - 3.0)
    np.testing.assert_allclose(normalize(q, "standardize").std(), 1.0, rtol=1e-6)
