"""First-order learners beyond the thesis's TRPO: REINFORCE (thesis 2.2.1) and PPO with the
adaptive KL penalty (eq. 2.14) or the clipped objective (eq. 2.15). Each forms the batch's
Monte Carlo Q and ``A = Q - b(s)`` with any baseline, exactly as the flat TRPO learners do, and
then takes a first-order step (:func:`hrl_trpo.core.first_order.first_order_step`); WGPPI's
variants (thesis 3.3, eqs. 3.8-3.9) weight earlier batches into that step."""

from __future__ import annotations

from collections import deque

import gymnasium as gym
import numpy as np
from omegaconf import DictConfig

from hrl_trpo.core.baselines import explained_variance, make_baseline
from hrl_trpo.core.distances import get_divergence
from hrl_trpo.core.first_order import (
    FirstOrderSettings,
    FirstOrderStep,
    Optimiser,
    PastBatches,
    adapt_kl_coef,
    first_order_step,
    objective_grad,
    past_batches,
)
from hrl_trpo.core.policies import BatchActor
from hrl_trpo.core.returns import discounted_returns, gae, normalize
from hrl_trpo.core.softmax_first_order import applies, closed_form_step
from hrl_trpo.core.trust_region import PolicyBatch
from hrl_trpo.core.update import policy_batch
from hrl_trpo.core.wgppi import GradientMemory, no_weighting, wgppi_gradient
from hrl_trpo.lazy import SeededGenerator, lazy_torch
from hrl_trpo.learners.base import Progress, Record, Update, env_policy
from hrl_trpo.learners.flat import _knn_baseline, advantages
from hrl_trpo.shared import Episodes, UserError

torch = lazy_torch()

OBJECTIVE_OF = {
    "reinforce": "reinforce",
    "ppo": "clip",
    "ppo_kl": "kl_penalty",
    "wgppi_reinforce": "reinforce",
    "wgppi_ppo": "clip",
}
"""Each first-order algorithm's objective (:data:`hrl_trpo.core.first_order.OBJECTIVES`)."""


def settings_of(algo: DictConfig) -> FirstOrderSettings:
    """The first-order step of ``algo`` (its schema's keys)."""
    return FirstOrderSettings(
        objective=OBJECTIVE_OF[algo.name],
        optimiser=algo.optimiser,
        lr=algo.lr,
        epochs=algo.epochs,
        minibatch_size=algo.minibatch_size,
        max_grad_norm=algo.max_grad_norm,
        entropy_coef=algo.entropy_coef,
        clip=algo.get("clip"),  # PPO's keys: None for the algorithms without them
        kl_target=algo.get("kl_target"),
    )


