"""The TRPO step (thesis 2.2.2, Alg. 1): CG on Fisher-vector products, then a backtracking line
search on the surrogate under the exact mean-KL bound.

Every function here is pure: flat parameter vectors and batch tensors in, tensors out. Nothing is
cached between calls, so many runs can share this code.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

from hrl_trpo.core.policies import DTYPE, Policy


@dataclass(frozen=True)
class TrustRegion:
    """Step hyperparameters (SPEC 1). No defaults here: they live once, in the config schema
    (``hrl_trpo.config.StepConfig``); :func:`hrl_trpo.learners.base.trust_region` builds one."""

    delta: float
    cg_iters: int
    cg_damping: float
    backtrack_ratio: float
    max_backtracks: int


@dataclass(frozen=True)
class PolicyBatch:
    """The samples one update sees, with the behaviour policy's distributions frozen."""

    obs: Tensor
    actions: Tensor
    advantages: Tensor
    dist_old: Tensor
    logp_old: Tensor

    @property
    def size(self) -> int:
        return self.obs.shape[0]


def make_policy_batch(
    policy: Policy, theta: Tensor, obs: Tensor, actions: Tensor, advantages: Tensor
) -> PolicyBatch:
    """Freeze ``pi_old = pi_theta`` on the batch states."""
    with torch.no_grad():
        dist_old = policy.dist(theta, obs)
        logp_old = policy.log_prob(dist_old, actions)
    return PolicyBatch(obs, actions, advantages.to(DTYPE), dist_old, logp_old)


def surrogate(policy: Policy, theta: Tensor, batch: PolicyBatch) -> Tensor:
    """``L(theta) = mean[pi_theta(a|s) / pi_old(a|s) * A]`` (eq. 2.11)."""
    logp = policy.log_prob(policy.dist(theta, batch.obs), batch.actions)
    return (torch.exp(logp - batch.logp_old) * batch.advantages).mean()


def mean_kl(policy: Policy, theta: Tensor, batch: PolicyBatch) -> Tensor:
    """``mean_s KL(pi_old(.|s) || pi_theta(.|s))`` over the batch states (eq. 2.11)."""
    return policy.kl(batch.dist_old, policy.dist(theta, batch.obs)).mean()


def surrogate_grad(policy: Policy, theta: Tensor, batch: PolicyBatch) -> Tensor:
    """``g = grad L`` at ``theta`` (eq. 3.1); at ``theta_old`` it is ``mean[grad log pi * A]``."""
    theta = theta.detach().requires_grad_(True)
    with torch.enable_grad():
        (g,) = torch.autograd.grad(surrogate(policy, theta, batch), theta)
    return g


def fisher_vector_product(
    policy: Policy, theta: Tensor, batch: PolicyBatch, damping: float = 0.0
) -> Callable[[Tensor], Tensor]:
    """``v -> (H + damping I) v``, H the Hessian of the mean KL at ``theta``, by double backprop.

    The first gradient is built once with its graph kept, so each product costs one backward pass.
    """
    theta = theta.detach().requires_grad_(True)
    with torch.enable_grad():
        (grad_kl,) = torch.autograd.grad(mean_kl(policy, theta, batch), theta, create_graph=True)

    def fvp(v: Tensor) -> Tensor:
        with torch.enable_grad():
            (hv,) = torch.autograd.grad(grad_kl @ v, theta, retain_graph=True)
        return hv + damping * v

    return fvp


def conjugate_gradient(
    avp: Callable[[Tensor], Tensor], b: Tensor, iters: int, residual_tol: float = 1e-10
) -> Tensor:
    """Approximately solve ``A x = b`` for symmetric positive-definite ``A`` given ``v -> A v``."""
    x = torch.zeros_like(b)
    r = b.clone()
    p = b.clone()
    rdotr = r @ r
    for _ in range(iters):
        if rdotr <= residual_tol:
            break
        z = avp(p)
        pz = p @ z
        if not torch.isfinite(pz) or pz <= 0:
            break
        alpha = rdotr / pz
        x = x + alpha * p
        r = r - alpha * z
        new_rdotr = r @ r
        p = r + (new_rdotr / rdotr) * p
        rdotr = new_rdotr
    return x


