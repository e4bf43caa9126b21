"""The flat TRPO learner: baselines and WGPPI plug into vanilla TRPO without changing it."""

from __future__ import annotations

import sys

import numpy as np
import pandas as pd
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException
from omegaconf import DictConfig

from hrl_trpo.app.cli import CONF_DIR
from hrl_trpo.app.run import METRICS_FILE, run
from hrl_trpo.core.baselines import KNNBaseline
from hrl_trpo.core.distances import get_divergence, policy_distance
from hrl_trpo.core.policies import LinearSoftmax
from hrl_trpo.core.returns import discounted_returns
from hrl_trpo.core.step import StepResult
from hrl_trpo.core.trust_region import make_policy_batch, surrogate_grad, trpo_step
from hrl_trpo.envs.make import make_env
from hrl_trpo.envs.sampler import Episodes
from hrl_trpo.envs.vector import GymVector
from hrl_trpo.learners.base import default_trust_region as region
from hrl_trpo.learners.flat import TRPOLearner
from hrl_trpo.learners.loop import train
from hrl_trpo.logs.mcaplog import RunLog, read_run
from hrl_trpo.logs.recorder import Recorder
from hrl_trpo.shared import UserError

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
    pd.testing.assert_frame_equal(vanilla[CORE], wgppi[CORE], check_exact=True)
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


# -- every setting reaches the maths: the loop's logged step equals a reference step ---------


class Capture(Recorder):
    """A recorder that also keeps every batch the loop sampled."""

    def __init__(self, runlog: RunLog, iterations: int) -> None:
        super().__init__(runlog, iterations, None)
        self.batches: list[Episodes] = []

    def record(self, iteration, batch, metrics) -> None:
        self.batches.append(batch)
        super().record(iteration, batch, metrics)


def train_captured(tmp_path, *overrides: str) -> tuple[DictConfig, list[Episodes], pd.DataFrame]:
    """The flat loop on CartPole-v0 from fixed seeds: its config, batches and ``/iteration``."""
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose("config", overrides=list(overrides))
    env = GymVector.make(cfg.env, [0])
    path = tmp_path / "captured.mcap"
    with RunLog(path, {}, "") as runlog:
        rec = Capture(runlog, cfg.iterations)
        learner = TRPOLearner(cfg, env, np.random.default_rng(0), torch.Generator().manual_seed(0))
        train(learner, env, cfg.iterations, rec)
    env.close()
    return cfg, rec.batches, read_run(path).iterations


def reference_steps(
    batches: list[Episodes],
    *,
    delta: float,
    gamma: float = 0.99,
    baseline: KNNBaseline | None = None,
    advantage_norm: str = "none",
    beta: float | None = None,
    distance: str = "symmetric_kl",
) -> list[StepResult]:
    """Alg. 1 (and Alg. 2 with ``beta``) written out from the primitives, on the loop's batches:
    Q, ``A = Q - b``, the (weighted, eq. 3.9) gradient and the step, theta carried over."""
    policy = LinearSoftmax(4, 2)
    theta = torch.zeros(policy.num_params, dtype=torch.float64)
    divergence = get_divergence(distance, policy)
    memory: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = []
    steps = []
    for batch in batches:
        q = discounted_returns(batch.rewards, batch.lengths, gamma)
        adv = q if baseline is None else q - baseline(batch.obs, batch.timesteps, q)
        if advantage_norm != "none":
            adv = adv - adv.mean()
        if advantage_norm == "standardize":
            adv = adv / (adv.std() + 1e-8)
        obs = torch.as_tensor(batch.obs, dtype=torch.float64)
        pb = make_policy_batch(
            policy, theta, obs, torch.as_tensor(batch.actions), torch.as_tensor(adv)
        )
        grad = None
        if beta is not None:
            memory.append((theta, surrogate_grad(policy, theta, pb), obs))
            d = torch.stack(
                [policy_distance(policy, divergence, theta, obs, t, o) for t, _, o in memory]
            )
            d[-1] = 0.0
            w = torch.softmax(-beta * d, dim=0)
            grad = sum(wj * gj for wj, (_, gj, _) in zip(w, memory, strict=True))
        step = trpo_step(policy, theta, pb, region(delta), grad=grad)
        steps.append(step)
        theta = step.theta
    return steps


STEP_FIELDS = ("surrogate_before", "surrogate_after", "kl", "step_size", "grad_norm")


def assert_logged(it: pd.DataFrame, steps: list[StepResult]) -> None:
    for i, step in enumerate(steps):
        for name in STEP_FIELDS:
            assert it[name].iloc[i] == pytest.approx(getattr(step, name), rel=1e-7, abs=1e-12), (
                f"iteration {i}: {name}"
            )
        assert it["backtracks"].iloc[i] == step.backtracks
        assert bool(it["accepted"].iloc[i]) == step.accepted


def differs(it: pd.DataFrame, steps: list[StepResult]) -> bool:
    return any(
        it["grad_norm"].iloc[i] != pytest.approx(s.grad_norm, rel=1e-6) for i, s in enumerate(steps)
    )


THESIS_KNN = KNNBaseline(k=50, alpha=10.0, leave_one_out=False)  # thesis 3.2, Fig. 3.1

FLAT = ("iterations=3", "algo.batch_steps=200", "algo.delta=0.01")


def test_vanilla_loop_takes_the_reference_step_on_q(tmp_path) -> None:
    _, batches, it = train_captured(tmp_path, "algo=vanilla", *FLAT)
    assert_logged(it, reference_steps(batches, delta=0.01))


