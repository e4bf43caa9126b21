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

from collections.abc import Callable, Sequence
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
_AB = PUDDLES[:, 1] - PUDDLES[:, 0]
SEGMENTS = tuple(
    (ax, ay, abx, aby, abx * abx + aby * aby)
    for (ax, ay), (abx, aby) in zip(PUDDLES[:, 0].tolist(), _AB.tolist(), strict=True)
)
"""Each puddle's ``ax, ay, abx, aby, |ab|^2``: its segment's start, direction and squared length
(rows of :data:`PUDDLES`), as Python floats."""
_MOVES = tuple((dx, dy) for dx, dy in MOVES.tolist())

OVERLAPS = ("sum", "max")
"""How overlapping puddles' penalties combine: added up (Sutton's, the default) or the deepest
one only (RLPy's)."""

# The dynamics and the reward, once, for one point at a time: PuddleWorld runs them as Python,
# the puddle world's array backend compiled (hrl_trpo.envs.kernels registers them with numba,
# so they may use only what numba compiles: floats, tuples, math and numpy's scalar functions).


def clip01(v: float) -> float:
    """``v`` clipped to ``[0, 1]`` as ``np.minimum(np.maximum(v, 0.0), 1.0)`` clips: NaN kept."""
    v = v if v >= 0.0 or v != v else 0.0
    return v if v <= 1.0 or v != v else 1.0


def distance(x: float, y: float, segment: tuple[float, ...]) -> float:
    """Distance of ``(x, y)`` to a puddle's centre segment (a row of :data:`SEGMENTS`)."""
    ax, ay, abx, aby, ab2 = segment
    apx, apy = x - ax, y - ay
    t = clip01((apx * abx + apy * aby) / ab2)
    return np.hypot(apx - t * abx, apy - t * aby)


def penalty(x: float, y: float, sum_overlap: bool) -> float:
    """``400 * max(0, 0.1 - d)`` over the puddles at ``(x, y)``, summed or (``sum_overlap``
    false) the largest."""
    total = 0.0
    for segment in SEGMENTS:
        depth = PUDDLE_RADIUS - distance(x, y, segment)
        depth = depth if depth >= 0.0 or depth != depth else 0.0
        if sum_overlap:
            total = total + depth
        elif depth > total or depth != depth:
            total = depth
    return PUDDLE_SCALE * total


def goal(x: float, y: float) -> bool:
    """Whether ``(x, y)`` lies in the goal region ``x + y > 1.9``."""
    return x + y > GOAL_SUM


def move(x: float, y: float, action: int, zx: float, zy: float, noise: float) -> tuple:
    """Where ``action`` takes ``(x, y)`` with the standard normal draws ``(zx, zy)`` scaled by
    ``noise``: the move plus the noise, clipped to the square."""
    dx, dy = _MOVES[action]
    return clip01(x + dx + noise * zx), clip01(y + dy + noise * zy)


def step_reward(x: float, y: float, sum_overlap: bool) -> float:
    """The reward of a step that lands at ``(x, y)``: ``-1`` minus the puddles' penalty there."""
    return -1.0 - penalty(x, y, sum_overlap)


def transition(
    x: float, y: float, action: int, zx: float, zy: float, noise: float, sum_overlap: bool
) -> tuple:
    """One step from ``(x, y)`` (:func:`move`): the new ``x, y``, the step's reward
    (:func:`step_reward`) and whether it ends in the goal (:func:`goal`)."""
    x, y = move(x, y, action, zx, zy, noise)
    return x, y, step_reward(x, y, sum_overlap), goal(x, y)


def step_rows(
    state: np.ndarray, idx: np.ndarray, a: np.ndarray, z: np.ndarray, noise: float,
    sum_overlap: bool, out: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> None:  # fmt: skip
    """The array backend's step (compiled by :mod:`hrl_trpo.envs.kernels`), as
    :meth:`PuddleWorld.step` steps one env: sub-envs ``idx`` of ``state`` moved in place under
    actions ``a`` with their draws ``z``; row ``j``'s observation (the new state), reward and
    goal into row ``j`` of ``out``'s three arrays."""
    obs, reward, terminated = out
    for j in range(idx.shape[0]):
        i = idx[j]
        x, y, reward[j], terminated[j] = transition(
            state[i, 0], state[i, 1], a[j], z[j, 0], z[j, 1], noise, sum_overlap
        )
        state[i, 0], state[i, 1] = x, y
        obs[j, 0], obs[j, 1] = x, y


def draw_start(rng: np.random.Generator, start: np.ndarray | None) -> np.ndarray:
    """A start state: ``start``, or (``None``) a uniform draw from ``rng`` outside the goal."""
    if start is not None:
        return start.copy()
    xy = rng.random(2)
    while goal(*xy.tolist()):
        xy = rng.random(2)
    return xy


def _pointwise(fn: Callable[..., Any], xy: np.ndarray, *args: object) -> np.ndarray:
    """``fn(x, y, *args)`` at each point of ``xy (..., 2)``, shape ``(...,)`` plus its own."""
    xy = np.asarray(xy, dtype=np.float64)
    out = np.array([fn(x, y, *args) for x, y in xy.reshape(-1, 2).tolist()])
    return out.reshape(xy.shape[:-1] + out.shape[1:])


def puddle_distances(xy: np.ndarray) -> np.ndarray:
    """Distance of each point ``(..., 2)`` to each puddle's centre segment, shape ``(..., P)``."""
    return _pointwise(lambda x, y: [distance(x, y, s) for s in SEGMENTS], xy)


def puddle_penalty(xy: np.ndarray, overlap: str = "sum") -> np.ndarray:
    """:func:`penalty` at each point ``(..., 2)``."""
    return _pointwise(penalty, xy, overlap == "sum")


def reward(xy: np.ndarray, overlap: str = "sum") -> np.ndarray:
    """:func:`step_reward` at each point ``(..., 2)``: ``-1 - puddle_penalty(xy, overlap)``."""
    return _pointwise(step_reward, xy, overlap == "sum")


def in_goal(xy: np.ndarray) -> np.ndarray:
    """Whether points ``(..., 2)`` lie in the goal region (:func:`goal`)."""
    return _pointwise(goal, xy)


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
        self._state = draw_start(self.np_random, self.start)
        return self._state.copy(), {}

    def step(self, action: np.int64) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if not self.action_space.contains(action):
            raise ValueError(f"action={action!r} is not in {self.action_space}")
        zx, zy = self.np_random.standard_normal(2).tolist()
        x, y = self._state.tolist()
        x, y, r, done = transition(x, y, int(action), zx, zy, self.noise, self.overlap == "sum")
        self._state = np.array([x, y])
        return self._state.copy(), float(r), done, False, {}


def register() -> None:
    """Register :data:`ENV_ID` with gymnasium once (importing this module does it)."""
    if ENV_ID not in gym.registry:
        gym.register(
            id=ENV_ID,
            entry_point="hrl_trpo.envs.puddle:PuddleWorld",
            max_episode_steps=MAX_EPISODE_STEPS,
        )


register()
