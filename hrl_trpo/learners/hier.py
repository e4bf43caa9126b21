"""Vanilla hierarchical TRPO (thesis Alg. 3): one option per outer step, one iteration per outer
step. Each outer step draws ``o_k ~ pi_phi(o|s_0)`` once, plays sub-policy k for M whole
episodes (``batch_episodes``; with ``algo.m_counts=steps``, until ``batch_steps`` steps) and
TRPO-updates it (eq. 4.1, ``delta_sub``); every ``outer_steps`` (N) outer steps the gating
network is TRPO-updated on the option choices made (eq. 4.2, ``delta_option``), unless one
option is left (then ``pi_phi`` is constant). ``A = Q`` as in vanilla TRPO.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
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
from hrl_trpo.core.update import policy_update
from hrl_trpo.learners.base import Progress, Record, Update, env_policy, trust_region
from hrl_trpo.shared import Episodes


class HierLearner:
    """Alg. 3. Options are drawn from their own stream (``rng.spawn``), so with K = 1 the run is
    vanilla TRPO's update for update."""

    def __init__(
        self, cfg: DictConfig, env: gym.Env, rng: np.random.Generator, generator: torch.Generator
    ) -> None:
        algo = self.algo = cfg.algo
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
        algo, h, log = self.algo, self.h, self.log
        it, env_steps = progress.iteration, progress.env_steps
        k = int(self._actor.option)
        q = discounted_returns(batch.rewards, batch.lengths, algo.gamma)
        adv = normalize(q, algo.advantage_norm)
        done = policy_update(h.sub, h.thetas[k], batch.obs, batch.actions, adv, self.sub_tr)
        h.thetas[k] = done.step.theta
        log.add(it, env_steps, k, done, batch.steps)
        self.choices.append(option_choices(batch, k, q, algo.option_choice))
        if (it + 1) % algo.outer_steps == 0:
            obs, opts, ret = (np.concatenate(c) for c in zip(*self.choices, strict=True))
            self.choices = []
            if h.gating.n_alive > 1:
                adv = normalize(ret, algo.advantage_norm)
                done = policy_update(h.gating, h.phi, obs, opts, adv, self.gate_tr)
                h.phi = done.step.theta
                log.add(it, env_steps, h.n_options, done, len(opts))
                pruned = prune(h, obs, algo.prune_threshold, algo.prune_min_updates, log.counts[-1])
                log.pruned(it, env_steps, pruned, h.gating.n_alive)
                self.choose = h.gating.actor(h.phi, self.option_rng)
        options = np.full(batch.steps, k, dtype=np.int64)
        return Update({**log.take(NO_UPDATE), **hier_metrics(h, batch, options)}, log.records())
