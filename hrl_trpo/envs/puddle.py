"""Sutton's (1996) puddle world as a gymnasium environment (SPEC 6; thesis section 4.1).

The agent moves in the unit square towards the top-right corner (``x + y > 1.9``) around two
capsule-shaped puddles that form a "7": one may pass over them along the left wall or under
them to the right. From :data:`DEFAULT_START` both ways cost 32 steps without noise and about 36
with it (tests/test_puddle.py), so the task has the two equally good paths that motivate
hierarchical policies (Daniel et al., 2012).

Conventions (Sutton's): the reward belongs to the transition into the new state, ``-1`` per
step (the goal-entering step included) minus ``400 * (0.1 - d)`` for each puddle whose segment
lies at distance ``d < 0.1`` from the *new* state; penalties of overlapping puddles add up.
Actions 0-3 move up (+y), down (-y), left (-x), right (+x) by 0.05, plus independent Gaussian
noise (sd 0.01) on both coordinates; the state is then clipped to the square. Registered as
``PuddleWorld-v0`` with a 200-step limit, about six times the optimal path.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

ENV_ID = "PuddleWorld-v0"
MAX_EPISODE_STEPS = 200
DEFAULT_START = (0.2, 0.5)
STEP_SIZE = 0.05
NOISE_SD = 0.01
GOAL_SUM = 1.9
PUDDLE_RADIUS = 0.1
PUDDLE_SCALE = 400.0
PUDDLES = np.array([[[0.10, 0.75], [0.45, 0.75]], [[0.45, 0.40], [0.45, 0.80]]])
MOVES = STEP_SIZE * np.array([[0.0, 1.0], [0.0, -1.0], [-1.0, 0.0], [1.0, 0.0]])
_AX, _AY = PUDDLES[:, 0].T
_ABX, _ABY = (PUDDLES[:, 1] - PUDDLES[:, 0]).T
_AB2 = _ABX**2 + _ABY**2
SEGMENTS = np.column_stack([_AX, _AY, _ABX, _ABY, _AB2])
"""Each puddle's ``ax, ay, abx, aby, |ab|^2``: its segment's start, direction and squared length,
as :func:`puddle_distances` uses them (rows of :data:`PUDDLES`)."""


def puddle_distances(xy: np.ndarray) -> np.ndarray:
    """Distance of each point ``(..., 2)`` to each puddle's centre segment, shape ``(..., P)``."""
    xy = np.asarray(xy, dtype=np.float64)
    apx, apy = xy[..., 0:1] - _AX, xy[..., 1:2] - _AY
    t = np.minimum(np.maximum((apx * _ABX + apy * _ABY) / _AB2, 0.0), 1.0)
    return np.hypot(apx - t * _ABX, apy - t * _ABY)


OVERLAPS = ("sum", "max")
"""How overlapping puddles' penalties combine: added up (Sutton's, the default) or the deepest
one only (RLPy's)."""


def puddle_penalty(xy: np.ndarray, overlap: str = "sum") -> np.ndarray:
    """``400 * max(0, 0.1 - d)`` over the puddles at each point ``(..., 2)``, summed or (with
    ``overlap="max"``) the largest."""
    depth = np.maximum(PUDDLE_RADIUS - puddle_distances(xy), 0.0)
    return PUDDLE_SCALE * (depth.sum(-1) if overlap == "sum" else depth.max(-1))


def reward(xy: np.ndarray, overlap: str = "sum") -> np.ndarray:
    """Reward of a step that lands at ``xy``: ``-1 - puddle_penalty(xy, overlap)``."""
    return -1.0 - puddle_penalty(xy, overlap)


def in_goal(xy: np.ndarray) -> np.ndarray:
    """Whether points ``(..., 2)`` lie in the goal region ``x + y > 1.9``."""
    return np.asarray(xy, dtype=np.float64).sum(-1) > GOAL_SUM


class PuddleWorld(gym.Env[np.ndarray, np.int64]):
    """Puddle world; ``start`` is a fixed ``(x, y)`` or ``"uniform"`` (any non-goal state).

    ``start`` is kept as the start ``(x, y)``, or None for ``"uniform"``; ``noise`` is the
    per-coordinate step noise sd (0 makes the dynamics deterministic);
    ``overlap`` how overlapping puddles' penalties combine (:data:`OVERLAPS`). All randomness
    comes from ``self.np_random``, seeded by ``reset(seed=...)``.
    """

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012 (gymnasium's class attribute)

    def __init__(
        self,
        start: Sequence[float] | str = DEFAULT_START,
        noise: float = NOISE_SD,
        overlap: str = "sum",
    ) -> None:
        if overlap not in OVERLAPS:
            raise ValueError(f"overlap={overlap!r}: expected one of {', '.join(OVERLAPS)}")
        self.overlap = overlap
        if isinstance(start, str):
            if start != "uniform":
                raise ValueError(f"start={start!r}: expected 'uniform' or an (x, y) pair")
            self.start = None
        else:
            xy = np.asarray(start, dtype=np.float64)
            if xy.shape != (2,) or not ((xy >= 0).all() and (xy <= 1).all()) or in_goal(xy):
                raise ValueError(f"start={start!r}: expected an (x, y) in [0,1]^2 outside the goal")
            self.start = xy
        if not noise >= 0:
            raise ValueError(f"noise={noise!r}: expected a standard deviation >= 0")
        self.noise = float(noise)
        self.observation_space = spaces.Box(0.0, 1.0, shape=(2,), dtype=np.float64)
        self.action_space = spaces.Discrete(len(MOVES))
        self._state = np.zeros(2)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if self.start is not None:
            self._state = self.start.copy()
        else:
            self._state = self.np_random.random(2)
            while in_goal(self._state):
                self._state = self.np_random.random(2)
        return self._state.copy(), {}

    def step(self, action: np.int64) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if not self.action_space.contains(action):
            raise ValueError(f"action={action!r} is not in {self.action_space}")
        noise = self.noise * self.np_random.standard_normal(2)
        self._state = np.minimum(np.maximum(self._state + MOVES[int(action)] + noise, 0.0), 1.0)
        r = float(reward(self._state, self.overlap))
        return self._state.copy(), r, bool(in_goal(self._state)), False, {}


def register() -> None:
    """Register :data:`ENV_ID` with gymnasium once (importing this module does it)."""
    if ENV_ID not in gym.registry:
        gym.register(
            id=ENV_ID,
            entry_point="hrl_trpo.envs.puddle:PuddleWorld",
            max_episode_steps=MAX_EPISODE_STEPS,
        )


register()
