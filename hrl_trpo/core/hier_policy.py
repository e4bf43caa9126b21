"""The hierarchical policy of thesis 4.2: a gating network ``pi_phi(o|s)`` over K sub-policies.

``pi(a|s) = sum_o pi_phi(o|s) pi_theta_o(a|s)``. The gating network is a linear softmax over the
options that are still alive (pruning masks the others out); each sub-policy is a
:func:`hrl_trpo.core.policies.make_policy` policy with its own flat parameter vector. Options
last one step (Alg. 4) or a whole outer step of episodes (Alg. 3); the actors here implement
both.
"""

from __future__ import annotations

from collections.abc import Sequence
from operator import is_not
from typing import TYPE_CHECKING

import numpy as np

from hrl_trpo.core.policies import (
    Actor,
    GumbelActor,
    LinearSoftmax,
    OneByOne,
    Policy,
    SingleEnv,
    gumbel_max,
)
from hrl_trpo.lazy import lazy_torch

if TYPE_CHECKING:
    from torch import Tensor

torch = lazy_torch()

DEAD_LOGIT = -1e30
"""Logit of a pruned option: its probability underflows to exactly 0, its log-prob stays finite,
so KL and entropy terms ``p (log p - log q)`` of dead options are ``0 * finite = 0``."""


class GatingSoftmax(LinearSoftmax):
    """``pi_phi(o|s) = softmax(phi^T s + b)`` over the ``alive`` options, zero init (uniform).

    A dead option's logit is replaced by :data:`DEAD_LOGIT`, so its parameters get zero gradient
    and zero Fisher curvature and it is never drawn.
    """

    def __init__(self, obs_dim: int, n_options: int, alive: Sequence[bool] | None = None) -> None:
        super().__init__(obs_dim, n_options)
        mask = np.ones(n_options, bool) if alive is None else np.array(alive, dtype=bool)
        if mask.shape != (n_options,) or not mask.any():
            raise ValueError(f"alive={alive!r}: expected {n_options} flags, at least one True")
        self.alive = mask
        self._dead = torch.as_tensor(~mask)

    @property
    def closed_form(self) -> bool:  # type: ignore[override]
        """The closed-form step knows no dead options: a pruned gate steps by autograd."""
        return bool(self.alive.all())

    @property
    def n_options(self) -> int:
        return self.n_actions

    @property
    def n_alive(self) -> int:
        return int(self.alive.sum())

    def without(self, options: Sequence[int]) -> GatingSoftmax:
        """The same network with ``options`` pruned (thesis ch. 5, future work)."""
        alive = self.alive.copy()
        alive[list(options)] = False
        return GatingSoftmax(self.obs_dim, self.n_options, alive)

    def dist(self, theta: Tensor, obs: Tensor) -> Tensor:
        if self.alive.all():
            return super().dist(theta, obs)
        logits = self.logits(theta, obs).masked_fill(self._dead, DEAD_LOGIT)
        return torch.log_softmax(logits, dim=-1)

    def param_mask(self) -> Tensor:
        """1 for the parameters of alive options, 0 for those of pruned ones (the weights are
        stored ``(obs_dim, n_options)`` row-major, then the biases)."""
        alive = torch.as_tensor(self.alive, dtype=torch.float64)
        return torch.cat([alive.repeat(self.obs_dim), alive])

    def actor(self, theta: Tensor, rng: np.random.Generator, block: int = 1024) -> Actor:
        """Gumbel-max option sampler; dead options get bias ``-inf`` and are never drawn."""
        if self.alive.all():
            return super().actor(theta, rng, block)
        masked = theta.detach().clone()
        masked[self.obs_dim * self.n_options :][self._dead] = -torch.inf
        return super().actor(masked, rng, block)


def mixture_log_prob(
    gating: GatingSoftmax,
    sub: Policy,
    phi: Tensor,
    thetas: Sequence[Tensor],
    obs: Tensor,
    actions: Tensor,
) -> Tensor:
    """``log pi(a|s) = logsumexp_o [log pi_phi(o|s) + log pi_theta_o(a|s)]`` (thesis 4.2), per
    sample; the hierarchical policy as one flat policy, for evaluation."""
    log_gate = gating.dist(phi, obs)
    log_sub = torch.stack([sub.log_prob(sub.dist(theta, obs), actions) for theta in thetas], -1)
    return torch.logsumexp(log_gate + log_sub, dim=-1)


class EpisodeStartOption:
    """Alg. 3's actor: draws ``o ~ pi_phi(o|s_0)`` at the first state it sees, then plays
    ``pi_theta_o`` on every later step, across episode resets. ``option`` and ``state`` record
    the choice."""

    def __init__(self, choose: Actor, subs: Sequence[Actor]) -> None:
        self.choose, self.subs = choose, subs
        self.option: int | None = None
        self.state: np.ndarray | None = None

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        if self.option is None:
            self.option, self.state = int(self.choose(obs)), obs.copy()
        return self.subs[self.option](obs)


class StepOption:
    """Alg. 4's actor: ``o ~ pi_phi(o|s)`` then ``a ~ pi_theta_o(a|s)`` on every step; the drawn
    options accumulate in ``options`` until :meth:`take`."""

    def __init__(self, choose: Actor, subs: Sequence[Actor]) -> None:
        self.choose, self.subs = choose, list(subs)
        self.options: list[int] = []

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        option = int(self.choose(obs))
        self.options.append(option)
        return self.subs[option](obs)

    def take(self) -> np.ndarray:
        """The options drawn since the last call, in step order."""
        options, self.options = np.asarray(self.options, dtype=np.int64), []
        return options


