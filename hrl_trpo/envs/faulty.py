"""A fault-injection env: CartPole-v1 whose episodes sometimes give a non-finite or huge value,
to see what ``env.on_fault`` does (README "When things go wrong").

With probability ``p`` (drawn from the env's own generator at each reset, so the faulty
episodes follow the seed), an episode's step ``at`` gives ``value`` (NaN by default) as its
reward, or in its observation's first entry when ``where="observation"``. Registered as
``FaultyCartPole-v1`` with CartPole-v1's 500-step limit.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.envs.classic_control.cartpole import CartPoleEnv

ENV_ID = "FaultyCartPole-v1"


class FaultyCartPole(CartPoleEnv):
    """CartPole whose episodes, with probability ``p``, give ``value`` at step ``at``."""

    def __init__(
        self, p: float = 0.1, at: int = 3, value: float = math.nan, where: str = "reward"
    ) -> None:
        super().__init__()
        if where not in ("reward", "observation"):
            raise ValueError(f"where={where!r}: choose reward or observation")
        if not (isinstance(p, int | float) and 0 <= p <= 1):
            raise ValueError(f"p={p!r}: expected a probability in [0, 1]")
        if isinstance(at, bool) or not isinstance(at, int) or at < 1:
            raise ValueError(f"at={at!r}: expected a step number >= 1")
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"value={value!r}: expected a number (nan and inf too)")
        self.p, self.at, self.value, self.where = float(p), at, float(value), where
        self._faulty, self._t = False, 0

    def reset(self, **kwargs: Any) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = super().reset(**kwargs)
        self._faulty, self._t = bool(self.np_random.random() < self.p), 0
        return obs, info

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = super().step(action)
        self._t += 1
        if self._faulty and self._t == self.at:
            if self.where == "reward":
                reward = self.value
            else:
                obs = obs.astype(np.float64)
                obs[0] = self.value
        return obs, float(reward), terminated, truncated, info


def register() -> None:
    """Register :data:`ENV_ID` with gymnasium once (importing this module does it)."""
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="hrl_trpo.envs.faulty:FaultyCartPole",
                     max_episode_steps=500)  # fmt: skip


register()
