"""Vanilla hierarchical TRPO (thesis Alg. 3): one option per outer step, one iteration per outer
step. Each outer step draws ``o_k ~ pi_phi(o|s_0)`` once, plays sub-policy k for M whole
episodes (``batch_episodes``; with ``algo.m_counts=steps``, until ``batch_steps`` steps) and
TRPO-updates it (eq. 4.1, ``delta_sub``); every ``outer_steps`` (N) outer steps the gating
network is TRPO-updated on the option choices made (eq. 4.2, ``delta_option``), unless one
option is left (then ``pi_phi`` is constant). ``A = Q`` as in vanilla TRPO.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import TYPE_CHECKING

import gymnasium as gym
import numpy as np
from omegaconf import DictConfig

from hrl_trpo.core.hier_policy import EpisodeStartOption
from hrl_trpo.core.hierarchy import (
    NO_UPDATE,
    UpdateLog,
    hier_metrics,
    make_hierarchy,
    option_choices,
    prune,
)
from hrl_trpo.core.policies import BatchActor, SingleEnv
from hrl_trpo.core.returns import discounted_returns, normalize
from hrl_trpo.core.update import PolicyUpdate, UpdateRequest, take_updates
from hrl_trpo.learners.base import Progress, Record, Update, env_policy, plain, trust_region
from hrl_trpo.shared import Episodes

if TYPE_CHECKING:
    import torch

    from hrl_trpo.lazy import SeededGenerator


class HierLearner:
    """Alg. 3. Options are drawn from their own stream (``rng.spawn``), so with K = 1 the run is
    vanilla TRPO's update for update."""

    def __init__(
        self,
        cfg: DictConfig,
        env: gym.Env,
        rng: np.random.Generator,
        generator: torch.Generator | SeededGenerator,
    ) -> None:
        algo = self.algo = cfg.algo
        self.settings = plain(algo)
        self.batch_steps = algo.batch_steps
        self.batch_episodes = algo.batch_episodes if algo.m_counts == "episodes" else None
        sub = env_policy(cfg, env)
        self.h = make_hierarchy(sub, algo.options, generator)
        self.rng, self.option_rng = rng, rng.spawn(1)[0]
        self.sub_tr = trust_region(algo, algo.delta_sub)
        self.gate_tr = trust_region(algo, algo.delta_option)
        self.log = UpdateLog(self.h.n_options)
        self.choose = self.h.gating.actor(self.h.phi, self.option_rng)
        self.choices: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._actor: EpisodeStartOption | None = None
        self._kept = 0

    def actor(self) -> BatchActor:
        h = self.h
        self._actor = EpisodeStartOption(self.choose, [h.sub.actor(t, self.rng) for t in h.thetas])
        self._kept = 0  # episodes of this outer step observed so far
        return SingleEnv(self._actor)

    def observe(self, episode: Episodes, progress: Progress) -> list[Record]:
        self._kept += 1
        return []

    def discard(self, episode: Episodes) -> None:
        """A dropped first episode takes its option choice with it: the outer step's option is
        drawn again at the first state of the next episode."""
        if self._kept == 0 and self._actor is not None:
            self._actor.option = self._actor.state = None

    def update(self, batch: Episodes, progress: Progress) -> Update:
        return self.update_together([self], [batch], [progress])[0]

    @staticmethod
    def update_together(
        learners: Sequence[HierLearner], batches: Sequence[Episodes], progress: Sequence[Progress]
    ) -> list[Update]:
        """Every run's outer step of its own batch, the updates of all runs taken together
        (:func:`hrl_trpo.core.update.take_updates`), each as it would be alone."""
        plans = [
            learner._due(b, p) for learner, b, p in zip(learners, batches, progress, strict=True)
        ]
        done = iter(take_updates([request for plan in plans for request in plan[1]]))
        return [
            learner._apply(b, p, plan, done)
            for learner, b, p, plan in zip(learners, batches, progress, plans, strict=True)
        ]

    def _due(
        self, batch: Episodes, progress: Progress
    ) -> tuple[int, list[UpdateRequest], np.ndarray | None]:
        """The outer step's option, its updates (the option's sub-policy, then the gating network
        every N outer steps unless one option is left) and the gating batch's states."""
        algo, h = self.settings, self.h
        k = int(self._actor.option)
        q = discounted_returns(batch.rewards, batch.lengths, algo.gamma)
        adv = normalize(q, algo.advantage_norm)
        requests = [UpdateRequest(h.sub, h.thetas[k], batch.obs, batch.actions, adv, self.sub_tr)]
        self.choices.append(option_choices(batch, k, q, algo.option_choice))
        gate_obs = None
        if (progress.iteration + 1) % algo.outer_steps == 0:
            obs, opts, ret = (np.concatenate(c) for c in zip(*self.choices, strict=True))
            self.choices = []
            if h.gating.n_alive > 1:
                adv = normalize(ret, algo.advantage_norm)
                requests.append(UpdateRequest(h.gating, h.phi, obs, opts, adv, self.gate_tr))
                gate_obs = obs
        return k, requests, gate_obs

    def _apply(
        self,
        batch: Episodes,
        progress: Progress,
        plan: tuple[int, list[UpdateRequest], np.ndarray | None],
        done: Iterator[PolicyUpdate],
    ) -> Update:
        """The updates of :meth:`_due`'s plan, taken (``done``, in order): new parameters, the
        log, pruning after a gating update, and the iteration's fields."""
        algo, h, log = self.settings, self.h, self.log
        it, env_steps = progress.iteration, progress.env_steps
        k, requests, gate_obs = plan
        sub = next(done)
        h.thetas[k] = sub.step.theta
        log.add(it, env_steps, k, sub, batch.steps)
        if gate_obs is not None:
            gate = next(done)
            h.phi = gate.step.theta
            log.add(it, env_steps, h.n_options, gate, len(requests[1].advantages))
            pruned = prune(h, gate_obs, algo.prune_threshold, algo.prune_min_updates,
                           log.counts[-1])  # fmt: skip
            log.pruned(it, env_steps, pruned, h.gating.n_alive)
            self.choose = h.gating.actor(h.phi, self.option_rng)
        options = np.full(batch.steps, k, dtype=np.int64)
        return Update({**log.take(NO_UPDATE), **hier_metrics(h, batch, options)}, log.records())
