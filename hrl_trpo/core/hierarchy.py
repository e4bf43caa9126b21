"""The hierarchical policy's learner state, shared by Alg. 3 and Alg. 4 (thesis 4.2): the
parameters of the gating network and the sub-policies, option-choice samples, Alg. 4's sample
buffers, option pruning (thesis ch. 5) and the per-update log records."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from hrl_trpo.core.hier_policy import GatingSoftmax
from hrl_trpo.core.policies import Policy
from hrl_trpo.core.step import STEP_METRICS
from hrl_trpo.core.update import PolicyUpdate
from hrl_trpo.core.wgppi import WGPPI_METRICS, GradientMemory, MemoryEntry, StackedMemory
from hrl_trpo.lazy import SeededGenerator, lazy_torch
from hrl_trpo.shared import EVENT, UPDATE, Episodes

if TYPE_CHECKING:
    from torch import Tensor

torch = lazy_torch()

GATE = "gate"
NO_UPDATE: dict[str, Any] = {
    **dict.fromkeys(STEP_METRICS, math.nan),
    "accepted": False,
    "step_status": "none",
    "entropy": math.nan,
}
"""The TRPO metrics of an iteration in which no policy was updated."""
NO_WGPPI_UPDATE: dict[str, Any] = {
    **NO_UPDATE,
    **dict.fromkeys(WGPPI_METRICS, math.nan),
}


@dataclass
class Hierarchy:
    """The learner's parameters: the gating network's ``phi`` and one ``theta`` per option."""

    gating: GatingSoftmax
    sub: Policy
    phi: Tensor
    thetas: list[Tensor]

    @property
    def n_options(self) -> int:
        return self.gating.n_options

    def policy(self, index: int) -> tuple[Policy, Tensor]:
        """Policy ``index``: sub-policy ``index < K``, the gating network for ``index == K``."""
        if index == self.n_options:
            return self.gating, self.phi
        return self.sub, self.thetas[index]

    def set_params(self, index: int, theta: Tensor) -> None:
        if index == self.n_options:
            self.phi = theta
        else:
            self.thetas[index] = theta


def make_hierarchy(
    sub: Policy, n_options: int, generator: torch.Generator | SeededGenerator
) -> Hierarchy:
    """Sub-policies 0..K-1 are initialised in order from ``generator`` (so sub-policy 0 starts
    where a flat policy of the same seed would); the gating network starts uniform (zeros)."""
    thetas = [torch.as_tensor(sub.init_params(generator)) for _ in range(n_options)]
    gating = GatingSoftmax(sub.obs_dim, n_options)
    return Hierarchy(gating, sub, torch.as_tensor(gating.init_params(generator)), thetas)


def policy_name(index: int, n_options: int) -> str:
    return GATE if index == n_options else f"sub{index}"


def option_choices(
    batch: Episodes, option: int, q: np.ndarray, how: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Alg. 3's gating samples ``(state where o was drawn, o, discounted return from there)``.

    ``first_episode`` **[reading]**: the one draw of the outer step, at the first episode's
    ``s_0``, with that episode's return (Alg. 3 line 3 draws once). ``every_episode``: every
    episode start of the outer step counts as a choice of ``o`` with its own return.
    """
    starts = np.concatenate([[0], np.cumsum(batch.lengths)[:-1]])
    if how == "first_episode":
        starts = starts[:1]
    return batch.obs[starts], np.full(len(starts), option, dtype=np.int64), q[starts]


def options_to_prune(mean_probs: np.ndarray, alive: np.ndarray, threshold: float) -> list[int]:
    """Alive options whose mean gating probability is below ``threshold``; if that is every alive
    option, the most probable one is kept (the last option is never removed)."""
    low = alive & (mean_probs < threshold)
    if low.sum() == alive.sum():
        low[np.flatnonzero(alive)[np.argmax(mean_probs[alive])]] = False
    return [int(o) for o in np.flatnonzero(low)]


@dataclass
class UpdateLog:
    """Counts every policy's updates, makes one ``/update`` record per update (and ``/event``
    records for pruning) and gathers the per-iteration fields: ``updated_policy``,
    ``update_counts`` and the last update's metrics. :meth:`take` hands both over."""

    n_options: int
    counts: list[int] = field(init=False)
    _names: list[str] = field(init=False, default_factory=list)
    _last: dict[str, Any] = field(init=False, default_factory=dict)
    _records: list[tuple[str, dict[str, Any]]] = field(init=False, default_factory=list)

    def __post_init__(self) -> None:
        self.counts = [0] * (self.n_options + 1)

    def add(
        self, iteration: int, env_steps: int, index: int, done: PolicyUpdate, samples: int
    ) -> None:
        self.counts[index] += 1
        name = policy_name(index, self.n_options)
        if name not in self._names:
            self._names.append(name)
        self._last = done.metrics()
        self._records.append(
            (
                UPDATE,
                {
                    "iteration": iteration,
                    "env_steps": env_steps,
                    "policy": name,
                    "policy_index": index,
                    "policy_updates": self.counts[index],
                    "samples": samples,
                    **self._last,
                },
            )
        )

    def pruned(self, iteration: int, env_steps: int, pruned: dict[int, float], alive: int) -> None:
        """One ``/event`` record per pruned option."""
        for option, prob in pruned.items():
            self._records.append(
                (
                    EVENT,
                    {
                        "iteration": iteration,
                        "env_steps": env_steps,
                        "event": "prune",
                        "option": option,
                        "mean_probability": prob,
                        "gating_updates": self.counts[-1],
                        "options_alive": alive,
                    },
                )
            )

    def records(self) -> list[tuple[str, dict[str, Any]]]:
        """The records made since the last call."""
        out, self._records = self._records, []
        return out

    def take(self, no_update: dict[str, Any]) -> dict[str, Any]:
        """This iteration's fields (``no_update`` when nothing was updated); then reset."""
        out = {
            "updated_policy": ",".join(self._names) or "none",
            "update_counts": list(self.counts),
            **no_update,
            **self._last,
        }
        self._names, self._last = [], {}
        return out


