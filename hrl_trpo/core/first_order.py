"""First-order policy gradient steps on a whole-episode batch: REINFORCE (thesis 2.2.1, the
Monte Carlo gradient of eq. 2.7), PPO's adaptive-KL penalty (eq. 2.14) and PPO's clipped
objective (eq. 2.15), each by a torch optimiser (Adam or SGD) on the flat parameter vector.

Everything is a pure function of ``(policy, theta, batch)`` but the optimiser's state, which the
caller keeps (:class:`Optimiser`) so that Adam's moments carry over from batch to batch. WGPPI's
earlier batches (thesis 3.3, eqs. 3.8-3.9) enter a step as :class:`PastBatches`, a weighted term
added to the current batch's weighted objective (docs/readings.md: the two readings).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from hrl_trpo.core.policies import Policy
from hrl_trpo.core.trust_region import PolicyBatch
from hrl_trpo.lazy import lazy_torch

if TYPE_CHECKING:
    from torch import Tensor

torch = lazy_torch()

OBJECTIVES = ("reinforce", "kl_penalty", "clip")
"""What a first-order step maximises: ``mean[log pi * A]``, eq. 2.14, eq. 2.15."""


@dataclass(frozen=True)
class FirstOrderSettings:
    """One algorithm's first-order step (no defaults here: they live once, in the config
    schemas). ``epochs`` passes over the batch in shuffled minibatches of ``minibatch_size``
    states (0: the whole batch, one gradient step a pass); ``clip`` is eq. 2.15's epsilon and
    ``kl_target`` the adaptive penalty's target (eq. 2.14), ``None`` for the objectives without
    them; ``max_grad_norm`` clips the gradient's norm (0: off); ``entropy_coef`` weighs a bonus
    on the mean entropy (0: off)."""

    objective: str
    optimiser: str
    lr: float
    epochs: int
    minibatch_size: int
    max_grad_norm: float
    entropy_coef: float
    clip: float | None = None
    kl_target: float | None = None


def ratio_terms(r: Tensor, adv: Tensor, settings: FirstOrderSettings) -> Tensor:
    """Each sample's ``min(r A, clip(r, 1 - eps, 1 + eps) A)`` (eq. 2.15) for the clipped
    objective, else ``r A`` (eq. 2.14's first term, eq. 2.11's surrogate)."""
    if settings.objective != "clip":
        return r * adv
    assert settings.clip is not None, "the clipped objective needs its epsilon"
    return torch.minimum(r * adv, torch.clamp(r, 1.0 - settings.clip, 1.0 + settings.clip) * adv)


def objective(
    policy: Policy,
    theta: Tensor,
    batch: PolicyBatch,
    rows: Tensor,
    settings: FirstOrderSettings,
    kl_coef: float,
) -> Tensor:
    """The minibatch ``rows``'s objective to maximise: REINFORCE's ``mean[log pi * A]`` (its
    gradient is eq. 2.7's estimate), eq. 2.14's ``mean[r A] - kl_coef * KL`` or eq. 2.15's
    ``mean[min(r A, clip(r, 1 - eps, 1 + eps) A)]``; plus the entropy bonus, if any."""
    adv = batch.advantages[rows]
    dist = policy.dist(theta, batch.obs[rows])
    if settings.objective == "reinforce":
        value = (policy.log_prob(dist, batch.actions[rows]) * adv).mean()
    else:
        r = torch.exp(policy.log_prob(dist, batch.actions[rows]) - batch.logp_old[rows])
        value = ratio_terms(r, adv, settings).mean()
        if settings.objective == "kl_penalty":
            value = value - kl_coef * policy.kl(batch.dist_old[rows], dist).mean()
    if settings.entropy_coef:
        value = value + settings.entropy_coef * policy.entropy(dist).mean()
    return value


def objective_grad(
    policy: Policy, theta: Tensor, batch: PolicyBatch, settings: FirstOrderSettings, kl_coef: float
) -> Tensor:
    """The gradient of the whole batch's :func:`objective` at ``theta``, without the entropy
    bonus: at the batch's own policy it is eq. 2.7's estimate (the raw gradient ``g_j`` WGPPI
    stores, Alg. 2 line 6)."""
    param = torch.as_tensor(theta).detach().clone().requires_grad_(True)
    raw = dataclasses.replace(settings, entropy_coef=0.0)
    with torch.enable_grad():
        value = objective(policy, param, batch, torch.arange(batch.size), raw, kl_coef)
        (grad,) = torch.autograd.grad(value, param)
    return grad


def pooled_objective(
    policy: Policy,
    theta: Tensor,
    pooled: PolicyBatch,
    coef: Tensor,
    settings: FirstOrderSettings,
    kl_coef: float,
) -> Tensor:
    """``sum_i c_i l_i`` over earlier batches pooled in one (sample i of batch j has ``c_i =
    w_j / N_j``, so each batch's mean is weighted by ``w_j``), each with its own ``pi_old``:
    ``l = min(r A, clip(r) A)`` (eq. 2.15), or ``r A`` (REINFORCE: eq. 2.11's surrogate, whose
    gradient at ``pi_old`` is the batch's REINFORCE gradient) less ``kl_coef KL`` (eq. 2.14)."""
    dist = policy.dist(theta, pooled.obs)
    r = torch.exp(policy.log_prob(dist, pooled.actions) - pooled.logp_old)
    term = ratio_terms(r, pooled.advantages, settings)
    if settings.objective == "kl_penalty":
        term = term - kl_coef * policy.kl(pooled.dist_old, dist)
    return (coef * term).sum()


@dataclass(frozen=True)
class PastBatches:
    """WGPPI's memory as a first-order step takes it (eq. 3.9): the current batch's weight
    ``current`` (``w_n``) and the earlier batches of weight > 0. Reading ``surrogate``: their
    objectives at the step's parameters, pooled (``pooled``, ``coef``: :func:`pooled_objective`);
    reading ``gradient``: their fixed raw gradients ``grad = sum_j w_j g_j``, i.e. each earlier
    objective's first-order expansion at its ``theta_j``."""

    current: float
    pooled: PolicyBatch | None = None
    coef: Tensor | None = None
    grad: Tensor | None = None

    def term(
        self, policy: Policy, theta: Tensor, settings: FirstOrderSettings, kl_coef: float
    ) -> Tensor:
        """The earlier batches' weighted objective at ``theta``, whose gradient the step adds."""
        if self.grad is not None:
            return theta @ self.grad
        assert self.pooled is not None and self.coef is not None
        return pooled_objective(policy, theta, self.pooled, self.coef, settings, kl_coef)


def past_batches(
    weights: np.ndarray, batches: list[PolicyBatch], grads: Tensor, reading: str
) -> PastBatches | None:
    """The earlier batches of ``weights`` (over the memory, oldest first, the last the current
    batch; ``batches`` and ``grads`` (M, P) aligned with it) as a step takes them; ``None`` when
    the current batch has all the weight (memory 1, ``beta = inf``): the plain step, exactly."""
    current, earlier = float(weights[-1]), np.flatnonzero(weights[:-1] > 0)
    if current == 1.0 and len(earlier) == 0:
        return None
    w = torch.as_tensor(weights[earlier], dtype=torch.float64)
    if reading == "gradient":
        return PastBatches(current, grad=(w[:, None] * grads[earlier]).sum(0))
    chosen = [batches[j] for j in earlier]
    sizes = torch.tensor([b.size for b in chosen])
    pooled = PolicyBatch(
        *(torch.cat([getattr(b, f) for b in chosen]) for f in PolicyBatch.__dataclass_fields__)
    )
    return PastBatches(current, pooled, torch.repeat_interleave(w / sizes, sizes))


def step_objective(
    policy: Policy,
    theta: Tensor,
    batch: PolicyBatch,
    rows: Tensor,
    settings: FirstOrderSettings,
    kl_coef: float,
    past: PastBatches | None,
) -> Tensor:
    """What one gradient step maximises: :func:`objective` of the current minibatch, or with
    WGPPI's ``past`` (eq. 3.9) ``w_n`` times it plus the earlier batches' weighted term."""
    value = objective(policy, theta, batch, rows, settings, kl_coef)
    if past is None:
        return value
    return past.current * value + past.term(policy, theta, settings, kl_coef)


def adapt_kl_coef(kl_coef: float, kl: float, target: float) -> float:
    """PPO's adaptive penalty (eq. 2.14, Schulman et al. 2017 sec. 4): halve the coefficient when
    the batch's KL is below ``target / 1.5``, double it above ``1.5 * target``."""
    if kl < target / 1.5:
        return kl_coef / 2.0
    if kl > target * 1.5:
        return kl_coef * 2.0
    return kl_coef


class Optimiser:
    """A torch optimiser over one flat parameter vector whose state outlives each step: it is
    kept as the optimiser's own ``state_dict`` (tensors and plain values, which a checkpoint
    holds) and loaded into a fresh optimiser at every step."""

    def __init__(self, kind: str, lr: float) -> None:
        if kind not in ("adam", "sgd"):
            raise ValueError(f"optimiser {kind!r}: use adam or sgd")
        self.kind, self.lr = kind, lr
        self.state: dict[str, Any] | None = None

    def bind(self, theta: Tensor) -> torch.optim.Optimizer:
        """A torch optimiser of ``theta`` (a leaf that requires grad) in the kept state."""
        cls = torch.optim.Adam if self.kind == "adam" else torch.optim.SGD
        opt = cls([theta], lr=self.lr)
        if self.state is not None:
            opt.load_state_dict(self.state)
        return opt

    def keep(self, opt: torch.optim.Optimizer) -> None:
        self.state = opt.state_dict()


def minibatches(n: int, size: int, rng: np.random.Generator) -> list[Tensor]:
    """One pass over ``n`` states: a shuffle in minibatches of ``size`` (0 or >= n: the whole
    batch, unshuffled), the last one shorter when ``size`` does not divide ``n``."""
    if size <= 0 or size >= n:
        return [torch.arange(n)]
    order = torch.from_numpy(rng.permutation(n))
    return list(torch.split(order, size))


@dataclass(frozen=True)
class FirstOrderStep:
    """The new parameters and what the step did."""

    theta: Tensor
    objective_before: float
    objective_after: float
    kl: float
    grad_norm: float
    gradient_steps: int

    def metrics(self) -> dict[str, float | int]:
        return {
            "surrogate_before": self.objective_before,
            "surrogate_after": self.objective_after,
            "kl": self.kl,
            "grad_norm": self.grad_norm,
            "gradient_steps": self.gradient_steps,
        }


def first_order_step(
    policy: Policy,
    theta: Tensor,
    batch: PolicyBatch,
    settings: FirstOrderSettings,
    optimiser: Optimiser,
    rng: np.random.Generator,
    kl_coef: float = 0.0,
    past: PastBatches | None = None,
) -> FirstOrderStep:
    """``settings.epochs`` passes of gradient ascent on :func:`step_objective` over the batch,
    from ``theta``; the KL and the objectives are the current batch's whole :func:`objective`,
    before and after. ``grad_norm`` is the first step's gradient norm before any clipping."""
    everything = torch.arange(batch.size)
    with torch.no_grad():
        before = float(objective(policy, theta, batch, everything, settings, kl_coef))
    param = torch.as_tensor(theta).detach().clone().requires_grad_(True)
    opt, first_norm, steps = optimiser.bind(param), math.nan, 0
    for _ in range(settings.epochs):
        for rows in minibatches(batch.size, settings.minibatch_size, rng):
            opt.zero_grad(set_to_none=True)
            (-step_objective(policy, param, batch, rows, settings, kl_coef, past)).backward()
            norm = float(torch.linalg.vector_norm(param.grad))
            first_norm = norm if steps == 0 else first_norm
            if settings.max_grad_norm > 0:
                torch.nn.utils.clip_grad_norm_([param], settings.max_grad_norm)
            opt.step()
            steps += 1
    optimiser.keep(opt)
    new = param.detach()
    with torch.no_grad():
        after = float(objective(policy, new, batch, everything, settings, kl_coef))
        kl = float(policy.kl(batch.dist_old, policy.dist(new, batch.obs)).mean())
    return FirstOrderStep(new, before, after, kl, first_norm, steps)
