"""What a learner is: the part of an algorithm the one iteration loop
(:mod:`hrl_trpo.learners.loop`) does not own. The loop samples whole episodes with the learner's
actor, hands each finished episode to :meth:`Learner.observe` and the iteration's batch to
:meth:`Learner.update`, and records what they return."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import gymnasium as gym
from omegaconf import DictConfig, OmegaConf

from hrl_trpo.config import StepConfig, VanillaConfig
from hrl_trpo.core.policies import BatchActor, Policy, PolicySpec, make_policy
from hrl_trpo.core.spaces import check_learnable
from hrl_trpo.core.step import TrustRegion
from hrl_trpo.shared import Episodes

Record = tuple[str, dict[str, Any]]
"""An extra log record: its topic (e.g. ``/update``) and its fields."""


@dataclass(frozen=True)
class Progress:
    """Where the loop is: the iteration, and the env steps played so far in the whole run
    (the episode just observed included)."""

    iteration: int
    env_steps: int


@dataclass
class Update:
    """What a learner did with a batch: the fields of the iteration's ``/iteration`` record and
    any extra records (``/update``, ``/event``) to log with it."""

    metrics: dict[str, Any]
    records: list[Record] = field(default_factory=list)


class Learner(Protocol):
    """An algorithm as the loop sees it. ``batch_steps``: the loop plays whole episodes until
    the iteration holds at least this many steps. A learner may also have ``batch_episodes``
    (not ``None``): then the iteration is exactly that many whole episodes, whatever their steps
    (Alg. 3's M, counted as its pseudo-code counts)."""

    batch_steps: int

    def actor(self) -> BatchActor:
        """The behaviour policy for this iteration's episodes, over a batch of states (one per
        sub-env, :class:`hrl_trpo.envs.sampler.Sampler`)."""
        ...

    def observe(self, episode: Episodes, progress: Progress) -> list[Record]:
        """A finished episode, before the next one is played (Alg. 4 updates here).

        A learner class may also offer ``observe_together(learners, episodes, progress) ->
        list[list[Record]]``: one episode each of several runs, ended in the same stretch of
        steps, in one call, each giving what its ``observe`` would
        (:class:`hrl_trpo.learners.hier_wgppi.HierWGPPILearner` does)."""
        ...

    # A learner whose actor keeps state across episodes may also offer ``discard(episode)``: an
    # episode the loop dropped for a fault (``env.on_fault=drop``), called instead of observe.

    def update(self, batch: Episodes, progress: Progress) -> Update:
        """The iteration's whole batch: take the step(s), return what to record.

        A learner class may also offer ``update_together(learners, batches, progress) ->
        list[Update]``: the updates of a seed group's runs in one call, each giving what its
        ``update`` would (:class:`hrl_trpo.learners.flat.TRPOLearner` does)."""
        ...


class Plain:
    """A config node's values, resolved, as plain attributes (:func:`plain`)."""

    def __init__(self, values: dict[str, Any]) -> None:
        self.__dict__.update(values)


def plain(algo: DictConfig) -> Plain:
    """``algo``'s values as plain attributes: for what is read at every episode end, where an
    OmegaConf lookup costs more than the step's own bookkeeping."""
    return Plain(OmegaConf.to_container(algo, resolve=True))


def trust_region(algo: DictConfig | StepConfig, delta: float | None = None) -> TrustRegion:
    """The step constants of ``algo`` (SPEC 1), with ``delta`` (default ``algo.delta``)."""
    return TrustRegion(
        algo.delta if delta is None else delta,
        algo.cg_iters,
        algo.cg_damping,
        algo.backtrack_ratio,
        algo.max_backtracks,
    )


def default_trust_region(delta: float, **settings: Any) -> TrustRegion:
    """The schema's step settings (``VanillaConfig``) with ``delta`` and any of ``settings``:
    a trust region for code outside a run (tests, benchmarks)."""
    return trust_region(VanillaConfig(delta=delta, **settings))


def env_policy(cfg: DictConfig, env: gym.Env) -> Policy:
    """The run's policy for ``env``'s spaces (``policy.*``): linear softmax or Gaussian MLP."""
    spec = PolicySpec(cfg.policy.hidden_units, cfg.policy.init_log_std, cfg.policy.init_scale)
    check_learnable(cfg.env.id, env)  # spaces no policy of SPEC 1 takes: one line
    return make_policy(env.observation_space, env.action_space, spec)