def prune(
    h: Hierarchy, states: np.ndarray, threshold: float, min_updates: int, gate_updates: int
) -> dict[int, float]:
    """Thesis ch. 5's pruning: after ``min_updates`` gating updates, mask out every option whose
    mean ``pi_phi(o|s)`` over ``states`` (the last gating batch) is below ``threshold``.

    Returns ``{pruned option: its mean probability}``; ``threshold <= 0`` turns pruning off.
    """
    if threshold <= 0 or gate_updates < min_updates or h.gating.n_alive == 1:
        return {}
    with torch.no_grad():
        probs = (
            h.gating.dist(h.phi, torch.as_tensor(states, dtype=torch.float64)).exp().mean(0).numpy()
        )
    pruned = options_to_prune(probs, h.gating.alive, threshold)
    if pruned:
        h.gating = h.gating.without(pruned)
    return {option: float(probs[option]) for option in pruned}


@dataclass
class SampleBuffer:
    """Alg. 4's memory buffer of one policy: ``(s, a, Q)`` samples (for the gating network
    ``a`` is the option) waiting until at least ``threshold`` of them have arrived."""

    threshold: int
    parts: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=list)
    size: int = 0

    def add(self, obs: np.ndarray, actions: np.ndarray, q: np.ndarray) -> None:
        if len(q):
            self.parts.append((obs, actions, q))
            self.size += len(q)

    @property
    def due(self) -> bool:
        return self.size >= self.threshold

    def take(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """All samples in arrival order; the buffer is emptied."""
        obs, actions, q = (np.concatenate(c) for c in zip(*self.parts, strict=True))
        self.parts, self.size = [], 0
        return obs, actions, q


def fill_buffers(
    buffers: list[SampleBuffer],
    obs: np.ndarray,
    actions: np.ndarray,
    options: np.ndarray,
    q: np.ndarray,
) -> list[int]:
    """Alg. 4 line 7 at an episode's end: each sample ``(s, a, Q_t)`` goes to the buffer of its
    option, each option choice ``(s, o, Q_t)`` to the gating buffer (the last one). Returns the
    policies whose buffers are now due, sub-policies first."""
    *subs, gate = buffers
    for k, buffer in enumerate(subs):
        mine = options == k
        buffer.add(obs[mine], actions[mine], q[mine])
    gate.add(obs, options, q)
    return [i for i, buffer in enumerate(buffers) if buffer.due]


def hier_metrics(h: Hierarchy, batch: Episodes, options: np.ndarray) -> dict[str, Any]:
    """``option_usage`` (fraction of the batch's steps per option), ``options_alive`` and
    ``gating_entropy`` (mean entropy of ``pi_phi(.|s)`` on the batch states, after the
    iteration's updates)."""
    usage = np.bincount(options, minlength=h.n_options) / max(len(options), 1)
    with torch.no_grad():
        dist = h.gating.dist(h.phi, torch.as_tensor(batch.obs, dtype=torch.float64))
        entropy = float(h.gating.entropy(dist).mean())
    return {
        "option_usage": [float(u) for u in usage],
        "options_alive": h.gating.n_alive,
        "gating_entropy": entropy,
    }


class StackedGradientMemory(GradientMemory):
    """Alg. 2's memory (eq. 3.7-3.9) that keeps its entries stacked as
    :meth:`GradientMemory.stacked` makes them, updated at each append (the new entry added, an
    evicted one dropped) rather than stacked anew for every weighting: the same values, dtype
    and layout, so every weighting has the same bits. Alg. 4 weighs each of its K + 1 memories
    at every update of its policy."""

    def __init__(self, capacity: int) -> None:
        super().__init__(capacity)
        self._stack: StackedMemory | None = None

    def append(
        self,
        theta: np.ndarray | Tensor,
        grad: np.ndarray | Tensor,
        obs: np.ndarray | Tensor,
        own: tuple[np.ndarray, ...] = (),
    ) -> None:
        drop = int(len(self) == self.capacity)
        super().append(theta, grad, obs, own)
        self._stack = grown(self._stack, self.entries[-1], drop)

    def stacked(self) -> StackedMemory:
        if self._stack is None:
            return super().stacked()  # empty: its error
        return self._stack


def grown(stack: StackedMemory | None, entry: MemoryEntry, drop: int) -> StackedMemory:
    """``stack`` without its first ``drop`` entries and with ``entry`` last: the stack of
    :meth:`GradientMemory.stacked` of those entries (states zero-padded to the longest)."""
    theta, grad = torch.from_numpy(entry.theta)[None], torch.from_numpy(entry.grad)[None]
    obs, n = torch.from_numpy(entry.obs), entry.obs.shape[0]
    if stack is None:
        return StackedMemory(theta.clone(), grad.clone(), obs[None].clone(), torch.tensor([n]))
    lengths = torch.cat([stack.lengths[drop:], torch.tensor([n])])
    kept = stack.obs[drop:]
    width = int(lengths.max())
    padded = torch.zeros((len(lengths), width, obs.shape[1]), dtype=obs.dtype)
    padded[:-1, : kept.shape[1]] = kept[:, :width]
    padded[-1, :n] = obs
    thetas = torch.cat([stack.thetas[drop:], theta])
    return StackedMemory(thetas, torch.cat([stack.grads[drop:], grad]), padded, lengths)
