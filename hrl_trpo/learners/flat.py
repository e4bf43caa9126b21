"""The flat TRPO family: vanilla TRPO (Alg. 1), TRPO with a baseline (3.2) and WGPPI (Alg. 2).

Each update forms the Monte Carlo Q of the batch (and ``A = Q - b`` with a baseline) and takes
one trust-region step, along the batch gradient or WGPPI's weighted one (eq. 3.9).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from omegaconf import DictConfig

from hrl_trpo.core import softmax_trpo
from hrl_trpo.core.baselines import Baseline, KNNBaseline, explained_variance, make_baseline
from hrl_trpo.core.distances import get_divergence
from hrl_trpo.core.policies import BatchActor
from hrl_trpo.core.returns import discounted_returns, normalize
from hrl_trpo.core.softmax_trpo import SoftmaxBatches, SoftmaxMemory
from hrl_trpo.core.update import WGPPISettings, policy_update
from hrl_trpo.core.wgppi import GradientMemory
from hrl_trpo.learners.base import Progress, Record, Update, env_policy, trust_region
from hrl_trpo.shared import Episodes, UserError


def advantages(
    baseline: Baseline | None, batch: Episodes, q: np.ndarray
) -> tuple[np.ndarray, dict[str, float]]:
    """``A = Q - b(s)`` and how much of Q's variance the baseline explains."""
    if baseline is None:
        return q, {"baseline_explained_variance": math.nan}
    b = baseline(batch.obs, batch.timesteps, q)
    adv = q - b
    return adv, {
        "baseline_explained_variance": explained_variance(b, q),
        "q_variance": float(np.var(q)),
        "advantage_variance": float(np.var(adv)),
    }


BASELINE_OF = {"vanilla": "none", "knn": "knn", "linear": "linear", "mlp": "mlp"}
"""The baseline each flat algorithm is; WGPPI takes ``algo.baseline``."""


def _knn_baseline(algo: DictConfig) -> KNNBaseline:
    """The KNN baseline of ``algo``, its search library imported now: a venv made before the
    project needed it fails here, in one line, rather than after its first batch."""
    try:
        import pynanoflann  # noqa: F401  # the search itself imports it (hrl_trpo.core.baselines)
    except ImportError as e:
        raise UserError(
            f"algo.baseline=knn needs the package pynanoflann, which this Python cannot import "
            f"({e}): reinstall the project (make setup, or pip install -e .)"
        ) from None
    return KNNBaseline(algo.k, algo.alpha, algo.leave_one_out)


class TRPOLearner:
    """Alg. 1 with an optional baseline, and Alg. 2 when ``algo.name == "wgppi"``.

    A linear-softmax policy takes the closed-form step of :mod:`hrl_trpo.core.softmax_trpo`
    (``lean``): a seed group's runs update in one call (:meth:`update_together`), WGPPI's default
    symmetric KL included. WGPPI's other distances weight the memory by autograd, and the
    Gaussian MLP steps by autograd, one run at a time
    (:func:`hrl_trpo.core.update.policy_update`).
    """

    def __init__(
        self,
        cfg: DictConfig,
        env: gym.Env,
        rng: np.random.Generator,
        generator: torch.Generator,
    ) -> None:
        algo = cfg.algo
        self.algo, self.rng = algo, rng
        self.batch_steps = algo.batch_steps
        self.policy = env_policy(cfg, env)
        self.theta = self.policy.init_params(generator)
        baseline = BASELINE_OF.get(algo.name) or algo.baseline
        knn = _knn_baseline(algo) if baseline == "knn" else None
        self.baseline = make_baseline(
            baseline, env.observation_space.shape[0], knn=knn, generator=generator
        )
        self.wgppi: WGPPISettings | None = None  # the autograd path's WGPPI
        self.lean_memory: SoftmaxMemory | None = None  # the lean path's
        self.lean = self.policy.closed_form
        if algo.name == "wgppi":
            try:
                divergence = get_divergence(algo.distance, self.policy)
            except ValueError as e:
                raise UserError(f"algo.distance={algo.distance!r}: {e}") from None
            self.lean &= algo.distance == "symmetric_kl"
            if self.lean:
                self.lean_memory = SoftmaxMemory(algo.memory)
            else:
                self.wgppi = WGPPISettings(GradientMemory(algo.memory), algo.beta, divergence)
        self.tr = trust_region(algo)

    def actor(self) -> BatchActor:
        return self.policy.batch_actor(self.theta, self.rng)

    def observe(self, episode: Episodes, progress: Progress) -> list[Record]:
        return []

    def update(self, batch: Episodes, progress: Progress) -> Update:
        return self.update_together([self], [batch], [progress])[0]

    @staticmethod
    def update_together(
        learners: Sequence[TRPOLearner], batches: Sequence[Episodes], progress: Sequence[Progress]
    ) -> list[Update]:
        """Every run's update of its own batch; runs on the lean path step together, each as it
        would alone."""
        advs, metrics = [], []
        rewards = np.concatenate([batch.rewards for batch in batches])
        lengths = np.concatenate([batch.lengths for batch in batches])
        qs = np.split(
            discounted_returns(rewards, lengths, learners[0].algo.gamma),  # per episode: exact
            np.cumsum([batch.steps for batch in batches])[:-1],
        )
        for learner, batch, q in zip(learners, batches, qs, strict=True):
            adv, baseline_metrics = advantages(learner.baseline, batch, q)
            advs.append(normalize(adv, learner.algo.advantage_norm))
            metrics.append(baseline_metrics)
        if not learners[0].lean:
            return [
                learner._autograd_update(batch, adv, m)
                for learner, batch, adv, m in zip(learners, batches, advs, metrics, strict=True)
            ]
        return _lean_updates(learners, batches, advs, metrics)

    def _autograd_update(
        self, batch: Episodes, adv: np.ndarray, baseline_metrics: dict[str, float]
    ) -> Update:
        done = policy_update(
            self.policy, self.theta, batch.obs, batch.actions, adv, self.tr, self.wgppi
        )
        self.theta = done.step.theta
        metrics: dict[str, Any] = {**done.step.metrics(), **baseline_metrics, **done.wgppi}
        metrics["entropy"] = done.entropy
        return Update(metrics)


def _lean_updates(
    learners: Sequence[TRPOLearner],
    batches: Sequence[Episodes],
    advs: Sequence[np.ndarray],
    baseline_metrics: Sequence[dict[str, float]],
) -> list[Update]:
    """The closed-form steps of linear-softmax runs that share their settings, taken together."""
    thetas = np.stack([learner.theta.numpy() for learner in learners])
    b = SoftmaxBatches.of(thetas, [x.obs for x in batches], [x.actions for x in batches], advs)
    grads = softmax_trpo.raw_gradients(b)
    stats: list[dict[str, Any]] = [{} for _ in learners]
    memories = [learner.lean_memory for learner in learners]
    if all(m is not None for m in memories):
        beta = learners[0].algo.beta
        grads, stats = softmax_trpo.wgppi_gradients(thetas, b, grads, memories, beta)
    steps = softmax_trpo.trpo_steps(thetas, b, learners[0].tr, grads)
    entropy = softmax_trpo.entropies(b)
    updates = []
    for r, (learner, step) in enumerate(zip(learners, steps, strict=True)):
        learner.theta = step.theta
        metrics: dict[str, Any] = {**step.metrics(), **baseline_metrics[r], **stats[r]}
        metrics["entropy"] = float(entropy[r])
        updates.append(Update(metrics))
    return updates
