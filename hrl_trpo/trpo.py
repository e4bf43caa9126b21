"""The flat TRPO family: vanilla TRPO (Alg. 1), TRPO with a baseline (3.2) and WGPPI (Alg. 2).

Each iteration samples whole episodes, forms the Monte Carlo Q (and ``A = Q - b`` with a
baseline), and takes one trust-region step, with the batch gradient or WGPPI's weighted one.
"""

from __future__ import annotations

import math
import time

import gymnasium as gym
import numpy as np
import torch
from omegaconf import DictConfig
from torch import Tensor

from hrl_trpo.baselines import Baseline, explained_variance, make_baseline
from hrl_trpo.config import ConfigError
from hrl_trpo.distances import Divergence, get_divergence
from hrl_trpo.policies import DTYPE, Policy, PolicySpec, make_policy
from hrl_trpo.recorder import Recorder
from hrl_trpo.sampler import Episodes, discounted_returns
from hrl_trpo.sampler import sample_episodes as sample
from hrl_trpo.trust_region import (
    TrustRegion,
    make_policy_batch,
    trpo_step,
)
from hrl_trpo.wgppi import GradientMemory, observe_and_weight


def trust_region(algo: DictConfig) -> TrustRegion:
    return TrustRegion(
        algo.delta, algo.cg_iters, algo.cg_damping, algo.backtrack_ratio, algo.max_backtracks
    )


def normalize(adv: np.ndarray, how: str) -> np.ndarray:
    """``none`` keeps ``A = Q`` (vanilla TRPO); ``center``, ``standardize`` are options."""
    if how == "center":
        return adv - adv.mean()
    if how == "standardize":
        return (adv - adv.mean()) / (adv.std() + 1e-8)
    return adv


def batch_tensors(policy: Policy, batch: Episodes) -> tuple[Tensor, Tensor]:
    obs = torch.as_tensor(batch.obs, dtype=DTYPE)
    actions = torch.as_tensor(batch.actions, dtype=torch.long if policy.discrete else DTYPE)
    return obs, actions


def baseline_from(algo: DictConfig, obs_dim: int, generator: torch.Generator) -> Baseline | None:
    """The configured baseline; ``None`` for vanilla TRPO (which has no baseline keys at all)."""
    if "baseline" not in algo:
        return None
    return make_baseline(
        algo.baseline,
        obs_dim,
        k=algo.k,
        alpha=algo.alpha,
        leave_one_out=algo.leave_one_out,
        generator=generator,
    )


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


def divergence_from(algo: DictConfig, policy: Policy) -> Divergence:
    try:
        return get_divergence(algo.distance, policy)
    except ValueError as e:
        raise ConfigError(f"algo.distance={algo.distance!r}: {e}") from None


def train(
    cfg: DictConfig,
    env: gym.Env,
    rng: np.random.Generator,
    generator: torch.Generator,
    recorder: Recorder,
) -> Tensor:
    """Run ``cfg.iterations`` TRPO iterations; returns the final flat parameters."""
    algo = cfg.algo
    policy = make_policy(
        env.observation_space,
        env.action_space,
        PolicySpec(cfg.policy.hidden_units, cfg.policy.init_log_std),
    )
    theta = policy.init_params(generator)
    baseline = baseline_from(algo, env.observation_space.shape[0], generator)
    wgppi = "memory" in algo
    memory = GradientMemory(algo.memory) if wgppi else None
    divergence = divergence_from(algo, policy) if wgppi else None
    tr = trust_region(algo)
    for it in range(cfg.iterations):
        t0 = time.perf_counter()
        batch = sample(env, policy.actor(theta, rng), algo.batch_steps)
        t1 = time.perf_counter()
        q = discounted_returns(batch.rewards, batch.lengths, algo.gamma)
        adv, baseline_metrics = advantages(baseline, batch, q)
        adv = normalize(adv, algo.advantage_norm)
        obs, actions = batch_tensors(policy, batch)
        pb = make_policy_batch(policy, theta, obs, actions, torch.as_tensor(adv))
        grad, wgppi_metrics = None, {}
        if memory is not None:
            weighted = observe_and_weight(policy, theta, pb, memory, algo.beta, divergence)
            grad, wgppi_metrics = weighted.grad, weighted.metrics()
        step = trpo_step(policy, theta, pb, tr, grad=grad)
        entropy = float(policy.entropy(pb.dist_old).mean())
        theta = step.theta
        recorder.record(
            it,
            batch,
            {
                **step.metrics(),
                **baseline_metrics,
                **wgppi_metrics,
                "entropy": entropy,
                "sample_seconds": t1 - t0,
                "update_seconds": time.perf_counter() - t1,
            },
        )
    return theta
