"""Weighted Gradients with Policy Proximity Information (thesis 3.3, Alg. 2, eq. 3.7-3.9).

A FIFO memory keeps, for each of the last M batches, the parameters ``theta_j`` it was sampled
with, its raw gradient ``g_j`` (computed at ``theta_j`` on batch j) and its states. The caller
appends the current batch first (Alg. 2, lines 3 and 6); the weighting then gives every entry,
the current one included at distance 0, the weight ``softmax(-beta d)`` and returns ``g_WGPPI =
sum_j w_j g_j``, which replaces the raw gradient in the step.

The memory, the rules of the weighting (:func:`proximity`, :func:`proximity_weights`,
:func:`weighted_gradient`) and its statistics are written once, for numpy arrays (the closed
form, :func:`hrl_trpo.core.softmax_trpo.wgppi_gradients`, runs leading) and torch tensors (the
autograd reference below, :func:`wgppi_gradient`), each reducing with its own sums. The
distances ``d(n, j)`` are the backend's.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from hrl_trpo.core.distances import Divergence, kl, policy_distances
from hrl_trpo.core.policies import Policy
from hrl_trpo.core.step import ordered_sum
from hrl_trpo.core.trust_region import PolicyBatch, surrogate_grad
from hrl_trpo.lazy import is_tensor, lazy_torch

if TYPE_CHECKING:
    from torch import Tensor

torch = lazy_torch()

Array = Any
"""A numpy array or a torch tensor: the weighting takes either, and keeps to its kind."""


def _float64(x: np.ndarray | Tensor) -> np.ndarray:
    """``x`` as a float64 array (a float64 tensor's own storage, not a copy)."""
    if is_tensor(x):
        return x.detach().to(torch.float64).numpy()
    return np.asarray(x, dtype=np.float64)


@dataclass(frozen=True)
class MemoryEntry:
    """One batch: the parameters it was sampled with, its raw gradient there, its states, and
    what a backend keeps of ``pi_j`` on those states (the closed form: its log-probabilities
    and probabilities, fixed once stored)."""

    theta: np.ndarray
    grad: np.ndarray
    obs: np.ndarray
    own: tuple[np.ndarray, ...] = ()


@dataclass(frozen=True)
class StackedMemory:
    """All entries as tensors, oldest first: states zero-padded to the longest batch."""

    thetas: Tensor
    grads: Tensor
    obs: Tensor
    lengths: Tensor


class GradientMemory:
    """FIFO of the last ``capacity`` batches (Alg. 2's memory M): appending to a full memory
    evicts the oldest entry. Arrays are stored as float64 (a float64 tensor's storage as is)."""

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"memory capacity={capacity!r} must be >= 1")
        self.capacity = capacity
        self._entries: deque[MemoryEntry] = deque(maxlen=capacity)

    def __len__(self) -> int:
        return len(self._entries)

    @property
    def entries(self) -> tuple[MemoryEntry, ...]:
        """Oldest first; the last one is the newest."""
        return tuple(self._entries)

    def append(
        self,
        theta: np.ndarray | Tensor,
        grad: np.ndarray | Tensor,
        obs: np.ndarray | Tensor,
        own: tuple[np.ndarray, ...] = (),
    ) -> None:
        """Store batch j: ``theta_j`` (P,), raw gradient ``g_j`` (P,), states (N_j, obs_dim)."""
        theta, grad, obs = _float64(theta), _float64(grad), _float64(obs)
        if theta.ndim != 1 or grad.shape != theta.shape:
            raise ValueError(
                f"theta and grad must be equal 1-D shapes, got {theta.shape} and {grad.shape}"
            )
        if obs.ndim != 2 or obs.shape[0] == 0:
            raise ValueError(f"obs must be a non-empty (N, obs_dim) batch, got {obs.shape}")
        if self._entries:
            last = self._entries[-1]
            if last.theta.shape != theta.shape or last.obs.shape[1] != obs.shape[1]:
                raise ValueError(
                    f"entry shapes theta {theta.shape}, obs {obs.shape} do not match the "
                    f"memory's theta {last.theta.shape}, obs_dim {last.obs.shape[1]}"
                )
        self._entries.append(MemoryEntry(theta, grad, obs, own))

    def stacked(self) -> StackedMemory:
        """The entries as (M, ...) tensors for batched distances (one copy, no per-sample work)."""
        if not self._entries:
            raise ValueError("the gradient memory is empty")
        entries = self._entries
        return StackedMemory(
            thetas=torch.stack([torch.from_numpy(e.theta) for e in entries]),
            grads=torch.stack([torch.from_numpy(e.grad) for e in entries]),
            obs=torch.nn.utils.rnn.pad_sequence(
                [torch.from_numpy(e.obs) for e in entries], batch_first=True
            ),
            lengths=torch.tensor([e.obs.shape[0] for e in entries]),
        )


WGPPI_METRICS = (
    "wgppi_ess",
    "wgppi_current_weight",
    "wgppi_min_distance",
    "wgppi_mean_distance",
    "wgppi_memory",
)
"""The log fields of a weighting: ESS ``1/sum w^2``, the current batch's weight, the min and
mean distance to the other entries, the memory's size."""


def _xp(x: Array) -> Any:
    """The array library of ``x``: torch for a tensor, else numpy."""
    return torch if is_tensor(x) else np


def proximity(distances: Array, same: Array) -> Array:
    """The distances the weights take (eq. 3.7): exactly 0 for entries at the current
    parameters (``same``), else ``d`` clipped at 0 (a rounding below 0 is no distance)."""
    if is_tensor(distances):
        return torch.where(same, 0.0, distances.clamp(min=0.0))
    return np.where(same, 0.0, np.maximum(distances, 0.0))


