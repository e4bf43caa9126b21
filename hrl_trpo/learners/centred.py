"""Advantage-centred TRPO: ``A = Q - mean(Q)`` over the batch (rllab's centring), the worked
example of README "Adding an algorithm". A learner is an actor for the loop's episodes and an
update of the batch; everything else (sampling, timing, records, progress) is the loop's."""

from __future__ import annotations

from typing import TYPE_CHECKING

import gymnasium as gym
import numpy as np
from omegaconf import DictConfig

from hrl_trpo.core.policies import BatchActor
from hrl_trpo.core.returns import discounted_returns
from hrl_trpo.core.update import policy_update
from hrl_trpo.learners.base import Progress, Record, Update, env_policy, trust_region
from hrl_trpo.shared import Episodes

if TYPE_CHECKING:
    import torch

    from hrl_trpo.lazy import SeededGenerator


class CentredLearner:
    """Alg. 1 with the batch-mean baseline: same step, ``A = Q - mean(Q)``."""

    def __init__(
        self,
        cfg: DictConfig,
        env: gym.Env,
        rng: np.random.Generator,
        generator: torch.Generator | SeededGenerator,
    ) -> None:
        self.policy = env_policy(cfg, env)
        self.theta = self.policy.init_params(generator)
        self.rng, self.gamma = rng, cfg.algo.gamma
        self.batch_steps = cfg.algo.batch_steps
        self.tr = trust_region(cfg.algo)

    def actor(self) -> BatchActor:
        return self.policy.batch_actor(self.theta, self.rng)

    def observe(self, episode: Episodes, progress: Progress) -> list[Record]:
        return []

    def update(self, batch: Episodes, progress: Progress) -> Update:
        q = discounted_returns(batch.rewards, batch.lengths, self.gamma)
        done = policy_update(
            self.policy, self.theta, batch.obs, batch.actions, q - q.mean(), self.tr
        )
        self.theta = done.step.theta
        return Update(done.metrics())
