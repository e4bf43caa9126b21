"""Policies as pure functions of one flat parameter vector.

A policy maps ``(theta, obs)`` to a tensor of distribution parameters (``dist``): normalised
log-probabilities for the linear softmax (thesis 3.2), ``[mean, log_std]`` for the diagonal
Gaussian (thesis 2.2.2). Log-probabilities, KL and entropy are functions of those tensors, so
the trust-region step never needs to know which policy it optimises. All of it runs in float64:
the models are tiny and CG is then well-behaved.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from types import ModuleType
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

from hrl_trpo.core.spaces import policy_kind
from hrl_trpo.lazy import SeededGenerator, as_array, generator_of, lazy_torch

if TYPE_CHECKING:
    from torch import Tensor

torch = lazy_torch()

Actor = Callable[[np.ndarray], np.ndarray]
"""``obs -> action`` for one state (a hierarchical policy's sub-policies, Alg. 3 and 4)."""

BatchActor = Callable[[np.ndarray], np.ndarray]
"""``obs (n, obs_dim) -> actions (n, ...)``: one row per sub-env, stepped together."""


def weighted_sum(x: np.ndarray, w: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """``x @ w`` for ``x (n, d)`` and ``w (d, m)``, or each row with its own ``w (n, d, m)``;
    each row on its own, its products added feature by feature in order (into ``out`` if
    given, an ``(n, m)`` array).

    BLAS's result for a row depends on how many rows come with it (its kernels block rows);
    numpy's own einsum loop (no BLAS) does not, so a state's action is the same whether it is
    sampled alone or with other sub-envs and seeds (tests/test_policies.py checks it).
    """
    return np.einsum("nd,dm->nm" if w.ndim == 2 else "nd,ndm->nm", x, w, out=out)


def gumbel_max(obs: np.ndarray, w: np.ndarray, b: np.ndarray, noise: np.ndarray) -> np.ndarray:
    """Each state's linear-softmax action: ``argmax(s w + b + g)`` with its standard Gumbel noise
    row ``g`` (``noise (n, A)``) is an exact draw of ``softmax(s w + b)``. The weights and biases
    are shared, ``(d, A)`` and ``(A,)``, or each row's own, ``(n, d, A)`` and ``(n, A)``. A tie
    goes to the first maximum and a NaN logit wins, as numpy's argmax has it. Every actor's
    draw is this one; the compiled play loop's (``kernels._gumbel_action``) is held to it."""
    return np.argmax(weighted_sum(obs, w) + b + noise, axis=1)


@dataclass(frozen=True)
class OneByOne:
    """The single-state actor of a batch actor (same numbers: a batch of one)."""

    batch: BatchActor

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.batch(np.asarray(obs)[None])[0]


@dataclass(frozen=True)
class SingleEnv:
    """A one-state actor as a batch actor over exactly one sub-env (``env.num_envs=1``)."""

    actor: Actor

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        if len(obs) != 1:
            raise ValueError(f"this actor steps one sub-env at a time, got {len(obs)} states")
        return np.asarray(self.actor(obs[0]))[None]


class LinearSoftmax:
    """``pi(.|s) = softmax(theta^T s + b)`` over ``n_actions`` (thesis 3.2): zero init
    **[reading]**, or ``N(0, init_scale^2)`` parameters with ``init_scale > 0``."""

    discrete = True
    closed_form = True
    """Steps in closed form (:mod:`hrl_trpo.core.softmax_trpo`) rather than by autograd."""
    stacks = True
    """:meth:`dist` takes several policies' parameters stacked, ``(M, P)``, as they are."""

    def __init__(self, obs_dim: int, n_actions: int, init_scale: float = 0.0) -> None:
        self.obs_dim, self.n_actions = obs_dim, n_actions
        self.num_params = obs_dim * n_actions + n_actions
        self.init_scale = init_scale

    def init_params(self, generator: torch.Generator | SeededGenerator) -> np.ndarray:
        """A numpy array, as its closed-form steps take it (so a run of it needs no torch):
        zeros (no draw from ``generator``), or a draw of ``N(0, init_scale^2)`` from it. Its torch
        methods take the array, or a tensor, as their ``theta``."""
        if self.init_scale == 0:
            return np.zeros(self.num_params)
        noise = torch.randn(self.num_params, generator=generator_of(generator), dtype=torch.float64)
        return (self.init_scale * noise).numpy()

    def _unflatten(self, theta: Any) -> tuple[Any, Any]:
        """Weights ``(..., obs_dim, n_actions)`` and biases ``(..., n_actions)`` of ``theta
        (..., P)``, a tensor or a numpy array alike (views where the layout allows)."""
        k = self.obs_dim * self.n_actions
        w = theta[..., :k].reshape(*theta.shape[:-1], self.obs_dim, self.n_actions)
        return w, theta[..., k:]

    def logits(self, theta: Tensor | np.ndarray, obs: Tensor) -> Tensor:
        """``obs @ w + b``; stacked ``theta (M, P)`` give policy ``m`` on batch ``m`` of ``obs
        (M, N, obs_dim)``, or every policy on one batch ``obs (N, obs_dim)``: ``(M, N, A)``."""
        theta = torch.as_tensor(theta)
        w, b = self._unflatten(theta)
        return obs @ w + (b.unsqueeze(-2) if theta.dim() > 1 else b)

    def dist(self, theta: Tensor, obs: Tensor) -> Tensor:
        """Normalised log-probabilities, shape ``(N, n_actions)`` (stacked: see :meth:`logits`)."""
        return torch.log_softmax(self.logits(theta, obs), dim=-1)

    def log_prob(self, dist: Tensor, actions: Tensor) -> Tensor:
        return dist.gather(-1, actions.long().unsqueeze(-1)).squeeze(-1)

    def kl(self, p: Tensor, q: Tensor) -> Tensor:
        """Per-state ``KL(p || q)`` of two categorical ``dist`` tensors."""
        return (p.exp() * (p - q)).sum(-1)

    def entropy(self, dist: Tensor) -> Tensor:
        return -(dist.exp() * dist).sum(-1)

    def batch_actor(
        self, theta: Tensor | np.ndarray, rng: np.random.Generator, block: int = 1024
    ) -> BatchActor:
        """A fast numpy sampler ``obs (n, d) -> actions (n,)`` for rollouts at fixed ``theta``.

        Gumbel-max: ``argmax(logits + G)`` with ``G`` standard Gumbel is an exact softmax sample.
        ``G`` is drawn in blocks of ``block`` rows and used row by row, one per state, so the
        actions do not depend on how the states are split into calls.
        """
        w, b = (part.copy() for part in self._unflatten(as_array(theta)))
        return GumbelActor(w, b, rng, block)

    def actor(self, theta: Tensor, rng: np.random.Generator, block: int = 1024) -> Actor:
        """:meth:`batch_actor` for one state at a time."""
        return OneByOne(self.batch_actor(theta, rng, block))


class GumbelActor:
    """Gumbel-max sampling of a linear softmax with weights ``w (d, A)`` and biases ``b (A,)``:
    ``argmax(s w + b + G)``, the noise rows ``G`` drawn from ``rng`` ``block`` at a time and used
    one per state, in order."""

    def __init__(self, w: np.ndarray, b: np.ndarray, rng: np.random.Generator, block: int) -> None:
        self.w, self.b, self.rng, self.block = w, b, rng, block
        self.noise = np.empty((0, w.shape[1]))
        self.used = 0

    def take(self, n: int) -> np.ndarray:
        """The next ``n`` noise rows."""
        while len(self.noise) - self.used < n:
            fresh = self.rng.gumbel(size=(self.block, self.w.shape[1]))
            self.noise, self.used = np.concatenate([self.noise[self.used :], fresh]), 0
        self.used += n
        return self.noise[self.used - n : self.used]

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return gumbel_max(obs, self.w, self.b, self.take(len(obs)))


class StackedGumbelActors:
    """Several runs' fresh :class:`GumbelActor` as one call: row ``j`` plays run ``runs[j]``'s
    policy with that run's next noise row, drawn from its generator block by block exactly as
    its own actor would, so each run gets the actions its own actor gives (:func:`gumbel_max`
    computes each row on its own)."""

    def __init__(self, actors: Sequence[GumbelActor]) -> None:
        self.rngs = [a.rng for a in actors]
        self.block = actors[0].block
        self.w = np.stack([a.w for a in actors])
        self.b = np.stack([a.b for a in actors])
        self.noise = np.zeros((len(actors), self.block, self.w.shape[2]))
        self.left = np.zeros(len(actors), dtype=np.int64)  # rows not yet used, at the end
        self._runs: np.ndarray | None = None  # the last call's runs, and what follows from them
        self._weights: tuple[np.ndarray, np.ndarray] | None = None

    @classmethod
    def of(cls, actors: Sequence[object]) -> StackedGumbelActors | None:
        """The stack of ``actors`` if they are all unused :class:`GumbelActor` of one shape."""
        gumbel = [a for a in actors if isinstance(a, GumbelActor) and a.used == len(a.noise) == 0]
        if not actors or len(gumbel) < len(actors):
            return None
        same = len({(a.w.shape, a.block) for a in gumbel}) == 1
        return cls(gumbel) if same else None

    def __call__(self, obs: np.ndarray, runs: np.ndarray, bounds: np.ndarray) -> np.ndarray:
        """Actions for ``obs``, whose rows belong to ``runs`` (sorted; run ``m``'s rows are
        ``bounds[m]:bounds[m + 1]``). What follows from ``runs`` is kept while the same array
        comes again: a caller never changes ``runs`` or ``bounds`` in place."""
        self._bind(runs, bounds)
        if self._weights is None:  # the compiled loop reads w and b by run: only calls gather
            self._weights = self.w[runs], self.b[runs]
        counts = self._counts
        short = counts > self.left  # these runs draw a fresh block first
        row = self.block - self.left[runs] + self._offset
        noise = self.noise[runs, np.minimum(row, self.block - 1)]
        self.left -= np.where(short, 0, counts)
        for m in np.flatnonzero(short) if short.any() else ():  # a block lasts many steps
            noise[bounds[m] : bounds[m + 1]] = self._refill(m, int(counts[m]))
        return gumbel_max(obs, *self._weights, noise)

    def _bind(self, runs: np.ndarray, bounds: np.ndarray) -> None:
        """What follows from ``runs`` and ``bounds``, kept while the same ``runs`` array comes
        again: rows per run and per row, each row's place among its run's (the rows' weights
        are gathered when first needed)."""
        if runs is not self._runs:  # the sampler passes the same array while no env changes
            self._runs, self._counts = runs, np.diff(bounds)
            self._row_counts = self._counts[runs]
            self._offset = np.arange(len(runs)) - bounds[runs]
            self._weights = None

    def steps_left(self, runs: np.ndarray, bounds: np.ndarray) -> int:
        """How many steps of rows ``runs`` (as in :meth:`__call__`) every run's current noise
        block still covers: the steps a compiled loop may take from :meth:`rows`."""
        self._bind(runs, bounds)
        return int((self.left[runs] // self._row_counts).min())

    def rows(self, runs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The noise row of each row of ``runs`` at the next step (in ``noise[runs[j]]``), and
        how far it moves a step: what :meth:`__call__` would take, for a compiled loop that
        takes them itself (bound by :meth:`steps_left`, then :meth:`advance`)."""
        return self.block - self.left[runs] + self._offset, self._row_counts

    def advance(self, steps: int) -> None:
        """Mark the noise rows of ``steps`` steps of the bound rows used."""
        self.left -= steps * self._counts

    def _refill(self, m: int, n: int) -> np.ndarray:
        """Run ``m``'s next ``n`` rows when its block has fewer left: the rest of the block, then
        fresh blocks (:meth:`GumbelActor.take`); the last fresh block becomes its block."""
        rows = [self.noise[m, self.block - self.left[m] :]]
        have = int(self.left[m])
        while have < n:
            rows.append(self.rngs[m].gumbel(size=(self.block, self.w.shape[2])))
            have += self.block
        taken = np.concatenate(rows)[:n]  # before the block is overwritten: rows[0] is a view
        self.noise[m], self.left[m] = rows[-1], have - n
        return taken


class GaussianMLP:
    """Diagonal Gaussian: mean from one tanh hidden layer, state-free log-std (Fig. 2.3)."""

    discrete = False
    closed_form = False
    stacks = False
    """:meth:`dist` takes one parameter vector: several are mapped with ``torch.func.vmap``."""

    def __init__(
        self, obs_dim: int, act_dim: int, hidden_units: int = 10, init_log_std: float = 0.0
    ) -> None:
        self.obs_dim, self.act_dim, self.hidden = obs_dim, act_dim, hidden_units
        self.init_log_std = init_log_std
        self._shapes = [
            (obs_dim, hidden_units),
            (hidden_units,),
            (hidden_units, act_dim),
            (act_dim,),
            (act_dim,),
        ]
        self._sizes = [math.prod(s) for s in self._shapes]
        self.num_params = sum(self._sizes)

    def init_params(self, generator: torch.Generator | SeededGenerator) -> Tensor:
        """Glorot-uniform weights and zero biases (rllab's init), log-std = ``init_log_std``."""
        parts = []
        for shape in self._shapes:
            if len(shape) == 2:
                bound = math.sqrt(6.0 / (shape[0] + shape[1]))
                w = torch.rand(shape, generator=generator_of(generator), dtype=torch.float64)
                w = w * 2 * bound - bound
                parts.append(w.flatten())
            else:
                parts.append(torch.zeros(shape, dtype=torch.float64))
        parts[-1] = torch.full((self.act_dim,), self.init_log_std, dtype=torch.float64)
        return torch.cat(parts)

    def _unflatten(self, theta: Tensor) -> list[Tensor]:
        return [p.view(s) for p, s in zip(theta.split(self._sizes), self._shapes, strict=True)]

    def dist(self, theta: Tensor, obs: Tensor) -> Tensor:
        """``[mean, log_std]`` per state, shape ``(N, 2 * act_dim)``."""
        w1, b1, w2, b2, log_std = self._unflatten(theta)
        mean = torch.tanh(obs @ w1 + b1) @ w2 + b2
        return torch.cat([mean, log_std.expand_as(mean)], dim=-1)

    def split(self, dist: Tensor) -> tuple[Tensor, Tensor]:
        return dist[..., : self.act_dim], dist[..., self.act_dim :]

    def log_prob(self, dist: Tensor, actions: Tensor) -> Tensor:
        mean, log_std = self.split(dist)
        z = (actions - mean) * torch.exp(-log_std)
        return -0.5 * (z**2).sum(-1) - log_std.sum(-1) - 0.5 * self.act_dim * math.log(2 * math.pi)

    def kl(self, p: Tensor, q: Tensor) -> Tensor:
        """Analytic per-state ``KL(p || q)`` of two diagonal Gaussians."""
        mp, lp = self.split(p)
        mq, lq = self.split(q)
        var_p, var_q = torch.exp(2 * lp), torch.exp(2 * lq)
        return (lq - lp + (var_p + (mp - mq) ** 2) / (2 * var_q) - 0.5).sum(-1)

    def entropy(self, dist: Tensor) -> Tensor:
        _, log_std = self.split(dist)
        return (log_std + 0.5 * math.log(2 * math.pi * math.e)).sum(-1)

    def batch_actor(self, theta: Tensor, rng: np.random.Generator) -> BatchActor:
        """``obs (n, d) -> actions (n, act_dim)``, ``mean + std * N(0, I)`` with numpy."""
        w1, b1, w2, b2, log_std = (t.detach().numpy().copy() for t in self._unflatten(theta))
        return GaussianActor(w1, b1, w2, b2, np.exp(log_std), rng)

    def actor(self, theta: Tensor, rng: np.random.Generator) -> Actor:
        """:meth:`batch_actor` for one state at a time."""
        return OneByOne(self.batch_actor(theta, rng))


class GaussianActor:
    """:meth:`GaussianMLP.batch_actor`'s actor: ``tanh(s w1 + b1) w2 + b2 + std * z``, ``z`` the
    generator's next standard normals: the compiled layers of :mod:`hrl_trpo.core.mlp_kernels`
    around numpy's ``tanh`` or :func:`weighted_sum`'s einsum (:meth:`_layers` decides), on work
    arrays kept per batch size (a sampler calls it with as many rows each step). The same
    operations in the same order either way, so the same numbers (tests/test_policies.py)."""

    def __init__(
        self,
        w1: np.ndarray,
        b1: np.ndarray,
        w2: np.ndarray,
        b2: np.ndarray,
        std: np.ndarray,
        rng: np.random.Generator,
    ) -> None:
        self.w1, self.b1, self.w2, self.b2, self.std, self.rng = w1, b1, w2, b2, std, rng
        self._hidden: dict[int, np.ndarray] = {}
        self._kernels: ModuleType | None = None
        self._decided = False

    def _layers(self, n: int) -> ModuleType | None:
        """:mod:`hrl_trpo.core.mlp_kernels` where its order is einsum's (both layers at least two
        wide) and numba is loaded already (the array backends load it) or the first call has
        several rows; else ``None``, numpy: a one-env run of gymnasium's env never imports
        numba. Decided at the first call."""
        if not self._decided:
            self._decided = True
            wide = min(len(self.b1), len(self.b2)) >= 2
            if wide and (n > 1 or "numba" in sys.modules):
                from hrl_trpo.core import mlp_kernels

                self._kernels = mlp_kernels
        return self._kernels

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float64)
        n = len(obs)
        if n not in self._hidden:
            self._hidden[n] = np.empty((n, len(self.b1)))
        hidden, kernels = self._hidden[n], self._layers(n)
        if kernels is None:
            return self._numpy(obs, hidden)
        kernels.affine(obs, self.w1, self.b1, hidden)
        np.tanh(hidden, out=hidden)
        action = self.rng.standard_normal((n, len(self.b2)))  # a new array: callers keep it
        kernels.affine_plus_noise(hidden, self.w2, self.b2, self.std, action)
        return action

    def _numpy(self, obs: np.ndarray, hidden: np.ndarray) -> np.ndarray:
        """The actions by numpy's einsum, in place on ``hidden`` and the noise."""
        weighted_sum(obs, self.w1, out=hidden)
        hidden += self.b1
        np.tanh(hidden, out=hidden)
        mean = weighted_sum(hidden, self.w2) + self.b2
        action = self.rng.standard_normal(mean.shape)
        action *= self.std
        action += mean  # mean + std * noise: addition is commutative, bit for bit
        return action


Policy = LinearSoftmax | GaussianMLP


@dataclass(frozen=True)
class PolicySpec:
    """What the policy factory needs to know besides the spaces."""

    hidden_units: int = 10
    init_log_std: float = 0.0
    init_scale: float = 0.0  # linear softmax: 0 = zero init, else N(0, init_scale^2)


def make_policy(
    observation_space: gym.Space, action_space: gym.Space, spec: PolicySpec = PolicySpec()
) -> Policy:
    """Linear softmax for discrete actions, Gaussian MLP for continuous ones (SPEC 1;
    :func:`hrl_trpo.core.spaces.policy_kind`, which raises ValueError for any other spaces)."""
    kind, obs_dim = policy_kind(observation_space, action_space), observation_space.shape[0]
    if kind == "softmax":
        return LinearSoftmax(obs_dim, int(action_space.n), spec.init_scale)
    return GaussianMLP(obs_dim, action_space.shape[0], spec.hidden_units, spec.init_log_std)