@pytest.mark.parametrize(
    ("overrides", "knn"),
    [
        ((), THESIS_KNN),
        (("algo.k=5", "algo.alpha=1", "algo.leave_one_out=true"), KNNBaseline(5, 1.0, True)),
    ],
)
def test_knn_loop_steps_on_q_minus_the_configured_baseline(tmp_path, overrides, knn) -> None:
    """``A = Q - b(s)`` reaches the step with the configured k, alpha and leave-one-out: the log
    matches the reference with those settings, not with A = Q nor with the defaults."""
    _, batches, it = train_captured(tmp_path, "algo=knn", *FLAT, *overrides)
    assert_logged(it, reference_steps(batches, delta=0.01, baseline=knn))
    assert differs(it, reference_steps(batches, delta=0.01))
    other = THESIS_KNN if overrides else KNNBaseline(5, 1.0, True)
    assert differs(it, reference_steps(batches, delta=0.01, baseline=other))


@pytest.mark.parametrize("norm", ["center", "standardize"])
def test_advantage_norm_reaches_the_step(tmp_path, norm: str) -> None:
    _, batches, it = train_captured(tmp_path, "algo=vanilla", *FLAT, f"algo.advantage_norm={norm}")
    assert_logged(it, reference_steps(batches, delta=0.01, advantage_norm=norm))
    assert differs(it, reference_steps(batches, delta=0.01))


def test_gamma_reaches_the_returns(tmp_path) -> None:
    _, batches, it = train_captured(tmp_path, "algo=vanilla", *FLAT, "algo.gamma=0.9")
    assert_logged(it, reference_steps(batches, delta=0.01, gamma=0.9))
    assert differs(it, reference_steps(batches, delta=0.01))


@pytest.mark.parametrize(
    ("overrides", "kwargs"),
    [
        (("algo.beta=50",), {"beta": 50.0}),
        (
            ("algo.beta=5", "algo.distance=jensen_shannon", "algo.baseline=knn"),
            {"beta": 5.0, "distance": "jensen_shannon", "baseline": THESIS_KNN},
        ),
        (
            ("algo.beta=20", "algo.distance=total_variation"),
            {"beta": 20.0, "distance": "total_variation"},
        ),
    ],
)
def test_wgppi_loop_steps_along_the_weighted_gradient(tmp_path, overrides, kwargs) -> None:
    """The step consumes eq. 3.9's ``sum_j w_j g_j`` with the configured beta, distance and
    baseline; neither the plain gradient nor symmetric-KL weights reproduce the log."""
    _, batches, it = train_captured(tmp_path, "algo=wgppi", *FLAT, "algo.delta=0.01", *overrides)
    reference = reference_steps(batches, delta=0.01, **kwargs)
    assert_logged(it, reference)
    assert it["wgppi_current_weight"].iloc[1] < 1.0, "past batches must carry weight here"
    plain = {k: v for k, v in kwargs.items() if k != "beta"}
    assert differs(it, reference_steps(batches, delta=0.01, **plain))
    if kwargs.get("distance", "symmetric_kl") != "symmetric_kl":
        assert differs(
            it, reference_steps(batches, delta=0.01, **{**kwargs, "distance": "symmetric_kl"})
        )
    else:
        assert differs(it, reference_steps(batches, delta=0.01, **{**kwargs, "beta": 500.0}))


def learner_for(*overrides: str) -> TRPOLearner:
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose("config", overrides=list(overrides))
    env = make_env(cfg.env)
    try:
        return TRPOLearner(cfg, env, np.random.default_rng(0), torch.Generator().manual_seed(0))
    finally:
        env.close()


def test_wasserstein2_weights_a_gaussian_policy_and_is_refused_for_softmax() -> None:
    gauss = learner_for("algo=wgppi", "env=swimmer", "algo.distance=wasserstein2")
    assert gauss.wgppi is not None and gauss.wgppi.divergence.__name__ == "wasserstein2"
    with pytest.raises(UserError, match=r"algo\.distance='wasserstein2': distance"):
        learner_for("algo=wgppi", "algo.distance=wasserstein2")


def test_policy_settings_reach_the_policy() -> None:
    learner = learner_for("env=swimmer", "policy.hidden_units=3", "policy.init_log_std=-0.5")
    obs_dim, act_dim = 8, 2
    assert learner.theta.numel() == obs_dim * 3 + 3 + 3 * act_dim + act_dim + act_dim
    torch.testing.assert_close(
        learner.theta[-act_dim:], torch.full((act_dim,), -0.5, dtype=torch.float64)
    )


@pytest.mark.parametrize("overrides", [["algo=knn"], ["algo=wgppi", "algo.baseline=knn"]])
def test_a_knn_run_without_its_search_library_is_refused_before_it_plays(
    monkeypatch, overrides
) -> None:
    """A venv installed before pynanoflann became a dependency: one clear error at the learner's
    construction, naming the package and the fix, not a traceback after the first batch."""
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose("config", overrides=overrides)
    env = GymVector.make(cfg.env, [0])
    monkeypatch.setitem(sys.modules, "pynanoflann", None)  # its import fails
    with pytest.raises(UserError, match=r"needs the package pynanoflann.*pip install -e \."):
        TRPOLearner(cfg, env, np.random.default_rng(0), torch.Generator().manual_seed(0))
    env.close()