def _gumbel(actor: object) -> GumbelActor | None:
    """The :class:`GumbelActor` behind a one-state softmax actor, if it is one."""
    batch = actor.batch if isinstance(actor, OneByOne) else None
    return batch if isinstance(batch, GumbelActor) else None


class StackedOptionActors:
    """Several runs' hierarchical actors (one sub-env each, ``SingleEnv``) as one call per step:
    each run's gating draw (Alg. 4) and sub-policy draw take that actor's next noise row, in the
    order its own call takes them, and the actions of all runs come from one
    :func:`hrl_trpo.core.policies.gumbel_max` each (it computes each row on its own), so every run
    gets the actions, and records the options, of its own actor. Alg. 3's run whose option is
    not yet drawn for the outer step plays that step through its own actor. The weights of
    every run's sub-policies are kept stacked while the same actors come again, so a step only
    gathers each row's option's weights."""

    def __init__(self, actors: Sequence[EpisodeStartOption | StepOption]) -> None:
        self.actors = list(actors)
        self._weights: dict[str, tuple[list[GumbelActor], np.ndarray, np.ndarray]] = {}
        self._bounds: np.ndarray | None = None  # the last bounds checked

    @classmethod
    def of(cls, acts: Sequence[object]) -> StackedOptionActors | None:
        """The stack of ``acts`` if every one is a one-sub-env Alg. 3 or Alg. 4 actor whose
        gating and sub-policies are linear-softmax Gumbel actors, each kind of one shape."""
        inner = [a.actor if isinstance(a, SingleEnv) else None for a in acts]
        kinds = {type(a) for a in inner}
        if len(acts) < 2 or len(kinds) != 1 or kinds.pop() not in (EpisodeStartOption, StepOption):
            return None
        gates = [_gumbel(a.choose) for a in inner]
        subs = [_gumbel(s) for a in inner for s in a.subs]
        for gumbels in (gates, subs):
            if None in gumbels or len({g.w.shape for g in gumbels}) > 1:
                return None
        return cls(inner)

    def _stacked(self, key: str, gumbels: list[GumbelActor]) -> tuple[np.ndarray, np.ndarray]:
        """The weights and biases of ``gumbels`` stacked, kept for ``key`` while the same
        actors come again."""
        kept = self._weights.get(key)
        if kept is None or len(kept[0]) != len(gumbels) or any(map(is_not, kept[0], gumbels)):
            w, b = np.stack([g.w for g in gumbels]), np.stack([g.b for g in gumbels])
            self._weights[key] = kept = (gumbels, w, b)
        return kept[1], kept[2]

    @staticmethod
    def _noise(gumbels: Sequence[GumbelActor]) -> np.ndarray:
        """Each actor's next noise row, taken as its own ``take(1)`` takes it."""
        noise = np.empty((len(gumbels), gumbels[0].w.shape[1]))
        for j, g in enumerate(gumbels):
            if g.used < len(g.noise):
                noise[j] = g.noise[g.used]
                g.used += 1
            else:
                noise[j] = g.take(1)[0]
        return noise

    def _draw(self, key: str, gumbels: list[GumbelActor], obs: np.ndarray) -> np.ndarray:
        """Each row's action by its own actor, with that actor's next noise row."""
        w, b = self._stacked(key, gumbels)
        return gumbel_max(obs, w, b, self._noise(gumbels))

    def _draw_subs(
        self, actors: Sequence[EpisodeStartOption | StepOption], options: list[int], obs: np.ndarray
    ) -> np.ndarray:
        """Each row's action by its run's sub-policy ``options[j]``: every sub-policy's
        weights stacked per run, each row's gathered (the same values as stacked one by one)."""
        subs = [s.batch for a in actors for s in a.subs]
        w, b = self._stacked("subs", subs)
        pick, first = [], 0
        for a, o in zip(actors, options, strict=True):
            pick.append(first + o)
            first += len(a.subs)
        return gumbel_max(obs, w[pick], b[pick], self._noise([subs[i] for i in pick]))

    def __call__(self, obs: np.ndarray, runs: np.ndarray, bounds: np.ndarray) -> np.ndarray:
        """Actions for ``obs``, one row per playing run (``runs``, sorted; ``bounds`` as for
        :class:`hrl_trpo.core.policies.StackedGumbelActors`: a caller never changes them in
        place)."""
        if bounds is not self._bounds:
            if (np.diff(bounds) > 1).any():
                raise ValueError("hierarchical actors step one sub-env each")
            self._bounds = bounds
        actors = [self.actors[r] for r in runs.tolist()]
        if isinstance(actors[0], StepOption):
            options = self._draw("gate", [a.choose.batch for a in actors], obs).tolist()
            for a, o in zip(actors, options, strict=True):
                a.options.append(o)
            return self._draw_subs(actors, options, obs)
        options = [a.option for a in actors]
        fresh = [j for j, o in enumerate(options) if o is None]
        if not fresh:
            return self._draw_subs(actors, options, obs)
        actions = np.empty(len(actors), dtype=np.int64)
        for j in fresh:  # the outer step's first state: the option is drawn by the actor itself
            actions[j] = actors[j](obs[j])
        rest = [j for j in range(len(actors)) if options[j] is not None]
        if rest:
            playing = [actors[j] for j in rest]
            actions[rest] = self._draw_subs(playing, [options[j] for j in rest], obs[rest])
        return actions
