"""TRPO steps of many linear-softmax policies at once, in closed form (thesis 2.2.2, Alg. 1,
eq. 2.11; WGPPI's eq. 3.7-3.9 for Alg. 2): the lean path a seed group takes.

A seed group's runs update together: their batches are padded to the longest, and one numpy
call does each piece of maths for every run (WGPPI's distances excepted: they are taken run by
run, on each memory's arrays as it keeps them). The Fisher-vector product is closed form, ``F v =
mean_s s~ (p * dz - p (p . dz))`` with ``s~ = [s, 1]`` and ``dz`` the logit change along ``v``,
the line search's candidates are evaluated together and each run accepts its own. What a run
computes depends on its own data only, whoever it is grouped with and however much padding it
gets: sums over states are added in order (prefix sums, so the padding after a run's last state
never enters; the Fisher products' outer means add state rows in order, padding zeroed), sums
over features, actions and parameters are cumsums too, and numpy's exp and log treat each
element alone. So a run logs the same bits alone as in a group.
"""

from __future__ import annotations

import math
import sys
import weakref
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from types import ModuleType

import numpy as np

from hrl_trpo.core import step
from hrl_trpo.core.softmax import kl, log_normaliser, log_softmax, plane_sum
from hrl_trpo.core.step import (
    RESIDUAL_TOL,
    StepResult,
    TrustRegion,
    conjugate_gradient,
    ordered_sum,
)
from hrl_trpo.core.wgppi import (
    GradientMemory,
    MemoryEntry,
    no_weighting,
    proximity,
    proximity_weights,
    weighted_gradient,
    weighting_metrics,
)

STATE_CHUNK = 512
"""States per block of :func:`_outer_mean`: its products are summed a block at a time, so
they stay in the cache rather than fill a (features, actions, runs, states) array."""

PHASES = (slice(0, 1), slice(1, 2), slice(2, None))
"""The line search's candidates evaluated together: the full step, the first backtrack, the
rest. Almost every accepted step is one of the first two (a second backtrack is rare in the
thesis's CartPole and Acrobot runs), and a run's values do not depend on which others are
evaluated with them."""

BLOCKED_FROM = 32
"""Rows of at least this many (feature, action, run) sums are added in blocks; shorter ones
(a run alone) by one cumsum per sum, which is faster for them. Both add in the same order."""


