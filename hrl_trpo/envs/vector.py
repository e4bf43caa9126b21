"""Many sub-environments stepped together, each with its own random stream and time limit.

A :class:`VectorEnv` never resets on its own: the sampler resets a sub-env when it starts an
episode there, and steps only the sub-envs it names. The backends:

- :class:`CartPoleVector`, :class:`AcrobotVector` and :class:`PuddleVector`: the env's
  dynamics as compiled loops over the sub-envs (:mod:`hrl_trpo.envs.kernels`), operation for
  operation as the env computes them for one env and seeded like it, so each sub-env steps bit
  for bit like ``gym.make(id)`` (tests/test_vector.py compares them on thousands of states and
  actions).
- :class:`SwimmerVector`: gymnasium's Swimmer-v5 over MuJoCo itself, one ``MjData`` per sub-env
  advanced by the calls gymnasium makes, all stepped sub-envs in one compiled call without
  Python per sub-env (bit for bit too).
- :class:`GymVector`: a list of ``gym.make`` envs, stepped one by one (any env).

:func:`make_vector_env` picks the array backend when one has the env's exact dynamics, for one
env too where its compiled play repays numba's load (:func:`one_env_is_compiled`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Protocol

import gymnasium as gym
import numpy as np
from gymnasium.utils.seeding import np_random

from hrl_trpo.envs import puddle
from hrl_trpo.envs.make import make_env
from hrl_trpo.shared import EnvSettings, UserError

if TYPE_CHECKING:
    from hrl_trpo.core.policies import StackedGumbelActors

Step = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
"""``(obs, reward, terminated, truncated)`` of the stepped sub-envs, in the order named."""


class VectorEnv(Protocol):
    """``num_envs`` independent copies of one env. ``reset(i)`` starts an episode in sub-env
    ``i``; ``step(idx, actions)`` advances sub-envs ``idx`` (each mid-episode) by one step."""

    num_envs: int
    observation_space: gym.Space
    action_space: gym.Space

    def reset(self, i: int) -> np.ndarray: ...

    def step(self, idx: np.ndarray, actions: np.ndarray) -> Step: ...

    def rng_states(self, envs: Sequence[int]) -> list[dict]:
        """The random generator's state of each of sub-envs ``envs``: all of a sub-env that
        carries over from one iteration to the next, since every episode starts with a reset
        (what a checkpoint keeps)."""
        ...

    def set_rng_states(self, envs: Sequence[int], states: Sequence[dict]) -> None: ...

    def close(self) -> None: ...


class GymVector:
    """gymnasium envs as sub-envs, each already seeded (:meth:`make` seeds them)."""

    def __init__(self, envs: Sequence[gym.Env]) -> None:
        self.envs = list(envs)
        self.num_envs = len(self.envs)
        self.observation_space = self.envs[0].observation_space
        self.action_space = self.envs[0].action_space

    @classmethod
    def make(cls, cfg: EnvSettings, seeds: Sequence[int]) -> GymVector:
        """Sub-env ``i`` is ``make_env(cfg)`` seeded once with ``seeds[i]``; that first reset's
        state is discarded, as a single run always did."""
        envs: list[gym.Env] = []
        try:
            for seed in seeds:
                envs.append(make_env(cfg))
                envs[-1].reset(seed=int(seed))
        except BaseException:
            for env in envs:
                env.close()
            raise
        return cls(envs)

    def reset(self, i: int) -> np.ndarray:
        return np.asarray(self.envs[i].reset()[0], dtype=np.float64)

    def step(self, idx: np.ndarray, actions: np.ndarray) -> Step:
        n = len(idx)
        obs = np.empty((n, *self.observation_space.shape))
        reward, terminated, truncated = np.empty(n), np.empty(n, bool), np.empty(n, bool)
        for j, i in enumerate(idx):
            obs[j], reward[j], terminated[j], truncated[j], _ = self.envs[i].step(actions[j])
        return obs, reward, terminated, truncated

    def rng_states(self, envs: Sequence[int]) -> list[dict]:
        return [self.envs[i].unwrapped.np_random.bit_generator.state for i in envs]

    def set_rng_states(self, envs: Sequence[int], states: Sequence[dict]) -> None:
        for i, state in zip(envs, states, strict=True):
            self.envs[i].unwrapped.np_random.bit_generator.state = state

    def close(self) -> None:
        for env in self.envs:
            env.close()


def _kernel(name: str) -> Callable | int:
    """The compiled step (or env code) ``name`` of :mod:`hrl_trpo.envs.kernels`, imported only
    here (numba: only the array backends pay its import). A venv made before the project needed
    numba fails in one line, before anything is played."""
    try:
        from hrl_trpo.envs import kernels
    except ImportError as e:
        raise UserError(
            f"the compiled sub-envs (env.num_envs > 1, a seed group, or one env of a long run) "
            f"need the package numba, which this Python cannot import ({e}): reinstall the "
            f"project (make setup, or pip install -e .)"
        ) from None
    return getattr(kernels, name)


class _SeededEnvs:
    """What every backend of our own keeps: the template env's spaces and time limit, one
    ``np_random`` per sub-env (gymnasium's seeding) and one step counter per sub-env."""

    def __init__(self, template: gym.Env, seeds: Sequence[int]) -> None:
        self.num_envs = len(seeds)
        self.observation_space = template.observation_space
        self.action_space = template.action_space
        self.max_episode_steps = int(template.spec.max_episode_steps)
        self.rngs = [np_random(int(seed))[0] for seed in seeds]
        self.elapsed = np.zeros(self.num_envs, dtype=np.int64)

    def _count(self, idx: np.ndarray) -> np.ndarray:
        """One more step of sub-envs ``idx``: which of them reach the time limit with it."""
        elapsed = self.elapsed[idx] + 1
        self.elapsed[idx] = elapsed
        return elapsed >= self.max_episode_steps

    def rng_states(self, envs: Sequence[int]) -> list[dict]:
        return [self.rngs[i].bit_generator.state for i in envs]

    def set_rng_states(self, envs: Sequence[int], states: Sequence[dict]) -> None:
        for i, state in zip(envs, states, strict=True):
            self.rngs[i].bit_generator.state = state

    def close(self) -> None:
        pass


StepOut = tuple[np.ndarray, np.ndarray, np.ndarray]
"""Where a step writes the stepped sub-envs' observations, rewards and terminations."""


class _ArrayVector(_SeededEnvs):
    """The array backends: the sub-envs' states in one array, a step one compiled call over the
    stepped sub-envs (:meth:`_advance`), with the env's dynamics, observation and reward as
    :mod:`hrl_trpo.envs.kernels` defines them once for every caller."""

    state_dim: int
    reset_bound: float
    play_kind: int | None = None
    """The env's ``kind`` in :func:`hrl_trpo.envs.kernels.play_steps`, for the backends whose
    steps it plays together with Gumbel actors (:meth:`play`); ``None``: no such steps."""

    def __init__(self, template: gym.Env, seeds: Sequence[int]) -> None:
        super().__init__(template, seeds)
        self.state = np.zeros((self.num_envs, self.state_dim))
        for i in range(self.num_envs):  # the discarded first reset of a seeded gymnasium env
            self._draw(i)
        self.step(self.elapsed[:0], self.elapsed[:0])  # load the kernel: see kernels

    def _draw(self, i: int) -> None:
        b = self.reset_bound
        self.state[i] = self.rngs[i].uniform(low=-b, high=b, size=(self.state_dim,))

    def reset(self, i: int) -> np.ndarray:
        self._draw(i)
        self.elapsed[i] = 0
        return self._first_obs(i)

    def _first_obs(self, i: int) -> np.ndarray:
        """The observation of sub-env ``i``'s reset state."""
        raise NotImplementedError

    def step(self, idx: np.ndarray, actions: np.ndarray) -> Step:
        idx = np.asarray(idx, dtype=np.int64)
        n = len(idx)
        out = np.empty((n, self.observation_space.shape[0])), np.empty(n), np.empty(n, bool)
        self._advance(idx, np.asarray(actions, dtype=np.int64), out)
        return *out, self._count(idx)

    def _advance(self, idx: np.ndarray, actions: np.ndarray, out: StepOut) -> None:
        """Sub-envs ``idx`` one step each under ``actions``, their states in place: row ``j``'s
        observation, reward and termination into row ``j`` of ``out``'s arrays."""
        raise NotImplementedError

    def play(
        self,
        idx: np.ndarray,
        runs: np.ndarray,
        actor: StackedGumbelActors,
        steps: int,
        tape: tuple[np.ndarray, ...],
    ) -> tuple[int, np.ndarray, np.ndarray]:
        """Up to ``steps`` steps of sub-envs ``idx`` (row ``j`` played by ``actor``'s run
        ``runs[j]``) in one compiled call (:func:`hrl_trpo.envs.kernels.play_steps`), each
        recorded on ``tape`` (``obs_now, pos, obs, actions, rewards``) as the sampler records
        it; stops after the first step that ends an episode. Returns the steps taken and that
        step's terminations and truncations. The actor must have the noise rows for them."""
        first, stride = actor.rows(runs)
        actors = (actor.w, actor.b, actor.noise, first, stride)
        ends = np.empty(len(idx), bool), np.empty(len(idx), bool)
        taken = self._play(self._sub_envs(), (idx, runs), actors, tape, steps, ends)
        actor.advance(taken)
        return taken, *ends

    def _sub_envs(self) -> tuple:
        """The sub-envs as :func:`hrl_trpo.envs.kernels.play_steps` takes them."""
        return self.play_kind, self.state, self.elapsed, self.max_episode_steps, 2.0

    def _load_play(self) -> None:
        """:meth:`play`'s kernel called on no rows, with the argument types of a real call: its
        load is start-up, not part of the first iteration (see kernels)."""
        none, dim = np.zeros(0, dtype=np.int64), self.observation_space.shape[0]
        actors = (np.zeros((0, dim, 1)), np.zeros((0, 1)), np.zeros((0, 1, 1)), none, none)
        tape = (np.zeros((0, dim)), none, np.zeros((0, 0, dim)), np.zeros((0, 0), dtype=np.intp),
                np.zeros((0, 0)))  # fmt: skip
        ends = np.empty(0, bool), np.empty(0, bool)
        self._play(self._sub_envs(), (none, none), actors, tape, 0, ends)


class _KernelVector(_ArrayVector):
    """An env :func:`hrl_trpo.envs.kernels.step` steps and
    :func:`hrl_trpo.envs.kernels.play_steps` plays (``kind``): CartPole and Acrobot."""

    kind_name: str

    def __init__(self, template: gym.Env, seeds: Sequence[int]) -> None:
        self._kernel, self._play = _kernel("step"), _kernel("play_steps")
        self.play_kind = _kernel(self.kind_name)
        super().__init__(template, seeds)
        self._load_play()

    def _advance(self, idx: np.ndarray, actions: np.ndarray, out: StepOut) -> None:
        self._kernel(self.play_kind, self.state, idx, actions, 2.0, out)


class CartPoleVector(_KernelVector):
    """gymnasium's ``CartPoleEnv`` (Euler integrator, reward 1 per step, v0 and v1), each step
    one compiled loop over the sub-envs (:func:`hrl_trpo.envs.kernels.step`)."""

    state_dim, reset_bound, kind_name = 4, 0.05, "CARTPOLE"

    def __init__(self, template: gym.Env, seeds: Sequence[int]) -> None:
        self._observe = _kernel("observe")
        super().__init__(template, seeds)
        self._first_obs(0)  # load it: see kernels

    def _first_obs(self, i: int) -> np.ndarray:
        out = np.empty((1, 4))
        self._observe(self.play_kind, self.state, i, out)
        return out[0]


class AcrobotVector(_KernelVector):
    """gymnasium's ``AcrobotEnv`` ("book" dynamics, one RK4 step of 0.2 s, no torque noise),
    each step one compiled loop over the sub-envs (:func:`hrl_trpo.envs.kernels.step`)."""

    state_dim, reset_bound, kind_name = 4, 0.1, "ACROBOT"

    def _draw(self, i: int) -> None:  # gymnasium keeps the reset state in float32
        super()._draw(i)
        self.state[i] = self.state[i].astype(np.float32)

    def __init__(self, template: gym.Env, seeds: Sequence[int]) -> None:
        self._observation = _kernel("acrobot_observation")
        super().__init__(template, seeds)

    def _first_obs(self, i: int) -> np.ndarray:
        """:func:`hrl_trpo.envs.kernels.acrobot_observation` of the float32 reset state, as
        Python: float32 maths (numpy's float32 sines and cosines), as gymnasium's ``_get_ob``
        computes it, unlike a stepped state's observation (the kernel's, in float64)."""
        obs = self._observation(*self.state[i].astype(np.float32))
        return np.array(obs, dtype=np.float32).astype(np.float64)


class PuddleVector(_ArrayVector):
    """:class:`hrl_trpo.envs.puddle.PuddleWorld` (its settings taken from the template env),
    each step one compiled loop over the sub-envs (:func:`hrl_trpo.envs.puddle.step_rows`)
    after each stepped sub-env's two standard normal draws from its own generator, as its
    ``step`` draws them."""

    state_dim = 2

    def __init__(self, template: gym.Env, seeds: Sequence[int]) -> None:
        env = template.unwrapped
        self._kernel = _kernel("puddle_step")
        self.start, self.noise, self.sum_overlap = env.start, env.noise, env.overlap == "sum"
        super().__init__(template, seeds)

    def _draw(self, i: int) -> None:
        self.state[i] = puddle.draw_start(self.rngs[i], self.start)

    def _first_obs(self, i: int) -> np.ndarray:
        return self.state[i].copy()

    def _advance(self, idx: np.ndarray, actions: np.ndarray, out: StepOut) -> None:
        z = np.empty((len(idx), 2))
        for j, i in enumerate(idx.tolist()):
            z[j] = self.rngs[i].standard_normal(2)
        self._kernel(self.state, idx, actions, z, self.noise, self.sum_overlap, out)


class SwimmerVector(_SeededEnvs):
    """gymnasium's ``SwimmerEnv`` (v5, default arguments): per sub-env the ``mj_step`` of
    ``frame_skip`` substeps gymnasium calls, its reset noise from a generator seeded like
    gymnasium's, and its reward ``x velocity - 1e-4 |a|^2``. A step is one compiled call over
    the stepped sub-envs (:func:`hrl_trpo.envs.kernels.swimmer_step`) that calls MuJoCo's C
    ``mj_step`` on each one's ``MjData`` and assembles the observations and rewards. What it
    leaves out of gymnasium's step (the info dict, ``mj_rnePostConstraint``, the wrappers)
    never feeds back into the state. MuJoCo's physics dominates a step: this saves gymnasium's
    Python around it."""

    frame_skip, reset_bound = 4, 0.1
    forward_reward_weight, ctrl_cost_weight = 1.0, 1e-4

    def __init__(self, template: gym.Env, seeds: Sequence[int]) -> None:
        import mujoco  # only Swimmer runs pay its import

        self._mj_forward, self._mj_reset = mujoco.mj_forward, mujoco.mj_resetData
        self._kernel = _kernel("swimmer_step")
        super().__init__(template, seeds)
        env = template.unwrapped
        self.model = env.model
        self.dt = self.model.opt.timestep * self.frame_skip  # gymnasium's MujocoEnv.dt
        self.init_qpos, self.init_qvel = env.init_qpos.copy(), env.init_qvel.copy()
        self.datas = [mujoco.MjData(self.model) for _ in seeds]
        self._addresses = np.array(  # fixed while the MjData live: they never reallocate
            [[d._address, d.qpos.ctypes.data, d.qvel.ctypes.data, d.ctrl.ctypes.data]
             for d in self.datas], dtype=np.uint64).reshape(-1, 4)  # fmt: skip
        m = self.model
        mj_step = _kernel("mj_step_address")()
        self._sim = (mj_step, m._address, self.frame_skip, m.nq, m.nv, self.max_episode_steps)
        self._weights = (self.forward_reward_weight, self.dt, self.ctrl_cost_weight)
        for i in range(self.num_envs):  # the discarded first reset of a seeded gymnasium env
            self.reset(i)
        self.step(self.elapsed[:0], np.zeros((0, m.nu)))  # load the kernel: see kernels

    def reset(self, i: int) -> np.ndarray:
        data, rng, b = self.datas[i], self.rngs[i], self.reset_bound
        self._mj_reset(self.model, data)
        data.qpos[:] = self.init_qpos + rng.uniform(low=-b, high=b, size=self.model.nq)
        data.qvel[:] = self.init_qvel + rng.uniform(low=-b, high=b, size=self.model.nv)
        self._mj_forward(self.model, data)
        self.elapsed[i] = 0
        return np.concatenate([data.qpos[2:], data.qvel])  # gymnasium's observation

    def step(self, idx: np.ndarray, actions: np.ndarray) -> Step:
        idx = np.asarray(idx, dtype=np.int64)
        actions = np.ascontiguousarray(actions, dtype=np.float64)
        n = len(idx)
        out = np.empty((n, self.observation_space.shape[0])), np.empty(n), np.empty(n, bool)
        self._kernel(self._sim, self._addresses, idx, actions, self._weights, self.elapsed, out)
        obs, reward, truncated = out
        return obs, reward, np.zeros(n, bool), truncated


ARRAY_BACKENDS: dict[str, type[_ArrayVector] | type[SwimmerVector]] = {
    "CartPole-v0": CartPoleVector,
    "CartPole-v1": CartPoleVector,
    "Acrobot-v1": AcrobotVector,
    "Swimmer-v5": SwimmerVector,
    puddle.ENV_ID: PuddleVector,
}
"""Env ids with an array backend (used with the env's default constructor arguments only)."""


COMPILED_MIN_STEPS = 25_000
"""The fewest steps a one-env run plays for which it takes the compiled play
(:func:`one_env_is_compiled`): about where the per-step saving of the compiled loop over
gymnasium's env in Python repays loading numba and its cached kernels once per process
(``benchmarks/bench_one_env.py`` measures both and prints the break-even)."""

ONE_ENV = ("auto", "gym", "array")
"""How :func:`make_vector_env` makes one env: by :func:`one_env_is_compiled` (``auto``), or
always gymnasium's env or always the array backend where there is one (the tests compare the
two)."""


def one_env_is_compiled(cfg: EnvSettings, steps: int) -> bool:
    """Whether one env of ``cfg`` playing ``steps`` steps with a linear-softmax (Gumbel) actor
    takes the array backend and its compiled play: for CartPole and Acrobot (whose backends
    play the actor and the env together in one compiled call per stretch,
    :func:`hrl_trpo.envs.kernels.play_steps`) with no ``env.kwargs``, once the run plays at
    least :data:`COMPILED_MIN_STEPS` steps. The puddle world's and Swimmer's backends step one
    env no faster than gymnasium's env does (a numpy call per step either way; Swimmer's time
    is MuJoCo's), nor does CartPole's backend with another actor (its Python steps), so those
    stay gymnasium's; a shorter run does not repay numba's load (its import and its kernels'
    first calls, paid once per process). Both ways play the same numbers
    (tests/test_one_env.py)."""
    backend = ARRAY_BACKENDS.get(cfg.id)
    compiled = backend is not None and issubclass(backend, _KernelVector)
    return compiled and not cfg.kwargs and steps >= COMPILED_MIN_STEPS


def make_vector_env(
    cfg: EnvSettings, seeds: Sequence[int], steps: int = 0, one_env: str = "auto"
) -> VectorEnv:
    """``len(seeds)`` sub-envs of ``cfg``: the array backend for several sub-envs of an env it
    covers, else :class:`GymVector`. One env is the array backend where
    :func:`one_env_is_compiled` says so for ``steps``, the steps it will play with a Gumbel
    actor (0: unknown, or another actor), or as ``one_env`` forces (:data:`ONE_ENV`)."""
    backend = ARRAY_BACKENDS.get(cfg.id)
    if len(seeds) == 1 and one_env != "array":
        alone = one_env == "auto" and one_env_is_compiled(cfg, steps)
        backend = backend if alone else None
    if backend is None or cfg.kwargs:
        return GymVector.make(cfg, seeds)
    template = make_env(cfg)
    try:
        return backend(template, seeds)
    finally:
        template.close()
