"""The flat TRPO family: vanilla TRPO (Alg. 1), TRPO with a baseline (3.2) and WGPPI (Alg. 2).

Each update forms the Monte Carlo Q of the batch (and ``A = Q - b`` with a baseline) and takes
one trust-region step, along the batch gradient or WGPPI's weighted one (eq. 3.9).
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from omegaconf import DictConfig

from hrl_trpo.config import ConfigError
from hrl_trpo.core.baselines import Baseline, KNNBaseline, explained_variance, make_baseline
from hrl_trpo.core.distances import get_divergence
from hrl_trpo.core.policies import BatchActor
from hrl_trpo.core.returns import discounted_returns, normalize
from hrl_trpo.core.update import WGPPISettings, policy_update
from hrl_trpo.core.wgppi import GradientMemory
from hrl_trpo.envs.sampler import Episodes
from hrl_trpo.learners.base import Progress, Record, Update, env_policy, trust_region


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


class TRPOLearner:
    """Alg. 1 with an optional baseline, and Alg. 2 when ``algo.name == "wgppi"``."""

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
        knn = KNNBaseline(algo.k, algo.alpha, algo.leave_one_out) if baseline == "knn" else None
        self.baseline = make_baseline(
            baseline, env.observation_space.shape[0], knn=knn, generator=generator
        )
        self.wgppi = None
        if algo.name == "wgppi":
            try:
                divergence = get_divergence(algo.distance, self.policy)
            except ValueError as e:
                raise ConfigError(f"algo.distance={algo.distance!r}: {e}") from None
            self.wgppi = WGPPISettings(GradientMemory(algo.memory), algo.beta, divergence)
        self.tr = trust_region(algo)

    def actor(self) -> BatchActor:
        return self.policy.batch_actor(self.theta, self.rng)

    def observe(self, episode: Episodes, progress: Progress) -> list[Record]:
        return []

    def update(self, batch: Episodes, progress: Progress) -> Update:
        q = discounted_returns(batch.rewards, batch.lengths, self.algo.gamma)
        adv, baseline_metrics = advantages(self.baseline, batch, q)
        adv = normalize(adv, self.algo.advantage_norm)
        done = policy_update(
            self.policy, self.theta, batch.obs, batch.actions, adv, self.tr, self.wgppi
        )
        self.theta = done.step.theta
        metrics: dict[str, Any] = {**done.step.metrics(), **baseline_metrics, **done.wgppi}
        metrics["entropy"] = done.entropy
        return Update(metrics)
