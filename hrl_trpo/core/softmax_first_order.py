"""PPO's first-order steps for the linear softmax in closed form (eqs. 2.14, 2.15): the
objective's gradient by hand, each minibatch a few numpy array operations instead of an autograd
graph, and Adam or SGD as torch defines them (:class:`NumpyOptimiser`).

For ``pi = softmax(z)``, ``z = s~ W`` with ``s~ = [s, 1]``, a sample's term ``l(log pi)`` has
the logit gradient ``g - pi (1 . g)`` with ``g = dl / d log pi``, and the parameter gradient is
``s~^T`` times it. The clipped term's ``dl / dr`` follows torch's subgradients (``minimum``
splits a tie, ``clamp`` passes its closed interval), so the step is the autograd reference's
(:func:`hrl_trpo.core.first_order.first_order_step`) to rounding, as
``tests/test_softmax_first_order.py`` holds it."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

from hrl_trpo.core.first_order import (
    FirstOrderSettings,
    FirstOrderStep,
    Optimiser,
    PastBatches,
    minibatches,
)
from hrl_trpo.core.policies import LinearSoftmax, Policy
from hrl_trpo.core.softmax import kl, log_softmax, plane_sum
from hrl_trpo.core.trust_region import PolicyBatch
from hrl_trpo.lazy import lazy_torch

if TYPE_CHECKING:
    from torch import Tensor

torch = lazy_torch()

CLOSED_FORM_OBJECTIVES = ("clip", "kl_penalty")
"""The objectives stepped in closed form: PPO's, which take many minibatch steps per batch.
REINFORCE takes one gradient step per batch, where autograd's cost is a small part of an
iteration, and keeps the reference."""


def applies(policy: Policy, settings: FirstOrderSettings) -> bool:
    """Whether a step of ``settings`` on ``policy`` is taken here: a linear softmax and one of
    :data:`CLOSED_FORM_OBJECTIVES`."""
    return isinstance(policy, LinearSoftmax) and settings.objective in CLOSED_FORM_OBJECTIVES


@dataclass(frozen=True)
class _Samples:
    """A batch as arrays: features ``s~`` (n, d + 1), actions, advantages, ``log pi_old`` of
    every action (n, A) and of the taken one, and each sample's weight in the sum (``None``:
    the mean). ``taken``: each sample's taken action as an index into a flat (n, A) array."""

    x: np.ndarray
    actions: np.ndarray
    adv: np.ndarray
    dist_old: np.ndarray
    logp_old: np.ndarray
    coef: np.ndarray | None = None

    @classmethod
    def of(cls, batch: PolicyBatch, coef: Tensor | None = None) -> _Samples:
        obs = batch.obs.numpy()
        x = np.concatenate([obs, np.ones((len(obs), 1))], axis=1)
        return cls(x, batch.actions.numpy(), batch.advantages.numpy(), batch.dist_old.numpy(),
                   batch.logp_old.numpy(), None if coef is None else coef.numpy())  # fmt: skip

    @cached_property
    def taken(self) -> np.ndarray:
        return np.arange(len(self.actions)) * self.dist_old.shape[1] + self.actions

    def rows(self, rows: np.ndarray) -> _Samples:
        return _Samples(self.x[rows], self.actions[rows], self.adv[rows], self.dist_old[rows],
                        self.logp_old[rows])  # fmt: skip


def _log_probs(theta: np.ndarray, x: np.ndarray, actions: int) -> np.ndarray:
    """``log softmax(s~ W)`` of every sample (n, A), C-ordered: computed as action planes."""
    d = x.shape[1] - 1
    return log_softmax((x @ _weights(theta, d, actions)).T).T


def _weights(theta: np.ndarray, d: int, k: int) -> np.ndarray:
    """``W`` of ``s~ W``: ``theta``'s weights (d, A) with its biases as the last row."""
    return np.concatenate([theta[: d * k].reshape(d, k), theta[None, d * k :]])


def _terms(
    logp: np.ndarray, s: _Samples, settings: FirstOrderSettings, kl_coef: float
) -> tuple[np.ndarray, np.ndarray]:
    """Each sample's ratio term (eq. 2.15's clipped one, or ``r A`` less ``kl_coef KL``:
    eq. 2.14) and its gradient in ``log pi`` (n, A)."""
    r = np.exp(logp.reshape(-1)[s.taken] - s.logp_old)
    grad = np.zeros_like(logp)
    taken = grad.reshape(-1)  # a view: grad is C-ordered
    if settings.objective == "clip":
        eps = settings.clip
        assert eps is not None, "the clipped objective needs its epsilon"
        plain, clipped = r * s.adv, np.clip(r, 1.0 - eps, 1.0 + eps) * s.adv
        term = np.minimum(plain, clipped)
        inside = (r >= 1.0 - eps) & (r <= 1.0 + eps)
        share = np.where(
            plain < clipped, 1.0, np.where(plain > clipped, inside, 0.5 * (1 + inside))
        )
        taken[s.taken] = share * s.adv * r
        return term, grad
    term = r * s.adv
    taken[s.taken] = term
    if kl_coef:
        term = term - kl_coef * kl(s.dist_old.T, logp.T, np.exp(s.dist_old).T)
        grad += kl_coef * np.exp(s.dist_old)
    return term, grad


