"""Single-path sampling of whole episodes (Alg. 1, step 2)."""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from hrl_trpo.core.policies import Actor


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


def concat_episodes(parts: list[Episodes]) -> Episodes:
    """Episodes played one after another, as one batch."""
    return Episodes(
        obs=np.concatenate([p.obs for p in parts]),
        actions=np.concatenate([p.actions for p in parts]),
        rewards=np.concatenate([p.rewards for p in parts]),
        lengths=np.concatenate([p.lengths for p in parts]),
        terminated=np.concatenate([p.terminated for p in parts]),
    )


def sample_episodes(env: gym.Env, act: Actor, min_steps: int) -> Episodes:
    """Play whole episodes with ``act`` until they hold at least ``min_steps`` steps.

    No episode is cut at the batch edge; a time-limit truncation ends an episode like a terminal
    state (SPEC 1). Seed ``env`` once with ``env.reset(seed=...)`` before the first call.
    """
    obs_buf: list[np.ndarray] = []
    act_buf: list[np.ndarray] = []
    rew_buf: list[float] = []
    lengths: list[int] = []
    terminated: list[bool] = []
    while len(rew_buf) < min_steps:
        obs, _ = env.reset()
        n = 0
        while True:
            obs = np.asarray(obs, dtype=np.float64)
            action = act(obs)
            obs_buf.append(obs)
            act_buf.append(action)
            obs, reward, term, trunc, _ = env.step(action)
            rew_buf.append(float(reward))
            n += 1
            if term or trunc:
                break
        lengths.append(n)
        terminated.append(bool(term))
    return Episodes(
        obs=np.stack(obs_buf),
        actions=np.stack(act_buf),
        rewards=np.asarray(rew_buf),
        lengths=np.asarray(lengths, dtype=np.int64),
        terminated=np.asarray(terminated),
    )