class FirstOrderLearner:
    """REINFORCE, PPO (clip) or PPO (adaptive KL), by ``algo.name``; the minibatch shuffles come
    from their own stream (``rng.spawn``), so the episodes are drawn as a TRPO run draws them."""

    def __init__(
        self,
        cfg: DictConfig,
        env: gym.Env,
        rng: np.random.Generator,
        generator: torch.Generator | SeededGenerator,
    ) -> None:
        algo = self.algo = cfg.algo
        self.batch_steps = algo.batch_steps
        self.policy = env_policy(cfg, env)
        self.theta = torch.as_tensor(self.policy.init_params(generator))  # its steps' kind
        self.rng, self.shuffle_rng = rng, rng.spawn(1)[0]
        knn = _knn_baseline(algo) if algo.baseline == "knn" else None
        self.baseline = make_baseline(
            algo.baseline, env.observation_space.shape[0], knn=knn, generator=generator
        )
        self.settings = settings_of(algo)
        self.optimiser = Optimiser(algo.optimiser, algo.lr)
        self.kl_coef = float(algo.get("kl_coef") or 0.0)  # eq. 2.14's alpha, adapted per batch

    def actor(self) -> BatchActor:
        return self.policy.batch_actor(self.theta, self.rng)

    def observe(self, episode: Episodes, progress: Progress) -> list[Record]:
        return []

    def advantages(self, batch: Episodes) -> tuple[np.ndarray, dict[str, float]]:
        """``A = Q - b(s)`` as the flat TRPO learners have it, or with ``gae_lambda < 1`` the
        GAE(lambda) of the baseline's values (:func:`hrl_trpo.core.returns.gae`)."""
        q = discounted_returns(batch.rewards, batch.lengths, self.algo.gamma)
        if self.baseline is None or self.algo.gae_lambda == 1.0:
            return advantages(self.baseline, batch, q)
        b = self.baseline(batch.obs, batch.timesteps, q)
        adv = gae(batch.rewards, b, batch.lengths, self.algo.gamma, self.algo.gae_lambda)
        return adv, {"baseline_explained_variance": explained_variance(b, q)}

    def update(self, batch: Episodes, progress: Progress) -> Update:
        adv, metrics = self.advantages(batch)
        adv = normalize(adv, self.algo.advantage_norm)
        samples = policy_batch(self.policy, self.theta, batch.obs, batch.actions, adv)
        entropy = float(self.policy.entropy(samples.dist_old).mean())
        step, weighting = self.step(samples)
        self.theta = step.theta
        fields = {**step.metrics(), **metrics, "entropy": entropy, **weighting}
        if self.settings.objective == "kl_penalty":
            fields["kl_coef"] = self.kl_coef
            assert self.settings.kl_target is not None
            self.kl_coef = adapt_kl_coef(self.kl_coef, step.kl, self.settings.kl_target)
        return Update(fields)

    def step(self, samples: PolicyBatch) -> tuple[FirstOrderStep, dict[str, float | int]]:
        """The batch's first-order step, and the log fields of any weighting (none here)."""
        return self.take_step(samples), {}

    def take_step(self, samples: PolicyBatch, past: PastBatches | None = None) -> FirstOrderStep:
        """:func:`first_order_step` from this learner's parameters, optimiser and shuffle; in
        closed form where it serves (:func:`hrl_trpo.core.softmax_first_order.applies`), the one
        place a first-order step's backend is chosen."""
        if applies(self.policy, self.settings):
            return closed_form_step(self.theta, samples, self.settings, self.optimiser,
                                    self.shuffle_rng, self.kl_coef, past)  # fmt: skip
        return first_order_step(
            self.policy,
            self.theta,
            samples,
            self.settings,
            self.optimiser,
            self.shuffle_rng,
            self.kl_coef,
            past,
        )


class FirstOrderWGPPILearner(FirstOrderLearner):
    """``wgppi_reinforce`` and ``wgppi_ppo``: Alg. 2's memory of the last ``algo.memory`` batches
    (each its parameters, raw gradient and samples), weighted by ``softmax(-beta d)`` of the
    policy distance (eqs. 3.7-3.9), enters each step as ``algo.wgppi_reading`` says
    (:func:`hrl_trpo.core.first_order.past_batches`, docs/readings.md)."""

    def __init__(
        self,
        cfg: DictConfig,
        env: gym.Env,
        rng: np.random.Generator,
        generator: torch.Generator | SeededGenerator,
    ) -> None:
        super().__init__(cfg, env, rng, generator)
        try:
            self.divergence = get_divergence(self.algo.distance, self.policy)
        except ValueError as e:
            raise UserError(f"algo.distance={self.algo.distance!r}: {e}") from None
        self.memory = GradientMemory(self.algo.memory)
        self.batches: deque[PolicyBatch] = deque(maxlen=self.algo.memory)

    def step(self, samples: PolicyBatch) -> tuple[FirstOrderStep, dict[str, float | int]]:
        """Alg. 2 lines 3-7 (store the batch's raw gradient, weight the memory), then the step
        with the earlier batches; a non-finite raw gradient is never stored (the plain step)."""
        grad = objective_grad(self.policy, self.theta, samples, self.settings, self.kl_coef)
        if not bool(torch.isfinite(grad).all()):
            return self.take_step(samples), no_weighting(len(self.memory))
        self.memory.append(self.theta, grad, samples.obs)
        self.batches.append(samples)
        weighted = wgppi_gradient(self.policy, self.memory, self.algo.beta, self.divergence)
        grads = torch.from_numpy(np.stack([entry.grad for entry in self.memory.entries]))
        past = past_batches(
            weighted.weights.numpy(), list(self.batches), grads, self.algo.wgppi_reading
        )
        return self.take_step(samples, past), weighted.metrics()
