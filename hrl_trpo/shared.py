"""What every layer shares, in a module that imports nothing of the project: the error of a
value no run can use, the batch of episodes, the env settings the envs read, the log topics.

The maths (:mod:`hrl_trpo.core`), the envs and the learners take these from here rather than
from each other or from the config (which is Hydra's), so each layer imports only those below
it (docs/architecture.md).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np


class UserError(ValueError):
    """A value no run can use (a setting, an env that cannot be made, a missing package): the
    CLI prints its message as one line and exits 2. Every layer raises it, and the app's edges
    (the CLI, the callbacks, the launchers, the search) catch it; the config's
    :class:`hrl_trpo.config.ConfigError`, which Hydra prints compactly, is one too."""


class EnvSettings(Protocol):
    """The ``env`` settings an env is made from (:class:`hrl_trpo.config.EnvConfig`, or the
    composed config's ``env`` node)."""

    @property
    def id(self) -> str: ...

    @property
    def max_episode_steps(self) -> int | None: ...

    @property
    def kwargs(self) -> Mapping[str, Any]:
        """Passed to the env's constructor."""
        ...


@dataclass(frozen=True)
class Episodes:
    """A batch of whole episodes, concatenated in the order they were played."""

    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    lengths: np.ndarray
    terminated: np.ndarray

    @property
    def steps(self) -> int:
        return int(self.lengths.sum())

    @property
    def returns(self) -> np.ndarray:
        """Undiscounted return of each episode (the thesis's "reward")."""
        starts = np.concatenate([[0], np.cumsum(self.lengths)[:-1]])
        return np.add.reduceat(self.rewards, starts) if len(self.lengths) else np.zeros(0)

    @property
    def timesteps(self) -> np.ndarray:
        """Time index of each sample within its episode."""
        ends = np.cumsum(self.lengths)
        return np.arange(self.steps) - np.repeat(ends - self.lengths, self.lengths)


class RunFault(RuntimeError):
    """A run stopped by a faulty episode (``env.on_fault=fail``, or too many dropped); raised
    by the loop (:mod:`hrl_trpo.learners.loop`), named by the CLI without importing torch."""


def concat_episodes(parts: list[Episodes]) -> Episodes:
    """Episodes played one after another, as one batch."""
    return Episodes(
        obs=np.concatenate([p.obs for p in parts]),
        actions=np.concatenate([p.actions for p in parts]),
        rewards=np.concatenate([p.rewards for p in parts]),
        lengths=np.concatenate([p.lengths for p in parts]),
        terminated=np.concatenate([p.terminated for p in parts]),
    )


ITERATION, EPISODE = "/iteration", "/episode"
"""The log's topics of one record per iteration and per episode (:mod:`hrl_trpo.logs`)."""
UPDATE, EVENT = "/update", "/event"
"""One record per policy update of a hierarchical learner, and per pruned option."""
FAULT = "/fault"
"""One record per episode with a non-finite or overflowing value (:mod:`hrl_trpo.learners.loop`)."""
RESUME = "/resume"
"""One record per resume: the iteration the run went on from, and the code's commit."""
TIMING = ("wall_time", "sample_seconds", "update_seconds")
"""The fields of a run's log that time it: the only ones two equal runs may differ in."""


def plural(n: int, word: str) -> str:
    """``1 iteration``, ``2 iterations``."""
    return f"{n} {word}" if n == 1 else f"{n} {word}s"
