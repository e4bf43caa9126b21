"""One TRPO update of one policy on its ``(s, a, A)`` samples, with or without WGPPI: the step
every learner takes (Alg. 1 steps 4-5; Alg. 2 with a gradient memory; eq. 4.1 / 4.2 for the
hierarchical policies), and the one place a step's backend is chosen (:func:`step_maths`)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any, TypeAlias

import numpy as np

from hrl_trpo.core.distances import Divergence
from hrl_trpo.core.policies import Policy
from hrl_trpo.core.softmax_trpo import ClosedFormMaths, SoftmaxBatches, entropies, wgppi_gradients
from hrl_trpo.core.step import StepMaths, StepResult, TrustRegion, trpo_steps
from hrl_trpo.core.trust_region import AutogradMaths, PolicyBatch, make_policy_batch
from hrl_trpo.core.wgppi import GradientMemory, observe_and_weight
from hrl_trpo.lazy import as_array, lazy_torch, like

if TYPE_CHECKING:
    from torch import Tensor

torch = lazy_torch()

Params: TypeAlias = "Tensor | np.ndarray"
"""A run's parameters: a tensor, or a numpy array (a linear softmax's, :mod:`hrl_trpo.lazy`);
a step hands them back of the kind given."""


@dataclass(frozen=True)
class WGPPISettings:
    """One policy's WGPPI: its gradient memory, ``beta`` and per-state divergence (Alg. 2)."""

    memory: GradientMemory
    beta: float
    divergence: Divergence
    closed_form: bool = False
    """Weigh in closed form when the step is (symmetric KL only: flat WGPPI's); else autograd's
    distances (Alg. 4's weighting takes these for every policy)."""


@dataclass(frozen=True)
class PolicyUpdate:
    """The step, the policy's mean entropy on the samples before it and the WGPPI statistics."""

    step: StepResult
    entropy: float
    wgppi: dict[str, Any]

    def metrics(self) -> dict[str, Any]:
        return {**self.step.metrics(), "entropy": self.entropy, **self.wgppi}


def policy_batch(
    policy: Policy, theta: Params, obs: np.ndarray, actions: np.ndarray, advantages: np.ndarray
) -> PolicyBatch:
    """The samples as tensors with ``pi_old`` = the policy at ``theta``."""
    obs_t = torch.as_tensor(obs, dtype=torch.float64)
    act_t = torch.as_tensor(actions, dtype=torch.long if policy.discrete else torch.float64)
    theta_t = torch.as_tensor(theta)
    return make_policy_batch(policy, theta_t, obs_t, act_t, torch.as_tensor(advantages))


@dataclass(frozen=True)
class RunSamples:
    """Several runs' samples for one policy kind: per run, its states, actions and advantages."""

    obs: Sequence[np.ndarray]
    actions: Sequence[np.ndarray]
    advantages: Sequence[np.ndarray]


def step_maths(
    policy: Policy, thetas: Sequence[Params], samples: RunSamples, tr: TrustRegion
) -> tuple[StepMaths, np.ndarray]:
    """The step's backend for runs of ``policy`` at ``thetas``, and each run's mean entropy of
    ``pi_old`` on its states: the closed form of :mod:`hrl_trpo.core.softmax_trpo` when the
    policy has one (``policy.closed_form``: a linear softmax with every option alive), else the
    autograd reference of :mod:`hrl_trpo.core.trust_region`. The one place the backend is
    chosen."""
    if policy.closed_form:
        stacked = np.stack([as_array(t) for t in thetas])
        b = SoftmaxBatches.of(stacked, samples.obs, samples.actions, samples.advantages)
        return ClosedFormMaths(b, stacked), entropies(b)
    runs = zip(thetas, samples.obs, samples.actions, samples.advantages, strict=True)
    batches = [policy_batch(policy, *run) for run in runs]
    entropy = np.array([float(policy.entropy(b.dist_old).mean()) for b in batches])
    return AutogradMaths(policy, thetas, batches, tr), entropy


def policy_updates(
    policy: Policy | Sequence[Policy],
    thetas: Sequence[Params],
    samples: RunSamples,
    tr: TrustRegion,
    wgppi: Sequence[WGPPISettings] | None = None,
    grad_mask: Tensor | None = None,
) -> list[PolicyUpdate]:
    """One trust-region step per run on ``L = mean[pi/pi_old * A]`` (eq. 2.11), all runs by one
    backend (:func:`step_maths`); each run's numbers are those it gets alone. With ``wgppi`` (one
    per run) it is Alg. 2: each raw gradient joins its run's memory and the step follows
    ``g_WGPPI`` (eq. 3.9); ``grad_mask`` zeroes the coordinates of pruned options. ``policy``
    may be one per run: policies of one kind and shape (a gating network with every option
    alive and sub-policies of as many actions), each weighing with its own."""
    policies = [policy] * len(thetas) if isinstance(policy, Policy) else list(policy)
    maths, entropy = step_maths(policies[0], thetas, samples, tr)
    grads, stats = None, [{} for _ in thetas]
    if wgppi is not None:
        grads, stats = _weigh(policies, maths, thetas, samples, wgppi, grad_mask)
    steps = trpo_steps(maths, np.stack([as_array(t) for t in thetas]), tr, grads)
    steps = [replace(s, theta=like(t, s.theta)) for s, t in zip(steps, thetas, strict=True)]
    return [
        PolicyUpdate(step, float(h), s) for step, h, s in zip(steps, entropy, stats, strict=True)
    ]