def _value_grad(
    theta: np.ndarray, s: _Samples, settings: FirstOrderSettings, kl_coef: float, entropy: float
) -> tuple[float, np.ndarray]:
    """The samples' objective (their mean, or with ``coef`` the weighted sum) plus ``entropy``
    times the mean entropy, and its gradient in ``theta``."""
    d = s.x.shape[1] - 1
    logp = _log_probs(theta, s.x, s.dist_old.shape[1])
    term, grad = _terms(logp, s, settings, kl_coef)
    weight = np.full(len(term), 1.0 / len(term)) if s.coef is None else s.coef
    value = float(term.mean()) if s.coef is None else float((s.coef * term).sum())
    grad *= weight[:, None]
    if entropy:
        p = np.exp(logp)
        value += entropy * float(-plane_sum((p * logp).T).mean())
        grad -= (entropy / len(term)) * p * (logp + 1.0)
    dz = grad - np.exp(logp) * plane_sum(grad.T)[:, None]
    gw = s.x.T @ dz
    return value, np.concatenate([gw[:d].ravel(), gw[d]])


def _step_value_grad(
    theta: np.ndarray,
    s: _Samples,
    settings: FirstOrderSettings,
    kl_coef: float,
    past: tuple[float, _Samples | None, np.ndarray | None] | None,
) -> tuple[float, np.ndarray]:
    """:func:`hrl_trpo.core.first_order.step_objective` and its gradient."""
    value, grad = _value_grad(theta, s, settings, kl_coef, settings.entropy_coef)
    if past is None:
        return value, grad
    current, pooled, fixed = past
    value, grad = current * value, current * grad
    if fixed is not None:
        return value + float(theta @ fixed), grad + fixed
    assert pooled is not None
    more, more_grad = _value_grad(theta, pooled, settings, kl_coef, 0.0)
    return value + more, grad + more_grad


def _mean_kl(theta: np.ndarray, s: _Samples) -> float:
    logp = _log_probs(theta, s.x, s.dist_old.shape[1])
    return float(kl(s.dist_old.T, logp.T, np.exp(s.dist_old).T).mean())


class NumpyOptimiser:
    """torch's Adam (its single-tensor form) or SGD on a numpy parameter vector, minimising;
    its state is kept in ``optimiser.state`` as plain arrays between steps."""

    BETAS, EPS = (0.9, 0.999), 1e-8  # torch.optim.Adam's defaults, as the reference takes them

    def __init__(self, optimiser: Optimiser, size: int) -> None:
        self.kind, self.lr = optimiser.kind, optimiser.lr
        state = optimiser.state or {"step": 0, "exp_avg": np.zeros(size),
                                    "exp_avg_sq": np.zeros(size)}  # fmt: skip
        if "state" in state:  # torch's own state_dict (a run checkpointed by the autograd step)
            state = _from_torch(state, size)
        self.t, self.m, self.v = state["step"], state["exp_avg"].copy(), state["exp_avg_sq"].copy()

    def step(self, theta: np.ndarray, grad: np.ndarray) -> np.ndarray:
        if self.kind == "sgd":
            return theta - self.lr * grad
        (b1, b2), self.t = self.BETAS, self.t + 1
        self.m += (grad - self.m) * (1 - b1)
        self.v = self.v * b2 + (1 - b2) * grad * grad
        step_size = self.lr / (1 - b1**self.t)
        denom = np.sqrt(self.v) / math.sqrt(1 - b2**self.t) + self.EPS
        return theta - step_size * (self.m / denom)

    def keep(self, optimiser: Optimiser) -> None:
        if self.kind == "adam":
            optimiser.state = {"step": self.t, "exp_avg": self.m, "exp_avg_sq": self.v}


def _from_torch(state_dict: dict, size: int) -> dict:
    """torch Adam's ``state_dict`` of one parameter as :class:`NumpyOptimiser` keeps it."""
    kept = state_dict["state"].get(0, {})
    zeros = torch.zeros(size, dtype=torch.float64)
    return {"step": int(kept.get("step", 0)), "exp_avg": kept.get("exp_avg", zeros).numpy(),
            "exp_avg_sq": kept.get("exp_avg_sq", zeros).numpy()}  # fmt: skip


def closed_form_step(
    theta: Tensor,
    batch: PolicyBatch,
    settings: FirstOrderSettings,
    optimiser: Optimiser,
    rng: np.random.Generator,
    kl_coef: float = 0.0,
    past: PastBatches | None = None,
) -> FirstOrderStep:
    """:func:`hrl_trpo.core.first_order.first_order_step` of a linear softmax, in closed form:
    the same passes, shuffles, clipping and metrics."""
    s, params = _Samples.of(batch), theta.detach().numpy().copy()
    earlier = None
    if past is not None:
        pooled = None if past.pooled is None else _Samples.of(past.pooled, past.coef)
        fixed = None if past.grad is None else past.grad.numpy()
        earlier = (past.current, pooled, fixed)
    before, _ = _value_grad(params, s, settings, kl_coef, settings.entropy_coef)
    opt, first_norm, steps = NumpyOptimiser(optimiser, len(params)), math.nan, 0
    for _ in range(settings.epochs):
        for rows in minibatches(batch.size, settings.minibatch_size, rng):
            _, grad = _step_value_grad(params, s.rows(rows.numpy()), settings, kl_coef, earlier)
            norm = float(np.linalg.norm(grad))
            first_norm = norm if steps == 0 else first_norm
            if settings.max_grad_norm > 0:
                grad = grad * min(settings.max_grad_norm / (norm + 1e-6), 1.0)
            params = opt.step(params, -grad)
            steps += 1
    opt.keep(optimiser)
    after, _ = _value_grad(params, s, settings, kl_coef, settings.entropy_coef)
    new = torch.from_numpy(params).to(torch.float64)
    return FirstOrderStep(new, before, after, _mean_kl(params, s), first_norm, steps)
