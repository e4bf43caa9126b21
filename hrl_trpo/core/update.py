"""One TRPO update of one policy on its ``(s, a, A)`` samples, with or without WGPPI: the step
every learner takes (Alg. 1 steps 4-5; Alg. 2 with a gradient memory; eq. 4.1 / 4.2 for the
hierarchical policies)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from hrl_trpo.core.distances import Divergence
from hrl_trpo.core.policies import DTYPE, Policy
from hrl_trpo.core.softmax_trpo import softmax_step
from hrl_trpo.core.step import StepResult, TrustRegion
from hrl_trpo.core.trust_region import PolicyBatch, make_policy_batch, trpo_step
from hrl_trpo.core.wgppi import GradientMemory, observe_and_weight


@dataclass(frozen=True)
class WGPPISettings:
    """One policy's WGPPI: its gradient memory, ``beta`` and per-state divergence (Alg. 2)."""

    memory: GradientMemory
    beta: float
    divergence: Divergence


@dataclass(frozen=True)
class PolicyUpdate:
    """The step, the policy's mean entropy on the samples before it and the WGPPI statistics."""

    step: StepResult
    entropy: float
    wgppi: dict[str, Any]

    def metrics(self) -> dict[str, Any]:
        return {**self.step.metrics(), "entropy": self.entropy, **self.wgppi}


def policy_batch(
    policy: Policy, theta: Tensor, obs: np.ndarray, actions: np.ndarray, advantages: np.ndarray
) -> PolicyBatch:
    """The samples as tensors with ``pi_old`` = the policy at ``theta``."""
    obs_t = torch.as_tensor(obs, dtype=DTYPE)
    act_t = torch.as_tensor(actions, dtype=torch.long if policy.discrete else DTYPE)
    return make_policy_batch(policy, theta, obs_t, act_t, torch.as_tensor(advantages))


def policy_update(
    policy: Policy,
    theta: Tensor,
    obs: np.ndarray,
    actions: np.ndarray,
    advantages: np.ndarray,
    tr: TrustRegion,
    wgppi: WGPPISettings | None = None,
    grad_mask: Tensor | None = None,
) -> PolicyUpdate:
    """One trust-region step on ``L = mean[pi/pi_old * A]`` (eq. 2.11). With ``wgppi`` it is
    Alg. 2: the raw gradient joins the policy's memory and the step follows ``g_WGPPI``
    (eq. 3.9); ``grad_mask`` zeroes the coordinates of pruned options. A linear softmax steps
    in closed form (:mod:`hrl_trpo.core.softmax_trpo`), as in a seed group."""
    batch = policy_batch(policy, theta, obs, actions, advantages)
    grad, stats = None, {}
    if wgppi is not None:
        weighted = observe_and_weight(
            policy, theta, batch, wgppi.memory, wgppi.beta, wgppi.divergence
        )
        grad, stats = weighted.grad, weighted.metrics()
        if grad_mask is not None:
            grad = grad * grad_mask
    if policy.closed_form:  # every softmax policy without pruned options
        step, entropy = softmax_step(theta, obs, actions, advantages, tr, grad)
        return PolicyUpdate(step, entropy, stats)
    step = trpo_step(policy, theta, batch, tr, grad=grad)
    return PolicyUpdate(step, float(policy.entropy(batch.dist_old).mean()), stats)
