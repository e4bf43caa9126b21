"""WGPPI-hierarchical TRPO (thesis Alg. 4). Every step draws ``o ~ pi_phi(o|s)`` then
``a ~ pi_theta_o(a|s)``. At each episode end the samples ``(s, a, Q_t)`` go to their option's
buffer and ``(s, o, Q_t)`` to the gating buffer; a buffer holding at least ``sub_buffer``
(``gate_buffer``) samples triggers a WGPPI-TRPO step of its policy (``delta_sub``,
``delta_option``) with ``pi_old`` = the current parameters, and is emptied. Each of the K + 1
policies has its own gradient memory. As in Alg. 3, the gating network is not updated while
only one option is alive. An iteration is whole episodes until ``record_steps`` steps: only the
cadence of ``/iteration`` records, since updates happen at episode ends.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import TYPE_CHECKING

import gymnasium as gym
import numpy as np
from omegaconf import DictConfig

from hrl_trpo.core.distances import get_divergence
from hrl_trpo.core.hier_policy import StepOption
from hrl_trpo.core.hierarchy import (
    NO_WGPPI_UPDATE,
    SampleBuffer,
    StackedGradientMemory,
    UpdateLog,
    fill_buffers,
    hier_metrics,
    make_hierarchy,
    prune,
)
from hrl_trpo.core.policies import BatchActor, SingleEnv
from hrl_trpo.core.returns import discounted_returns, normalize
from hrl_trpo.core.update import PolicyUpdate, UpdateRequest, WGPPISettings, take_updates
from hrl_trpo.learners.base import Progress, Record, Update, env_policy, plain, trust_region
from hrl_trpo.shared import Episodes

if TYPE_CHECKING:
    import torch

    from hrl_trpo.lazy import SeededGenerator


class HierWGPPILearner:
    """Alg. 4, updating inside :meth:`observe`; :meth:`update` only reports the iteration."""

    def __init__(
        self,
        cfg: DictConfig,
        env: gym.Env,
        rng: np.random.Generator,
        generator: torch.Generator | SeededGenerator,
    ) -> None:
        algo = self.algo = cfg.algo
        self.settings = plain(algo)
        self.batch_steps = algo.record_steps
        sub = env_policy(cfg, env)
        h = self.h = make_hierarchy(sub, algo.options, generator)
        self.rng, option_rng = rng, rng.spawn(1)[0]
        self.option_rng = option_rng
        k = h.n_options
        self.regions = [trust_region(algo, algo.delta_sub)] * k
        self.regions.append(trust_region(algo, algo.delta_option))
        self.wgppi = [
            WGPPISettings(
                StackedGradientMemory(algo.memory), algo.beta, get_divergence(algo.distance, p)
            )
            for p in [h.sub] * k + [h.gating]
        ]
        self.buffers = [SampleBuffer(algo.sub_buffer) for _ in range(k)]
        self.buffers.append(SampleBuffer(algo.gate_buffer))
        self.log = UpdateLog(k)
        self._actor = StepOption(
            h.gating.actor(h.phi, option_rng), [h.sub.actor(t, rng) for t in h.thetas]
        )
        self.options: list[np.ndarray] = []

    def actor(self) -> BatchActor:
        return SingleEnv(self._actor)

    def observe(self, episode: Episodes, progress: Progress) -> list[Record]:
        return self.observe_together([self], [episode], [progress])[0]

    @staticmethod
    def observe_together(
        learners: Sequence[HierWGPPILearner],
        episodes: Sequence[Episodes],
        progress: Sequence[Progress],
    ) -> list[list[Record]]:
        """Several runs' :meth:`observe` of one episode each (distinct runs), their due updates
        taken together (:func:`hrl_trpo.core.update.take_updates`), each as it would be alone:
        a run's updates of one episode are independent of each other and of other runs'."""
        plans = [learner._due(episode) for learner, episode in zip(learners, episodes, strict=True)]
        done = iter(take_updates([request for plan in plans for _, _, request in plan]))
        return [
            learner._apply(plan, done, p)
            for learner, plan, p in zip(learners, plans, progress, strict=True)
        ]

    def _due(self, episode: Episodes) -> list[tuple[int, np.ndarray, UpdateRequest]]:
        """Alg. 4 line 7 for ``episode``: its samples into the buffers, and the update of each
        policy whose buffer is due (sub-policies first), as ``(policy, states, request)``."""
        algo, h = self.settings, self.h
        k_gate = h.n_options
        self.options.append(self._actor.take())
        q = discounted_returns(episode.rewards, episode.lengths, algo.gamma)
        plan = []
        for i in fill_buffers(self.buffers, episode.obs, episode.actions, self.options[-1], q):
            obs, actions, qs = self.buffers[i].take()
            if i == k_gate and h.gating.n_alive == 1:
                continue  # one option left: pi_phi is constant, nothing to learn
            policy, theta = h.policy(i)
            mask = h.gating.param_mask() if i == k_gate and h.gating.n_alive < k_gate else None
            adv = normalize(qs, algo.advantage_norm)
            request = UpdateRequest(
                policy, theta, obs, actions, adv, self.regions[i], self.wgppi[i], mask
            )
            plan.append((i, obs, request))
        return plan

    def _apply(
        self,
        plan: list[tuple[int, np.ndarray, UpdateRequest]],
        done: Iterator[PolicyUpdate],
        progress: Progress,
    ) -> list[Record]:
        """The updates of :meth:`_due`'s plan, taken (``done``, in the plan's order): new
        parameters and actors, the log, and pruning after a gating update."""
        algo, h, log, actor = self.settings, self.h, self.log, self._actor
        k_gate = h.n_options
        for i, obs, request in plan:
            update = next(done)
            h.set_params(i, update.step.theta)
            log.add(progress.iteration, progress.env_steps, i, update, len(request.advantages))
            if i < k_gate:
                actor.subs[i] = h.sub.actor(h.thetas[i], self.rng)
                continue
            pruned = prune(h, obs, algo.prune_threshold, algo.prune_min_updates, log.counts[-1])
            log.pruned(progress.iteration, progress.env_steps, pruned, h.gating.n_alive)
            for option in pruned:
                self.buffers[option] = SampleBuffer(algo.sub_buffer)
            actor.choose = h.gating.actor(h.phi, self.option_rng)
        return log.records()

    def discard(self, episode: Episodes) -> None:
        """A dropped episode's option draws go with it."""
        self._actor.take()

    def update(self, batch: Episodes, progress: Progress) -> Update:
        options, self.options = np.concatenate(self.options), []
        return Update({**self.log.take(NO_WGPPI_UPDATE), **hier_metrics(self.h, batch, options)})
