"""Weighted Gradients with Policy Proximity Information (thesis 3.3, Alg. 2, eq. 3.7-3.9).

A FIFO memory keeps, for each of the last M batches, the parameters ``theta_j`` it was sampled
with, its raw gradient ``g_j`` (computed at ``theta_j`` on batch j) and its states. The caller
appends the current batch first (Alg. 2, lines 3 and 6); :func:`wgppi_gradient` then weights all
entries, the current one included at distance 0, by ``softmax(-beta d)`` and returns
``g_WGPPI = sum_j w_j g_j``. The result replaces the raw gradient in ``trpo_step(grad=...)``.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import torch
from torch import Tensor
from torch.nn.utils.rnn import pad_sequence

from hrl_trpo.core.distances import Divergence, kl, policy_distances
from hrl_trpo.core.policies import DTYPE, Policy
from hrl_trpo.core.trust_region import PolicyBatch, surrogate_grad


@dataclass(frozen=True)
class MemoryEntry:
    """One batch: the parameters it was sampled with, its raw gradient there, its states."""

    theta: Tensor
    grad: Tensor
    obs: Tensor


@dataclass(frozen=True)
class StackedMemory:
    """All entries as tensors, oldest first: states zero-padded to the longest batch."""

    thetas: Tensor
    grads: Tensor
    obs: Tensor
    lengths: Tensor


class GradientMemory:
    """FIFO of the last ``capacity`` batches (Alg. 2's memory M): appending to a full memory
    evicts the oldest entry. Tensors are stored as given (detached, not copied) and stacked on
    demand by :meth:`stacked`."""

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

    def append(self, theta: Tensor, grad: Tensor, obs: Tensor) -> None:
        """Store batch j: ``theta_j`` (P,), raw gradient ``g_j`` (P,), states (N_j, obs_dim)."""
        theta, grad = theta.detach().to(DTYPE), grad.detach().to(DTYPE)
        obs = obs.detach().to(DTYPE)
        if theta.ndim != 1 or grad.shape != theta.shape:
            raise ValueError(
                f"theta and grad must be equal 1-D shapes, got {tuple(theta.shape)} and "
                f"{tuple(grad.shape)}"
            )
        if obs.ndim != 2 or obs.shape[0] == 0:
            raise ValueError(f"obs must be a non-empty (N, obs_dim) batch, got {tuple(obs.shape)}")
        if self._entries:
            last = self._entries[-1]
            if last.theta.shape != theta.shape or last.obs.shape[1] != obs.shape[1]:
                raise ValueError(
                    f"entry shapes theta {tuple(theta.shape)}, obs {tuple(obs.shape)} do not "
                    f"match the memory's theta {tuple(last.theta.shape)}, obs_dim "
                    f"{last.obs.shape[1]}"
                )
        self._entries.append(MemoryEntry(theta, grad, obs))

    def stacked(self) -> StackedMemory:
        """The entries as (M, ...) tensors for batched distances (one copy, no per-sample work)."""
        if not self._entries:
            raise ValueError("the gradient memory is empty")
        entries = self._entries
        return StackedMemory(
            thetas=torch.stack([e.theta for e in entries]),
            grads=torch.stack([e.grad for e in entries]),
            obs=pad_sequence([e.obs for e in entries], batch_first=True),
            lengths=torch.tensor([e.obs.shape[0] for e in entries]),
        )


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
        """Per-iteration log fields; min/mean distance exclude the current entry (NaN if alone)."""
        if not self.stored:
            return dict(zip(WGPPI_METRICS, (math.nan,) * 4 + (self.size,), strict=True))
        others = self.distances[:-1]
        values = (
            float(1.0 / (self.weights**2).sum()),
            float(self.weights[-1]),
            float(others.min()) if others.numel() else math.nan,
            float(others.mean()) if others.numel() else math.nan,
            int(self.weights.numel()),
        )
        return dict(zip(WGPPI_METRICS, values, strict=True))


WGPPI_METRICS = (
    "wgppi_ess",
    "wgppi_current_weight",
    "wgppi_min_distance",
    "wgppi_mean_distance",
    "wgppi_memory",
)
"""The log fields of a weighting: ESS ``1/sum w^2``, the current batch's weight, the min and
mean distance to the other entries, the memory's size."""


def proximity_weights(distances: Tensor, beta: float) -> Tensor:
    """``w = softmax(-beta d)`` (the weight formula between eq. 3.8 and 3.9), ``beta`` in [0, inf].

    ``d = 0`` has logit 0 for every beta, so ``beta = inf`` puts all mass, equally, on the entries
    at distance exactly 0 (the current batch, and earlier batches at the same parameters after a
    rejected step) instead of ``softmax(-inf * 0) = NaN``. A non-finite distance (a diverged
    policy) gets weight 0. At least one distance must be finite (the current one is 0).
    """
    if not beta >= 0.0:
        raise ValueError(f"beta={beta!r} must be >= 0 (inf allowed)")
    logits = torch.where(distances == 0, 0.0, -beta * distances)
    logits = torch.where(torch.isfinite(distances), logits, -math.inf)
    return torch.softmax(logits, dim=0)


def wgppi_gradient(
    policy: Policy, memory: GradientMemory, beta: float, divergence: Divergence = kl
) -> WeightedGradient:
    """``g_WGPPI = sum_j w_j g_j``, ``w = softmax(-beta d_nj)`` over every entry (eq. 3.7-3.9).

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
        d = policy_distances(policy, divergence, theta_n, obs_n, mem.thetas, mem.obs, mem.lengths)
        same = (mem.thetas == theta_n).all(dim=1)
        d = torch.where(same, 0.0, d.clamp(min=0.0))
        w = proximity_weights(d, beta)
        grad = torch.where(w[:, None] > 0, w[:, None] * mem.grads, 0.0).sum(0)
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
        nan = torch.full((max(len(memory), 1),), math.nan, dtype=DTYPE)
        return WeightedGradient(grad, nan, nan, stored=False, size=len(memory))
    memory.append(theta, grad, batch.obs)
    return wgppi_gradient(policy, memory, beta, divergence)