def _prefix_mean(x: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Mean over the last axis (states) of its first ``lengths`` entries (``lengths`` shaped
    like ``x.shape[:-1]`` or broadcastable to it), added in order: padding never enters. When
    every row has one length (a run alone), its sums are picked by one index, the same entries
    ``take_along_axis`` picks at several times its cost."""
    lengths = np.broadcast_to(lengths, x.shape[:-1])
    sums = np.cumsum(x, axis=-1)
    if lengths.size and (lengths == lengths.flat[0]).all():
        return sums[..., lengths.flat[0] - 1] / lengths
    last = np.take_along_axis(sums, (lengths - 1)[..., None], axis=-1)
    return last[..., 0] / lengths


def _logits(weights: np.ndarray, feats: np.ndarray) -> np.ndarray:
    """Logit planes ``(A, ...)`` of features ``(D+1, ...)`` under weights ``(..., D+1, A)``,
    whose leading axes broadcast against each feature plane; the products are added feature
    by feature in order, the last feature being the bias's constant 1 (in place: the planes
    can be large, and fresh temporaries cost page faults)."""
    dims, actions = weights.shape[-2:]
    shape = np.broadcast_shapes(feats.shape[1:], weights.shape[:-2])
    z = np.empty((actions, *shape))
    term = np.empty(shape)
    for a in range(actions):
        np.multiply(feats[0], weights[..., 0, a], out=z[a])
        for d in range(1, dims):
            np.multiply(feats[d], weights[..., d, a], out=term)
            z[a] += term
    return z


@dataclass(frozen=True)
class SoftmaxBatches:
    """Several runs' samples, padded to the longest batch, with ``pi_old`` frozen: feature
    planes ``[s, 1]`` (D+1, R, N), actions (R, N), advantages (R, N), true sizes (R,),
    ``pi_old``'s log-probability planes (A, R, N), its probabilities, and the log-probabilities
    of the actions taken (R, N)."""

    feats: np.ndarray
    actions: np.ndarray
    advantages: np.ndarray
    lengths: np.ndarray
    dist_old: np.ndarray
    prob_old: np.ndarray
    logp_old: np.ndarray

    @classmethod
    def of(
        cls,
        thetas: np.ndarray,
        obs: Sequence[np.ndarray],
        actions: Sequence[np.ndarray],
        advantages: Sequence[np.ndarray],
    ) -> SoftmaxBatches:
        """The batches of runs with parameters ``thetas`` (R, P), ``pi_old`` = those policies."""
        lengths = np.array([len(o) for o in obs])
        runs, n, dim = len(obs), int(lengths.max()), obs[0].shape[1]
        feats = np.zeros((dim + 1, runs, n))
        feats[dim] = 1.0
        acts = np.zeros((runs, n), dtype=np.int64)
        adv = np.zeros((runs, n))
        for r, length in enumerate(lengths):
            feats[:dim, r, :length] = obs[r].T
            acts[r, :length] = actions[r]
            adv[r, :length] = advantages[r]
        kernels, every = _compiled(), np.arange(runs)
        if kernels is not None:
            dist = _log_probs(kernels, weights(thetas, dim), every, feats, every, n)
        else:
            dist = log_softmax(_logits(weights(thetas, dim)[:, None], feats))
        logp = np.take_along_axis(dist, acts[None], axis=0)[0]
        return cls(feats, acts, adv, lengths, dist, np.exp(dist), logp)

    @property
    def obs_dim(self) -> int:
        return self.feats.shape[0] - 1

    @cached_property
    def feats_by_state(self) -> np.ndarray:
        """The feature planes with states leading, (N, D+1, R), and zero past each run's last
        state (its bias too), for :func:`_outer_mean`."""
        valid = np.arange(self.feats.shape[-1])[:, None] < self.lengths  # (N, R)
        return np.where(valid[:, None], np.moveaxis(self.feats, -1, 0), 0.0)


def weights(thetas: np.ndarray, obs_dim: int) -> np.ndarray:
    """Flat parameters ``(..., P)`` as ``W~ (..., D+1, A)``: the weight rows, then the biases
    (:class:`hrl_trpo.core.policies.LinearSoftmax`'s layout)."""
    return thetas.reshape((*thetas.shape[:-1], obs_dim + 1, -1))


def _outer_mean(b: SoftmaxBatches, dz: np.ndarray) -> np.ndarray:
    """``mean_s s~ dz(s)^T`` per run for logit-space planes ``dz (A, R, N)``: (R, P).

    The products are added state by state in order, as :func:`_prefix_mean` adds them (and
    does, below :data:`BLOCKED_FROM`): numpy reduces a leading axis row after row, and each
    block's reduction starts from the sum so far (row 0 of the block). Past a run's last state
    its features are zero, so the padding adds zeros, which leave each sum as it is (up to the
    sign of a sum that is exactly 0)."""
    dims, runs = b.feats.shape[:2]
    if dims * len(dz) * runs < BLOCKED_FROM:
        means = _prefix_mean(b.feats[:, None] * dz[None], b.lengths)  # (D+1, A, R)
        return np.moveaxis(means, -1, 0).reshape(runs, -1)
    feats, by_state = b.feats_by_state, np.moveaxis(dz, -1, 0)  # (N, D+1, R), (N, A, R)
    n = len(feats)
    block = np.empty((min(n, STATE_CHUNK) + 1, dims, len(dz), runs))
    total = None
    for start in range(0, n, STATE_CHUNK):
        stop = min(start + STATE_CHUNK, n)
        rows = block[1 : stop - start + 1]
        np.multiply(feats[start:stop, :, None], by_state[start:stop, None], out=rows)
        if total is None:
            total = np.add.reduce(rows, axis=0)
        else:
            block[0] = total
            total = np.add.reduce(block[: stop - start + 1], axis=0)
    assert total is not None  # every batch has a state
    return np.moveaxis(total / b.lengths, -1, 0).reshape(runs, -1)


def raw_gradients(b: SoftmaxBatches) -> np.ndarray:
    """``g = mean[grad log pi(a|s) A]`` at ``pi_old`` per run (eq. 3.1), (R, P): the logit
    gradient of ``log pi(a|s)`` is ``onehot(a) - p``."""
    onehot = np.arange(len(b.prob_old))[:, None, None] == b.actions[None]
    return _outer_mean(b, (onehot - b.prob_old) * b.advantages)


def fisher_vector_products(b: SoftmaxBatches, v: np.ndarray, damping: float) -> np.ndarray:
    """``(F + damping I) v`` per run, ``F`` the Hessian of the mean KL at ``pi_old`` in closed
    form: ``mean_s s~ (p * dz - p (p . dz))``, ``dz = s~ V`` (v (R, P))."""
    p = b.prob_old
    pdz = p * _logits(weights(v, b.obs_dim)[:, None], b.feats)
    return _outer_mean(b, pdz - p * plane_sum(pdz)) + damping * v


def conjugate_gradients(b: SoftmaxBatches, g: np.ndarray, iters: int, damping: float) -> np.ndarray:
    """``(F + damping I)^-1 g`` per run by :func:`hrl_trpo.core.step.conjugate_gradient`."""
    maths = ClosedFormMaths(b, np.zeros_like(g))
    return conjugate_gradient(lambda v, rows: maths.fvp(v, damping, rows), maths.dot, g, iters)


def _compiled() -> ModuleType | None:
    """:mod:`hrl_trpo.core.softmax_kernels` where numba is loaded already (by the array backends),
    else ``None``: a run of one gymnasium env keeps to numpy rather than pay numba's import."""
    if "numba" not in sys.modules:
        return None
    from hrl_trpo.core import softmax_kernels

    return softmax_kernels


class ClosedFormMaths:
    """The closed-form backend of :func:`hrl_trpo.core.step.trpo_steps` for linear-softmax runs:
    every run's maths in one numpy call, its sums added in order. The line search evaluates the
    full step first, then the first backtrack of the runs that fail it, then the other
    backtracks of the runs that fail that too (:data:`PHASES`). The Fisher products, the
    conjugate gradient, the logits and the KL means are compiled
    (:mod:`hrl_trpo.core.softmax_kernels`, the same operations in the same order) where numba is
    loaded."""

    phases = PHASES

    def __init__(self, b: SoftmaxBatches, thetas: np.ndarray) -> None:
        self.b, self.thetas = b, thetas
        dims, runs = b.feats.shape[:2]
        self._padded = dims * b.prob_old.shape[0] * runs >= BLOCKED_FROM  # as _outer_mean sums

    def dot(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return ordered_sum(a * b)

    def norm(self, g: np.ndarray) -> np.ndarray:
        return np.sqrt(ordered_sum(g * g))

    def fvp(self, v: np.ndarray, damping: float, rows: np.ndarray) -> np.ndarray:
        compiled, b = _compiled(), self.b
        if compiled is None:
            return fisher_vector_products(b, v, damping)  # every run: one call
        v = np.ascontiguousarray(v, dtype=np.float64)
        return compiled.fisher_vector_products(
            b.feats, b.prob_old, b.lengths, v, float(damping), self._padded
        )

    def solve(
        self, g: np.ndarray, iters: int, damping: float, active: np.ndarray
    ) -> np.ndarray | None:
        """:func:`hrl_trpo.core.step.conjugate_gradient` with :meth:`fvp` in one compiled call,
        or ``None`` where numba is not loaded (the caller then runs it)."""
        compiled, b = _compiled(), self.b
        if compiled is None:
            return None
        g = np.ascontiguousarray(g, dtype=np.float64)
        return compiled.conjugate_gradients(b.feats, b.prob_old, b.lengths, g, int(iters),
                                            float(damping), np.asarray(active, dtype=np.bool_),
                                            RESIDUAL_TOL, self._padded)  # fmt: skip

    def surrogate_before(self) -> np.ndarray:
        return _prefix_mean(self.b.advantages, self.b.lengths)  # the ratio is exactly 1 at pi_old

    def gradients(self) -> np.ndarray:
        return raw_gradients(self.b)

    def evaluate(self, rows: np.ndarray, candidates: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return _surrogate_and_kl(self.b, rows, candidates)

    def theta(self, run: int) -> np.ndarray:
        return self.thetas[run].copy()


def trpo_steps(
    thetas: np.ndarray, b: SoftmaxBatches, tr: TrustRegion, grads: np.ndarray | None = None
) -> list[StepResult]:
    """:func:`hrl_trpo.core.step.trpo_steps` of every run at once, in closed form."""
    return step.trpo_steps(ClosedFormMaths(b, thetas), thetas, tr, grads)


def _surrogate_and_kl(
    b: SoftmaxBatches, rows: np.ndarray, candidates: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The surrogate and mean KL of candidate parameters ``(len(rows), K, P)`` of the runs
    ``rows``, on those runs' batches: each ``(len(rows), K)``."""
    kernels = _compiled()
    if kernels is not None:
        return _compiled_surrogate_and_kl(kernels, b, rows, candidates)
    dist = log_softmax(
        _logits(weights(candidates, b.obs_dim)[..., None, :, :], b.feats[:, rows, None])
    )
    actions, old = b.actions[rows], b.dist_old[:, rows, None]
    logp = np.take_along_axis(dist, actions[None, :, None], axis=0)[0]  # (rows, K, N)
    gain = np.exp(logp - b.logp_old[rows, None]) * b.advantages[rows, None]
    lengths = b.lengths[rows, None]
    divergence = kl(old, dist, b.prob_old[:, rows, None])
    return _prefix_mean(gain, lengths), _prefix_mean(divergence, lengths)


def _compiled_surrogate_and_kl(
    kernels: ModuleType, b: SoftmaxBatches, rows: np.ndarray, candidates: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_surrogate_and_kl` with its logits and KL means compiled, candidate by candidate
    (row ``g`` is candidate ``g % K`` of run ``rows[g // K]``), on each run's states only."""
    shape = candidates.shape[:2]
    fi = np.repeat(rows, shape[1])
    lengths = b.lengths[fi]
    width = int(lengths.max())
    w = weights(candidates, b.obs_dim).reshape(len(fi), b.obs_dim + 1, -1)
    dist = _log_probs(kernels, w, np.arange(len(fi)), b.feats, fi, width)
    logp = np.take_along_axis(dist, b.actions[None, fi, :width], axis=0)[0]
    gain = np.exp(logp - b.logp_old[fi, :width]) * b.advantages[fi, :width]
    divergence = kernels.kl_means(b.dist_old, b.prob_old, fi, dist, lengths)
    return _prefix_mean(gain, lengths).reshape(shape), divergence.reshape(shape)


def entropies(b: SoftmaxBatches) -> np.ndarray:
    """Mean entropy of ``pi_old`` on each run's states, (R,)."""
    return _prefix_mean(-plane_sum(b.prob_old * b.dist_old), b.lengths)


def wgppi_gradients(
    thetas: np.ndarray,
    b: SoftmaxBatches,
    grads: np.ndarray,
    memories: Sequence[GradientMemory],
    beta: float,
) -> tuple[np.ndarray, list[dict[str, float | int]], list[np.ndarray]]:
    """Alg. 2 lines 3-7 for every run: store each batch with its raw gradient, then ``g_WGPPI =
    sum_j w_j g_j``, ``w = softmax(-beta d(n, j))`` with ``d`` the symmetric KL of eq. 3.8 over
    both batches' states in closed form (the weighting of :mod:`hrl_trpo.core.wgppi`). Returns
    the gradients, each run's statistics and its weights over its memory, oldest first.

    A non-finite raw gradient is never stored: that run's result is its raw gradient (so its
    step is rejected) with NaN statistics and weights. Memories may therefore hold different
    numbers of entries; the shorter ones are padded on the oldest side with entries of weight 0."""
    stored = np.isfinite(grads).all(axis=1)
    for r in np.flatnonzero(stored):
        n, dim = b.lengths[r], b.obs_dim
        dist = b.dist_old[:, r, :n]
        own = (dist, np.exp(dist))  # pi_j on its own states, fixed once stored
        memories[r].append(thetas[r].copy(), grads[r], b.feats[:dim, r, :n].T.copy(), own)
    unweighted = [np.full(max(len(m), 1), math.nan) for m in memories]
    if not stored.any():
        return grads, [no_weighting(len(m)) for m in memories], unweighted
    with np.errstate(all="ignore"):
        grad, w, d, first = _wgppi_gradients(thetas, b, memories, beta)
    stats, ws = [], []
    for r, m in enumerate(memories):
        if stored[r]:
            stats.append(weighting_metrics(w[r, first[r] :], d[r, first[r] :]))
            ws.append(w[r, first[r] :])
        else:
            grad[r] = grads[r]
            stats.append(no_weighting(len(m)))
            ws.append(unweighted[r])
    return grad, stats, ws


def _wgppi_gradients(
    thetas: np.ndarray, b: SoftmaxBatches, memories: Sequence[GradientMemory], beta: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[int]]:
    """The weighted gradients (R, P), weights and distances (R, M) of every run's memory
    padded to the longest at its oldest side, and the slot of each run's oldest entry.

    The distances are computed run by run on each ring's arrays as they lie, in slot order,
    then put oldest first: each is a run's own sums, so a group changes none of them, and
    gathering every run's memory into one padded array would copy more than the maths reads."""
    rings = [_ring(m) for m in memories]
    runs, size = len(rings), max(r.count for r in rings)
    first = [size - r.count for r in rings]
    valid = np.arange(size) >= np.array(first)[:, None]  # (R, M)
    half = np.zeros((runs, size))  # the mean of eq. 3.8's two KL terms
    same = np.zeros((runs, size), dtype=bool)
    mem_grads = np.zeros((runs, size, thetas.shape[1]))
    for r, ring in enumerate(rings):
        if ring.count:
            order = ring.order()
            half[r, first[r] :] = _symmetric_kl(thetas[r], b, r, ring)[order]
            same[r, first[r] :] = (ring.thetas[order] == thetas[r]).all(-1)
            mem_grads[r, first[r] :] = ring.grads[order]
    d = proximity(half, same)
    w = proximity_weights(d, beta, valid)
    return weighted_gradient(w, mem_grads), w, np.where(valid, d, 0.0), first


def _symmetric_kl(theta: np.ndarray, b: SoftmaxBatches, r: int, ring: _Ring) -> np.ndarray:
    """Eq. 3.8's ``d(n, j)`` between run ``r``'s ``pi_n`` (``theta``, batch ``b``) and each
    entry ``j`` of its ring, in slot order: the mean of KL(pi_n || pi_j) over n's states and
    KL(pi_j || pi_n) over j's."""
    count, dim, n = ring.count, b.obs_dim, b.lengths[r]
    slots, lengths = np.arange(count), ring.lengths[:count]
    kernels = _compiled()
    if kernels is not None:  # the same sums, compiled
        on_n = (np.full(count, r), np.full(count, n))
        mem = weights(ring.thetas[:count], dim)
        term_n = _kl_means(kernels, mem, slots, b.feats, (b.dist_old, b.prob_old), on_n)
        mine, own = weights(theta, dim)[None], (ring.own, ring.own_prob)
        term_j = _kl_means(kernels, mine, np.zeros_like(slots), ring.feats, own, (slots, lengths))
        return 0.5 * (term_n + term_j)
    feats_n, dist_n, prob_n = (a[:, r, None, :n] for a in (b.feats, b.dist_old, b.prob_old))
    j_on_n = log_softmax(_logits(weights(ring.thetas[:count], dim)[:, None], feats_n))
    term_n = _prefix_mean(kl(dist_n, j_on_n, prob_n), n)
    width = int(lengths.max())
    feats_j, dist_j, prob_j = (a[:, :count, :width] for a in (ring.feats, ring.own, ring.own_prob))
    n_on_j = log_softmax(_logits(weights(theta, dim), feats_j))
    term_j = _prefix_mean(kl(dist_j, n_on_j, prob_j), lengths)
    return 0.5 * (term_n + term_j)


def _kl_means(
    kernels: ModuleType,
    w: np.ndarray,
    wi: np.ndarray,
    feats: np.ndarray,
    policy: tuple[np.ndarray, np.ndarray],
    rows: tuple[np.ndarray, np.ndarray],
) -> np.ndarray:
    """Per row ``g``, the mean KL from a policy (its log-probability and probability planes) to
    the policy of weights ``w[wi[g]]``, over the first ``rows[1][g]`` of the states
    ``feats[:, rows[0][g]]``: the numpy code's ``_prefix_mean(kl(dist, log_softmax(_logits(w,
    feats)), prob))``, compiled."""
    (dist, prob), (fi, lengths) = policy, rows
    q = _log_probs(kernels, w, wi, feats, fi, int(lengths.max()))
    return kernels.kl_means(dist, prob, fi, q, lengths)


def _log_probs(
    kernels: ModuleType, w: np.ndarray, wi: np.ndarray, feats: np.ndarray, fi: np.ndarray,
    width: int,
) -> np.ndarray:  # fmt: skip
    """``log_softmax(_logits(...))`` of weights ``w[wi[g]]`` on the states ``feats[:, fi[g],
    :width]``, (A, G, width): the logits and their shift compiled, the normaliser numpy's."""
    z = kernels.shifted_logits(w, wi, feats, fi, width)
    z -= log_normaliser(z)
    return z


class _Ring:
    """One memory's entries as the arrays :func:`_wgppi_gradients` reads, kept from one
    weighting to the next: each entry written once, into slot ``appends mod capacity``, its
    states zero-padded to the ring's width. The values are the entries' own, so a weighting
    reads the same numbers as from the entries themselves."""

    def __init__(self, capacity: int) -> None:
        self.capacity, self.width, self.appends = capacity, 0, 0
        self.last: MemoryEntry | None = None

    def _allocate(self, e: MemoryEntry) -> None:
        cap, dims, actions, params = self.capacity, e.obs.shape[1] + 1, len(e.own[0]), len(e.theta)
        self.feats = np.zeros((dims, cap, 0))
        self.own, self.own_prob = np.zeros((actions, cap, 0)), np.zeros((actions, cap, 0))
        self.thetas, self.grads = np.zeros((cap, params)), np.zeros((cap, params))
        self.lengths, self.width = np.zeros(cap, dtype=np.int64), 0

    @property
    def count(self) -> int:
        """The entries held: every one appended, up to the capacity."""
        return min(self.appends, self.capacity)

    def order(self) -> np.ndarray:
        """The slots of the entries, oldest first."""
        return (self.appends - self.count + np.arange(self.count)) % self.capacity

    def sync(self, entries: tuple[MemoryEntry, ...]) -> None:
        """Write the entries appended since the last sync (all of them if it is not found)."""
        seen = next((i for i in range(len(entries) - 1, -1, -1) if entries[i] is self.last), -1)
        if seen < 0:
            self.appends = 0
        for entry in entries[seen + 1 :]:
            self._write(entry)
        self.last = entries[-1] if entries else None

    def _write(self, e: MemoryEntry) -> None:
        if not self.appends:
            self._allocate(e)
        k, slot = len(e.obs), self.appends % self.capacity
        if k > self.width:
            self._widen(k)
        self.feats[:-1, slot, :k], self.feats[-1, slot, :k] = e.obs.T, 1.0
        self.own[:, slot, :k], self.own_prob[:, slot, :k] = e.own
        for planes in (self.feats, self.own, self.own_prob):
            planes[:, slot, k:] = 0.0
        self.thetas[slot], self.grads[slot], self.lengths[slot] = e.theta, e.grad, k
        self.appends += 1

    def _widen(self, k: int) -> None:
        width = max(k, 2 * self.width)
        for name in ("feats", "own", "own_prob"):
            old = getattr(self, name)
            wide = np.zeros((*old.shape[:2], width))
            wide[..., : self.width] = old
            setattr(self, name, wide)
        self.width = width


_RINGS: weakref.WeakKeyDictionary[GradientMemory, _Ring] = weakref.WeakKeyDictionary()
"""Each memory's ring, alive as long as the memory is."""


def _ring(memory: GradientMemory) -> _Ring:
    """``memory``'s ring, synced with its entries."""
    entries = memory.entries
    ring = _RINGS.get(memory)
    if ring is None:
        ring = _RINGS[memory] = _Ring(memory.capacity)
    ring.sync(entries)
    return ring