def _weigh(
    policies: Sequence[Policy],
    maths: StepMaths,
    thetas: Sequence[Params],
    samples: RunSamples,
    wgppi: Sequence[WGPPISettings],
    grad_mask: Tensor | None,
) -> tuple[np.ndarray, list[dict[str, Any]]]:
    """Each run's WGPPI gradient and statistics: in closed form when the step is and every
    run's settings ask for it, else with autograd's distances (any divergence)."""
    if isinstance(maths, ClosedFormMaths) and all(w.closed_form for w in wgppi):
        memories = [w.memory for w in wgppi]
        grads, stats, _ = wgppi_gradients(
            maths.thetas, maths.b, maths.gradients(), memories, wgppi[0].beta
        )
        return grads, stats
    grads, stats = [], []
    for r, (policy, theta, w) in enumerate(zip(policies, thetas, wgppi, strict=True)):
        if isinstance(maths, AutogradMaths):
            batch = maths.batches[r]
        else:
            batch = policy_batch(
                policy, theta, samples.obs[r], samples.actions[r], samples.advantages[r]
            )
        weighted = observe_and_weight(
            policy, torch.as_tensor(theta), batch, w.memory, w.beta, w.divergence
        )
        grad = weighted.grad if grad_mask is None else weighted.grad * grad_mask
        grads.append(grad.detach().to(torch.float64).numpy())
        stats.append(weighted.metrics())
    return np.stack(grads), stats


def policy_update(
    policy: Policy,
    theta: Params,
    obs: np.ndarray,
    actions: np.ndarray,
    advantages: np.ndarray,
    tr: TrustRegion,
    wgppi: WGPPISettings | None = None,
    grad_mask: Tensor | None = None,
) -> PolicyUpdate:
    """:func:`policy_updates` of one run."""
    samples = RunSamples([obs], [actions], [advantages])
    settings = None if wgppi is None else [wgppi]
    return policy_updates(policy, [theta], samples, tr, settings, grad_mask)[0]


@dataclass(frozen=True)
class UpdateRequest:
    """One policy's update, as :func:`policy_update` takes it."""

    policy: Policy
    theta: Params
    obs: np.ndarray
    actions: np.ndarray
    advantages: np.ndarray
    tr: TrustRegion
    wgppi: WGPPISettings | None = None
    grad_mask: Tensor | None = None


def _together_key(request: UpdateRequest) -> tuple[Any, ...] | None:
    """Requests with one key step in one closed-form call (:func:`policy_updates`): linear
    softmax policies of one shape, no mask, one trust region, WGPPI or not alike, weighed by
    the same backend. ``None``: the request steps alone."""
    policy, w = request.policy, request.wgppi
    if not policy.closed_form or request.grad_mask is not None:
        return None
    shape = (policy.obs_dim, policy.n_actions, request.obs.shape[1:])
    weighing = None if w is None else (w.closed_form, w.beta)
    return shape, request.tr, weighing


def take_updates(requests: Sequence[UpdateRequest]) -> list[PolicyUpdate]:
    """Every request's :func:`policy_update`, in order: those that can step together
    (:func:`_together_key`) in one call per key, the others one by one. Each gets the numbers
    it gets alone (the closed form computes each run on its own data)."""
    groups: dict[Any, list[int]] = {}
    for i, request in enumerate(requests):
        key = _together_key(request)
        groups.setdefault(("alone", i) if key is None else key, []).append(i)
    done: dict[int, PolicyUpdate] = {}
    for members in groups.values():
        runs = [requests[i] for i in members]
        first = runs[0]
        samples = RunSamples([r.obs for r in runs], [r.actions for r in runs],
                             [r.advantages for r in runs])  # fmt: skip
        wgppi = None if first.wgppi is None else [r.wgppi for r in runs]
        policies = [r.policy for r in runs]
        thetas = [r.theta for r in runs]
        results = policy_updates(policies, thetas, samples, first.tr, wgppi, first.grad_mask)
        done.update(zip(members, results, strict=True))
    return [done[i] for i in range(len(requests))]