@dataclass(frozen=True)
class StepResult:
    """The new parameters and what the step did; when rejected, ``theta`` is the input detached
    (a view of the same storage, so bit-identical)."""

    theta: Tensor
    accepted: bool
    surrogate_before: float
    surrogate_after: float
    kl: float
    step_size: float
    backtracks: int
    grad_norm: float
    expected_improvement: float
    reason: str

    def metrics(self) -> dict[str, float | int | bool | str]:
        """The step's log fields, named by :data:`STEP_METRICS`."""
        values = (
            self.surrogate_before,
            self.surrogate_after,
            self.kl,
            self.step_size,
            self.backtracks,
            self.accepted,
            self.grad_norm,
            self.expected_improvement,
            self.reason,
        )
        return dict(zip(STEP_METRICS, values, strict=True))


STEP_METRICS = (
    "surrogate_before",
    "surrogate_after",
    "kl",
    "step_size",
    "backtracks",
    "accepted",
    "grad_norm",
    "expected_improvement",
    "step_status",
)
"""The log fields of a step (``step_status`` is :attr:`StepResult.reason`)."""


def _finite(x: Tensor) -> bool:
    return bool(torch.isfinite(x).all())


def trpo_step(
    policy: Policy,
    theta: Tensor,
    batch: PolicyBatch,
    tr: TrustRegion,
    grad: Tensor | None = None,
) -> StepResult:
    """One natural-gradient step with line search (Alg. 1, steps 4-5).

    ``grad`` replaces the batch gradient (WGPPI, eq. 3.9); the Fisher matrix, surrogate and KL are
    always those of ``batch``. The first point on ``theta + r^k beta s`` (``beta =
    sqrt(2 delta / s^T F s)``) that improves the surrogate with mean KL <= delta is taken; if none
    is, or any quantity is non-finite, ``theta`` is returned unchanged.
    """
    theta = theta.detach()
    with torch.no_grad():
        before = surrogate(policy, theta, batch)
    g = surrogate_grad(policy, theta, batch) if grad is None else grad.to(DTYPE)
    grad_norm = float(torch.linalg.vector_norm(g))
    l0 = float(before)

    def reject(reason: str, backtracks: int = 0, expected: float = 0.0) -> StepResult:
        return StepResult(theta, False, l0, l0, 0.0, 0.0, backtracks, grad_norm, expected, reason)

    if not _finite(before):
        return reject("nonfinite_surrogate")
    if not _finite(g):
        return reject("nonfinite_gradient")
    if grad_norm == 0.0:
        return reject("zero_gradient")

    fvp = fisher_vector_product(policy, theta, batch, tr.cg_damping)
    s = conjugate_gradient(fvp, g, tr.cg_iters)
    sfs = s @ fvp(s)
    if not _finite(s) or not _finite(sfs) or sfs <= 0:
        return reject("nonpositive_curvature")
    beta = math.sqrt(2.0 * tr.delta / float(sfs))
    full_step = beta * s
    expected = float(g @ full_step)

    with torch.no_grad():
        for k in range(tr.max_backtracks):
            frac = tr.backtrack_ratio**k
            candidate = theta + frac * full_step
            after = surrogate(policy, candidate, batch)
            kl = mean_kl(policy, candidate, batch)
            if _finite(after) and _finite(kl) and after > before and kl <= tr.delta:
                return StepResult(
                    candidate,
                    True,
                    l0,
                    float(after),
                    float(kl),
                    beta * frac,
                    k,
                    grad_norm,
                    expected * frac,
                    "accepted",
                )
    return reject("line_search_failed", tr.max_backtracks, expected)
