"""The array backends (and Swimmer's MuJoCo one) step like gymnasium's own envs and seed like
them, bit for bit."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

from hrl_trpo.config import EnvConfig
from hrl_trpo.envs import puddle
from hrl_trpo.envs.make import make_env
from hrl_trpo.envs.vector import (
    COMPILED_MIN_STEPS,
    AcrobotVector,
    CartPoleVector,
    GymVector,
    PuddleVector,
    SwimmerVector,
    VectorEnv,
    make_vector_env,
)

BACKENDS = {
    "CartPole-v0": CartPoleVector,
    "CartPole-v1": CartPoleVector,
    "Acrobot-v1": AcrobotVector,
}


def visited_states(env_id: str, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` (state, action) pairs gymnasium visits under random actions (states in float64),
    plus states pushed towards the termination thresholds and the velocity bounds."""
    env = gym.make(env_id)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    states, actions = [], []
    while len(states) < n:
        a = int(rng.integers(env.action_space.n))
        states.append(np.array(env.unwrapped.state, dtype=np.float64))
        actions.append(a)
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    env.close()
    states = np.array(states)
    scale = 1.0 + 3.0 * rng.random((n // 4, 1))  # beyond the thresholds and velocity bounds
    return np.concatenate([states, states[: n // 4] * scale]), np.array(actions + actions[: n // 4])


@pytest.mark.parametrize("env_id", sorted(BACKENDS))
def test_array_backend_steps_like_gymnasium(env_id: str) -> None:
    """Thousands of (state, action) pairs, all stepped at once by the array backend and one by
    one by gymnasium's env set to the same state: next observation, reward, termination equal."""
    states, actions = visited_states(env_id, 4000, seed=0)
    template = make_env(EnvConfig(id=env_id))
    vec = BACKENDS[env_id](template, seeds=range(len(states)))
    vec.state[:] = states
    obs, reward, terminated, truncated = vec.step(np.arange(len(states)), actions)
    env = gym.make(env_id).unwrapped
    env.reset(seed=0)
    for i, (s, a) in enumerate(zip(states, actions, strict=True)):
        env.state, env.steps_beyond_terminated = s.copy(), None  # a fresh step from s
        want_obs, want_reward, want_term, _, _ = env.step(int(a))
        want_state = np.asarray(env.state, dtype=np.float64)
        assert np.array_equal(vec.state[i], want_state), (i, s, a)
        assert np.array_equal(obs[i], np.asarray(want_obs, dtype=np.float64)), (i, s, a)
        assert reward[i] == want_reward and terminated[i] == want_term, (i, s, a)
    assert terminated.any() and not terminated.all()
    assert not truncated.any()


@pytest.mark.parametrize("env_id", sorted(BACKENDS))
def test_array_backend_plays_seeded_episodes_like_gymnasium(env_id: str) -> None:
    """Seeded sub-envs reset, terminate and truncate (a short time limit) like ``gym.make`` envs
    seeded the same way, step for step under the same actions: random ones for CartPole, for
    Acrobot torque along the second joint's velocity (it swings up) 80% of the time."""
    cfg = EnvConfig(id=env_id, max_episode_steps=30 if "CartPole" in env_id else 120)
    seeds = [11, 12, 13]
    array, gym_envs = make_vector_env(cfg, seeds), GymVector.make(cfg, seeds)
    assert isinstance(array, BACKENDS[env_id])

    def choose(rng: np.random.Generator, obs: np.ndarray) -> np.ndarray:
        actions = rng.integers(array.action_space.n, size=len(seeds))
        if env_id == "Acrobot-v1":
            actions = np.where(rng.random(len(seeds)) < 0.8, 2 * (obs[:, 5] > 0), actions)
        return actions

    ends = play_side_by_side(array, gym_envs, choose)
    assert min(ends.values()) > 0, ends


def play_side_by_side(
    array: VectorEnv, gym_envs: GymVector, choose: Callable[[np.random.Generator, np.ndarray], Any]
) -> dict[str, int]:
    """1000 steps of both vector envs under the same actions (``choose(rng, obs)``), each ended
    episode reset in both: every observation, reward and flag equal. The episode ends by kind."""
    rng = np.random.default_rng(1)
    idx = np.arange(gym_envs.num_envs)
    ends = {"terminated": 0, "truncated": 0}
    obs = np.stack([gym_envs.reset(i) for i in idx])
    assert np.array_equal(np.stack([array.reset(i) for i in idx]), obs)
    for _ in range(1000):
        actions = choose(rng, obs)
        obs, *flags = array.step(idx, actions)
        want_obs, *want_flags = gym_envs.step(idx, actions)
        assert np.array_equal(obs, want_obs)
        for got, want in zip(flags, want_flags, strict=True):
            assert np.array_equal(got, want)
        _, terminated, truncated = flags
        ends["terminated"] += int(terminated.sum())
        ends["truncated"] += int((truncated & ~terminated).sum())
        for i in np.flatnonzero(terminated | truncated):
            obs[i] = gym_envs.reset(i)
            assert np.array_equal(array.reset(i), obs[i])
    return ends


def test_make_vector_env_picks_the_backend() -> None:
    """Several CartPole/Acrobot sub-envs get the array backend; one sub-env, an env without one
    (Pendulum) or constructor arguments keep gymnasium's envs. Every sub-env has the time limit."""
    assert isinstance(make_vector_env(EnvConfig(id="CartPole-v1"), [1, 2]), CartPoleVector)
    assert isinstance(make_vector_env(EnvConfig(id="CartPole-v1"), [1]), GymVector)
    assert isinstance(make_vector_env(EnvConfig(id="Pendulum-v1"), [1, 2]), GymVector)
    assert isinstance(make_vector_env(EnvConfig(id="Swimmer-v5"), [1, 2]), SwimmerVector)
    assert isinstance(make_vector_env(EnvConfig(id="Swimmer-v5"), [1]), GymVector)
    assert isinstance(make_vector_env(EnvConfig(id=puddle.ENV_ID), [1, 2]), PuddleVector)
    uniform = EnvConfig(id=puddle.ENV_ID, kwargs={"start": "uniform"})
    assert isinstance(make_vector_env(uniform, [1, 2]), GymVector)
    kwargs = EnvConfig(id="CartPole-v1", kwargs={"sutton_barto_reward": True})
    assert isinstance(make_vector_env(kwargs, [1, 2]), GymVector)
    for cfg, limit in [(EnvConfig(id="CartPole-v0"), 200), (EnvConfig(id="Acrobot-v1"), 500)]:
        assert make_vector_env(cfg, [1, 2]).max_episode_steps == limit
        assert make_vector_env(cfg, [1]).envs[0].spec.max_episode_steps == limit
    capped = EnvConfig(id="CartPole-v1", max_episode_steps=7)
    assert make_vector_env(capped, [1, 2]).max_episode_steps == 7


def test_sub_envs_only_step_when_named() -> None:
    """Stepping sub-env 1 leaves sub-env 0's state and step count alone."""
    vec = make_vector_env(EnvConfig(id="CartPole-v1"), [5, 6])
    vec.reset(0), vec.reset(1)
    before = vec.state.copy()
    vec.step(np.array([1]), np.array([1]))
    assert np.array_equal(vec.state[0], before[0]) and not np.array_equal(vec.state[1], before[1])
    assert list(vec.elapsed) == [0, 1]


@pytest.mark.parametrize("env_id", sorted(BACKENDS))
def test_first_observations_are_gymnasiums(env_id: str) -> None:
    """The reset observation of 300 seeds equals gymnasium's (Acrobot's is float32 maths)."""
    seeds = list(range(300))
    vec = make_vector_env(EnvConfig(id=env_id), seeds)
    for i, seed in enumerate(seeds):
        env = gym.make(env_id)
        env.reset(seed=seed)  # the discarded first reset of a seeded run
        assert np.array_equal(vec.reset(i), np.asarray(env.reset()[0], dtype=np.float64)), seed


def test_puddle_backend_steps_like_gymnasium() -> None:
    """5000 states (visited under random actions, plus uniform ones over the square, its walls
    and corners included) and actions, stepped at once by the puddle backend and one by one by
    gymnasium's env set to the same state and noise generator: next observation, reward,
    termination equal bit for bit, where puddles overlap and the walls clip too."""
    rng = np.random.default_rng(0)
    env = gym.make(puddle.ENV_ID).unwrapped
    env.reset(seed=0)
    visited = []
    while len(visited) < 2500:
        visited.append(env._state.copy())
        if env.step(int(rng.integers(4)))[2]:
            env.reset()
    uniform = rng.uniform(-0.02, 1.02, size=(2500, 2)).clip(0.0, 1.0)
    states = np.concatenate([np.array(visited), uniform])
    actions = rng.integers(4, size=len(states))
    vec = make_vector_env(EnvConfig(id=puddle.ENV_ID), seeds=range(len(states)))
    assert isinstance(vec, PuddleVector)
    vec.state[:] = states
    generators = [g.bit_generator.state for g in vec.rngs]
    obs, reward, terminated, truncated = vec.step(np.arange(len(states)), actions)
    for i, (state, a) in enumerate(zip(states, actions, strict=True)):
        env._state = state.copy()
        env.np_random.bit_generator.state = generators[i]
        want_obs, want_reward, want_terminated, _, _ = env.step(np.int64(a))
        assert np.array_equal(obs[i], want_obs), (i, state, a)
        assert reward[i] == want_reward and terminated[i] == want_terminated, (i, state, a)
    in_puddles = puddle.puddle_distances(obs) < puddle.PUDDLE_RADIUS
    assert in_puddles.all(axis=1).any() and not in_puddles.all()  # overlaps, and dry states
    assert ((obs == 0.0) | (obs == 1.0)).any() and terminated.any() and not truncated.any()


def test_puddle_backend_plays_seeded_episodes_like_gymnasium() -> None:
    """Seeded puddle sub-envs reset, reach the goal and time out (a 40-step limit) like
    ``gym.make`` envs seeded the same way, step for step, under actions mostly up or right."""
    cfg = EnvConfig(id=puddle.ENV_ID, max_episode_steps=40)
    seeds = [11, 12, 13]
    array, gym_envs = make_vector_env(cfg, seeds), GymVector.make(cfg, seeds)
    assert isinstance(array, PuddleVector)
    ends = play_side_by_side(
        array, gym_envs, lambda rng, _: np.where(rng.random(3) < 0.7, rng.choice([0, 3], 3), 2)
    )
    assert array.rng_states(range(3)) == gym_envs.rng_states(range(3))
    assert min(ends.values()) > 0, ends


def swimmer_states(n: int, seed: int) -> tuple[np.ndarray, ...]:
    """``n`` full MuJoCo states (qpos, qvel, the solver's warm start) gymnasium's Swimmer visits
    under random actions, with the actions taken there, plus states whose joint velocities are
    scaled up to drive the joints into their limits (where the solver has constraints)."""
    env = gym.make("Swimmer-v5")
    data = env.unwrapped.data
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    rows: list[tuple[np.ndarray, ...]] = []
    while len(rows) < n:
        a = rng.uniform(-1.0, 1.0, size=2)
        rows.append((data.qpos.copy(), data.qvel.copy(), data.qacc_warmstart.copy(), a))
        if env.step(a)[3]:
            env.reset()
    qpos, qvel, warm, actions = (np.array(c) for c in zip(*rows, strict=True))
    k = n // 4
    pushed = qvel[:k].copy()
    pushed[:, 3:] *= 2.0 + 3.0 * rng.random((k, 1))
    return (
        np.concatenate([qpos, qpos[:k]]),
        np.concatenate([qvel, pushed]),
        np.concatenate([warm, warm[:k]]),
        np.concatenate([actions, actions[:k]]),
    )


def test_swimmer_backend_steps_like_gymnasium() -> None:
    """4000 full states and actions, stepped by the backend all at once and by gymnasium's
    Swimmer-v5 set to the same state: next observation and reward equal, never terminated, and
    the joint limits were reached (the constraint solver ran) in some of them."""
    import mujoco

    qpos, qvel, warm, actions = swimmer_states(3200, seed=0)
    n = len(qpos)
    vec = make_vector_env(EnvConfig(id="Swimmer-v5"), list(range(n)))
    assert isinstance(vec, SwimmerVector)
    for i, data in enumerate(vec.datas):
        data.qpos[:], data.qvel[:], data.qacc_warmstart[:] = qpos[i], qvel[i], warm[i]
        mujoco.mj_forward(vec.model, data)
    obs, reward, terminated, truncated = vec.step(np.arange(n), actions)
    env = gym.make("Swimmer-v5").unwrapped
    env.reset(seed=0)
    constrained = 0
    for i in range(n):
        env.set_state(qpos[i], qvel[i])
        env.data.qacc_warmstart[:] = warm[i]
        want_obs, want_reward, want_term, _, _ = env.step(actions[i])
        constrained += env.data.nefc > 0
        assert np.array_equal(obs[i], want_obs), i
        assert reward[i] == want_reward and terminated[i] == want_term, i
    assert not truncated.any()
    assert 50 < constrained < n, constrained


def test_swimmer_backend_plays_seeded_episodes_like_gymnasium() -> None:
    """Seeded sub-envs reset and truncate (a 150-step limit) like ``gym.make`` envs seeded the
    same way, for 1000 steps under the same random actions, solver warm starts carried along;
    then 300 steps of random subsets of them (each step's rows stepped, the others left as
    they are)."""
    cfg = EnvConfig(id="Swimmer-v5", max_episode_steps=150)
    seeds = [11, 12, 13]
    ours, gym_envs = make_vector_env(cfg, seeds), GymVector.make(cfg, seeds)
    assert isinstance(ours, SwimmerVector)
    rng = np.random.default_rng(2)
    every = np.arange(len(seeds))
    assert np.array_equal(
        np.stack([ours.reset(i) for i in every]), np.stack([gym_envs.reset(i) for i in every])
    )
    resets = 0
    for t in range(1300):
        idx = every if t < 1000 else np.flatnonzero(rng.random(3) < 0.5)
        actions = rng.uniform(-1.0, 1.0, size=(len(idx), 2))
        got, want = ours.step(idx, actions), gym_envs.step(idx, actions)
        for g, w in zip(got, want, strict=True):
            assert np.array_equal(g, w)
        for i in idx[got[3]]:
            resets += 1
            assert np.array_equal(ours.reset(i), gym_envs.reset(i))
    assert resets > 3 * (1000 // 150)


def test_swimmer_first_observations_are_gymnasiums() -> None:
    """The reset observation of 100 seeds equals gymnasium's."""
    seeds = list(range(100))
    vec = make_vector_env(EnvConfig(id="Swimmer-v5"), seeds)
    for i, seed in enumerate(seeds):
        env = gym.make("Swimmer-v5")
        env.reset(seed=seed)  # the discarded first reset of a seeded run
        assert np.array_equal(vec.reset(i), env.reset()[0]), seed


def test_one_env_is_compiled_for_a_long_run_of_cartpole_or_acrobot() -> None:
    """One env of a run playing at least COMPILED_MIN_STEPS steps with a Gumbel actor is the
    array backend for CartPole and Acrobot, gymnasium's for a shorter run, with env.kwargs, and
    for the puddle world and Swimmer; ``one_env`` forces either."""
    long = COMPILED_MIN_STEPS
    for env_id, backend in [("CartPole-v0", CartPoleVector), ("Acrobot-v1", AcrobotVector)]:
        vec = make_vector_env(EnvConfig(id=env_id), [1], steps=long)
        assert isinstance(vec, backend) and vec.num_envs == 1
        assert isinstance(make_vector_env(EnvConfig(id=env_id), [1], steps=long - 1), GymVector)
        forced = make_vector_env(EnvConfig(id=env_id), [1], steps=long, one_env="gym")
        assert isinstance(forced, GymVector)
    kwargs = EnvConfig(id="CartPole-v1", kwargs={"sutton_barto_reward": True})
    assert isinstance(make_vector_env(kwargs, [1], steps=long, one_env="array"), GymVector)
    for env_id, backend in [(puddle.ENV_ID, PuddleVector), ("Swimmer-v5", SwimmerVector)]:
        assert isinstance(make_vector_env(EnvConfig(id=env_id), [1], steps=long), GymVector)
        assert isinstance(make_vector_env(EnvConfig(id=env_id), [1], one_env="array"), backend)
    assert isinstance(make_vector_env(EnvConfig(id="Pendulum-v1"), [1], 0, "array"), GymVector)


def test_without_numba_several_sub_envs_are_refused_in_one_line(monkeypatch) -> None:
    """A venv made before the project needed numba: building an array backend names the missing
    package in one line (a UserError: the CLI's exit 2), one env still runs gymnasium's."""
    import sys

    import hrl_trpo.envs
    from hrl_trpo.shared import UserError

    monkeypatch.setitem(sys.modules, "hrl_trpo.envs.kernels", None)  # import fails
    monkeypatch.delattr(hrl_trpo.envs, "kernels", raising=False)
    with pytest.raises(UserError, match="need the package numba") as info:
        make_vector_env(EnvConfig(id="CartPole-v1"), [1, 2])
    assert "\n" not in str(info.value)
    assert isinstance(make_vector_env(EnvConfig(id="CartPole-v1"), [1]), GymVector)
