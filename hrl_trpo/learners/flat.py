"""The flat TRPO family: vanilla TRPO (Alg. 1), TRPO with a baseline (3.2) and WGPPI (Alg. 2).

Each update forms the Monte Carlo Q of the batch (and ``A = Q - b`` with a baseline) and takes
one trust-region step, along the batch gradient or WGPPI's weighted one (eq. 3.9).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import gymnasium as gym
import numpy as np
from omegaconf import DictConfig

from hrl_trpo.core.baselines import (
    Baseline,
    KNNBaseline,
    explained_variance,
    make_baseline,
    nanoflann_module,
)
from hrl_trpo.core.distances import get_divergence
from hrl_trpo.core.policies import BatchActor
from hrl_trpo.core.returns import discounted_returns, normalize
from hrl_trpo.core.update import RunSamples, WGPPISettings, policy_updates
from hrl_trpo.core.wgppi import GradientMemory
from hrl_trpo.learners.base import Progress, Record, Update, env_policy, trust_region
from hrl_trpo.shared import Episodes, UserError

if TYPE_CHECKING:
    import torch

    from hrl_trpo.lazy import SeededGenerator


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
        nanoflann_module()
    except ImportError as e:
        raise UserError(
            f"algo.baseline=knn needs the package pynanoflann, which this Python cannot import "
            f"({e}): reinstall the project (make setup, or pip install -e .)"
        ) from None
    return KNNBaseline(algo.k, algo.alpha, algo.leave_one_out)


class TRPOLearner:
    """Alg. 1 with an optional baseline, and Alg. 2 when ``algo.name == "wgppi"``.

    A seed group's runs update in one call (:meth:`update_together`) through
    :func:`hrl_trpo.core.update.policy_updates`: a linear-softmax policy steps in closed form
    (:mod:`hrl_trpo.core.softmax_trpo`), WGPPI's default symmetric KL weighted in closed form
    too; WGPPI's other distances weight the memory by autograd, and the Gaussian MLP steps by
    autograd.
    """

    def __init__(
        self,
        cfg: DictConfig,
        env: gym.Env,
        rng: np.random.Generator,
        generator: torch.Generator | SeededGenerator,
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
        self.wgppi: WGPPISettings | None = None
        if algo.name == "wgppi":
            try:
                divergence = get_divergence(algo.distance, self.policy)
            except ValueError as e:
                raise UserError(f"algo.distance={algo.distance!r}: {e}") from None
            closed_form = algo.distance == "symmetric_kl"
            memory = GradientMemory(algo.memory)
            self.wgppi = WGPPISettings(memory, algo.beta, divergence, closed_form)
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
        """Every run's update of its own batch, taken together, each as it would be alone."""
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
        first = learners[0]
        samples = RunSamples([x.obs for x in batches], [x.actions for x in batches], advs)
        wgppi = [learner.wgppi for learner in learners if learner.wgppi is not None]
        thetas = [learner.theta for learner in learners]
        done = policy_updates(first.policy, thetas, samples, first.tr, wgppi or None)
        updates = []
        for learner, update, baseline_metrics in zip(learners, done, metrics, strict=True):
            learner.theta = update.step.theta
            fields = {**update.step.metrics(), **baseline_metrics, **update.wgppi}
            fields["entropy"] = update.entropy
            updates.append(Update(fields))
        return updates