def proximity_weights(distances: Array, beta: float, valid: Array | None = None) -> Array:
    """``w = softmax(-beta d)`` over the last axis (the weight formula between eq. 3.8 and 3.9),
    ``beta`` in [0, inf]; entries not ``valid`` (padding) get weight 0.

    ``d = 0`` has logit 0 for every beta, so ``beta = inf`` puts all mass, equally, on the entries
    at distance exactly 0 (the current batch, and earlier batches at the same parameters after a
    rejected step) instead of ``softmax(-inf * 0) = NaN``. A non-finite distance (a diverged
    policy) gets weight 0. At least one distance must be finite (the current one is 0).
    """
    if not beta >= 0.0:
        raise ValueError(f"beta={beta!r} must be >= 0 (inf allowed)")
    xp = _xp(distances)
    logits = xp.where(distances == 0, 0.0, -beta * distances)
    keep = xp.isfinite(distances) if valid is None else xp.isfinite(distances) & valid
    logits = xp.where(keep, logits, -math.inf)
    if xp is torch:
        return torch.softmax(logits, dim=-1)
    e = np.exp(logits - logits.max(axis=-1, keepdims=True))
    return e / ordered_sum(e)[..., None]


def weighted_gradient(weights: Array, grads: Array) -> Array:
    """``g_WGPPI = sum_j w_j g_j`` (eq. 3.9) over the memory axis of ``grads (..., M, P)``; an
    entry of weight 0 adds exactly nothing (a non-finite ``g_j`` included)."""
    w = weights[..., None]
    terms = _xp(w).where(w > 0, w * grads, 0.0)
    return terms.sum(-2) if is_tensor(terms) else ordered_sum(terms, axis=-2)


def weighting_metrics(weights: Array, distances: Array) -> dict[str, float | int]:
    """A run's log fields from its weights and distances over its memory (oldest first, the
    last the current batch); min/mean distance exclude the current entry (NaN if alone)."""
    others = distances[:-1]
    if is_tensor(weights):
        ess, mean = 1.0 / (weights**2).sum(), others.mean() if others.numel() else math.nan
    else:
        ess = 1.0 / ordered_sum(weights * weights)
        mean = ordered_sum(others) / len(others) if len(others) else math.nan
    values = (
        float(ess),
        float(weights[-1]),
        float(others.min()) if len(others) else math.nan,
        float(mean),
        len(weights),
    )
    return dict(zip(WGPPI_METRICS, values, strict=True))


def no_weighting(size: int) -> dict[str, float | int]:
    """The log fields of a weighting that did not happen (a non-finite raw gradient, never
    stored) beside a memory of ``size`` entries."""
    return dict(zip(WGPPI_METRICS, (math.nan,) * 4 + (size,), strict=True))


@dataclass(frozen=True)
class WeightedGradient:
    """``g_WGPPI`` (eq. 3.9) with the weights and distances over the memory, oldest first; the
    last entry is the current batch."""

    grad: Tensor
    weights: Tensor
    distances: Tensor
    stored: bool = True  # False: a non-finite raw gradient, not stored and not weighted
    size: int | None = None  # the memory's size when not stored

    def metrics(self) -> dict[str, float | int]:
        """Per-iteration log fields (:func:`weighting_metrics`)."""
        if not self.stored:
            return no_weighting(self.size or 0)
        return weighting_metrics(self.weights, self.distances)


def wgppi_gradient(
    policy: Policy, memory: GradientMemory, beta: float, divergence: Divergence = kl
) -> WeightedGradient:
    """``g_WGPPI = sum_j w_j g_j``, ``w = softmax(-beta d_nj)`` over every entry (eq. 3.7-3.9),
    the distances by autograd's policy maths.

    The newest entry is the current policy n with its batch (the caller appends it first).
    ``d_nj`` is eq. 3.7 with ``divergence`` (default: KL, i.e. the symmetric KL of eq. 3.8),
    batched over the entries; entries whose parameters equal the current ones are at distance
    exactly 0. So capacity 1, or ``beta = inf`` with no earlier entry at the current parameters,
    give exactly the current raw gradient; ``beta = inf`` after rejected steps gives the plain
    mean of the raw gradients of all batches sampled at the current parameters.
    """
    mem = memory.stacked()
    current = len(memory) - 1
    theta_n = mem.thetas[current]
    obs_n = mem.obs[current, : mem.lengths[current]]
    with torch.no_grad():
        same = (mem.thetas == theta_n).all(-1)
        if bool(same.all()):  # every entry at the current parameters (a memory of 1): d = 0
            d = torch.zeros(len(same), dtype=mem.thetas.dtype)
        else:
            d = policy_distances(
                policy, divergence, theta_n, obs_n, mem.thetas, mem.obs, mem.lengths
            )
        d = proximity(d, same)
        w = proximity_weights(d, beta)
        grad = weighted_gradient(w, mem.grads)
    return WeightedGradient(grad, w, d)


def observe_and_weight(
    policy: Policy,
    theta: Tensor,
    batch: PolicyBatch,
    memory: GradientMemory,
    beta: float,
    divergence: Divergence = kl,
) -> WeightedGradient:
    """Alg. 2, lines 3-7: store the batch's raw gradient at ``theta`` with its states, then
    weight the whole memory (the batch included, at distance 0). A non-finite raw gradient is
    never stored: it comes back as is (its step is then rejected), with NaN weights."""
    grad = surrogate_grad(policy, theta, batch)
    if not bool(torch.isfinite(grad).all()):
        nan = torch.full((max(len(memory), 1),), math.nan, dtype=torch.float64)
        return WeightedGradient(grad, nan, nan, stored=False, size=len(memory))
    memory.append(theta, grad, batch.obs)
    return wgppi_gradient(policy, memory, beta, divergence)
