"""The autograd backend of the TRPO step (thesis 2.2.2, Alg. 1, eq. 2.11): the surrogate, the
mean KL, the gradient and Fisher-vector products of any policy by autograd, the reference every
closed-form backend is tested against. The step itself (CG, line search) is
:func:`hrl_trpo.core.step.trpo_steps`.

The functions are pure: flat parameter vectors and batch tensors in, tensors out.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from hrl_trpo.core.policies import Policy
from hrl_trpo.core.step import StepResult, TrustRegion, trpo_steps
from hrl_trpo.lazy import as_array, lazy_torch, like

if TYPE_CHECKING:
    from torch import Tensor

torch = lazy_torch()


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
    return PolicyBatch(obs, actions, advantages.to(torch.float64), dist_old, logp_old)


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


def _tensor(a: np.ndarray) -> Tensor:
    """A run's row as a fresh tensor (torch's own allocation, as its autograd results are)."""
    return torch.from_numpy(a).clone()


class AutogradMaths:
    """The autograd backend of :func:`hrl_trpo.core.step.trpo_steps`: the reference for any
    policy, one run's batch at a time. Products, sums and norms are torch's on each run's
    tensors; the Fisher-vector product is built once per run, when first needed."""

    phases: tuple[slice, ...]

    def __init__(
        self,
        policy: Policy,
        thetas: Sequence[Tensor],
        batches: Sequence[PolicyBatch],
        tr: TrustRegion,
    ) -> None:
        self.policy, self.batches = policy, batches
        self.thetas = [torch.as_tensor(t).detach() for t in thetas]
        self.runs = list(zip(self.thetas, batches, strict=True))
        self.phases = tuple(slice(k, k + 1) for k in range(tr.max_backtracks))  # in turn
        self._fvps: dict[tuple[int, float], Callable[[Tensor], Tensor]] = {}

    def dot(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return np.array([float(_tensor(x) @ _tensor(y)) for x, y in zip(a, b, strict=True)])

    def norm(self, g: np.ndarray) -> np.ndarray:
        return np.array([float(torch.linalg.vector_norm(_tensor(x))) for x in g])

    def fvp(self, v: np.ndarray, damping: float, rows: np.ndarray) -> np.ndarray:
        out = np.zeros_like(v)
        for r in np.flatnonzero(rows):
            fvp = self._fvps.get((r, damping))
            if fvp is None:
                fvp = fisher_vector_product(self.policy, *self.runs[r], damping)
                self._fvps[r, damping] = fvp
            out[r] = fvp(_tensor(v[r])).numpy()
        return out

    def surrogate_before(self) -> np.ndarray:
        with torch.no_grad():
            return np.array([float(surrogate(self.policy, t, b)) for t, b in self.runs])

    def gradients(self) -> np.ndarray:
        return np.stack([surrogate_grad(self.policy, t, b).numpy() for t, b in self.runs])

    def evaluate(self, rows: np.ndarray, candidates: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        after, kl = np.empty(candidates.shape[:2]), np.empty(candidates.shape[:2])
        with torch.no_grad():
            for i, r in enumerate(rows):
                for k, candidate in enumerate(candidates[i]):
                    theta, batch = _tensor(candidate), self.batches[r]
                    after[i, k] = float(surrogate(self.policy, theta, batch))
                    kl[i, k] = float(mean_kl(self.policy, theta, batch))
        return after, kl

    def theta(self, run: int) -> np.ndarray:
        return self.thetas[run].numpy()  # detached: the input's storage, bit for bit


def trpo_step(
    policy: Policy,
    theta: Tensor,
    batch: PolicyBatch,
    tr: TrustRegion,
    grad: Tensor | None = None,
) -> StepResult:
    """One natural-gradient step with line search (Alg. 1, steps 4-5) by autograd:
    :func:`hrl_trpo.core.step.trpo_steps` of one run.

    ``grad`` replaces the batch gradient (WGPPI, eq. 3.9); the Fisher matrix, surrogate and KL are
    always those of ``batch``. When rejected, ``theta`` is returned detached (a view of the same
    storage, so bit-identical).
    """
    maths = AutogradMaths(policy, [theta], [batch], tr)
    grads = None if grad is None else grad.detach().to(torch.float64).numpy()[None]
    (step,) = trpo_steps(maths, as_array(theta)[None], tr, grads)
    return replace(step, theta=like(theta, step.theta))
