"""Whole-episode batches, checked by replaying the env."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from hrl_trpo.core.policies import Actor, GaussianMLP, LinearSoftmax
from hrl_trpo.envs.sampler import Episodes, sample_episodes

CARTPOLE_V0_LIMIT = 200


def noisy_balancer(rng: np.random.Generator, noise: float = 0.3) -> Actor:
    """Pushes towards the pole's fall, random with probability ``noise``: CartPole-v0 episodes
    then both fail early (terminated) and reach the 200-step limit (truncated)."""

    def act(obs: np.ndarray) -> np.ndarray:
        if rng.random() < noise:
            return rng.integers(2)
        return np.int64(obs[2] + obs[3] > 0)

    return act


def test_batch_is_whole_cartpole_episodes(make_cartpole) -> None:
    env = make_cartpole(0)
    batch = sample_episodes(env, noisy_balancer(np.random.default_rng(0)), 3000)
    n = batch.steps
    assert n == batch.lengths.sum() == len(batch.obs) == len(batch.actions) == len(batch.rewards)
    assert batch.obs.shape == (n, 4) and batch.obs.dtype == np.float64
    assert len(batch.terminated) == len(batch.lengths)
    assert n >= 3000 > n - batch.lengths[-1], "stops at the first episode end past min_steps"
    assert batch.lengths.min() >= 1 and batch.lengths.max() <= CARTPOLE_V0_LIMIT
    truncated = ~batch.terminated
    assert truncated.any() and batch.terminated.any(), "the batch must hold both kinds of end"
    assert (batch.lengths[truncated] == CARTPOLE_V0_LIMIT).all()
    assert (batch.terminated[batch.lengths < CARTPOLE_V0_LIMIT]).all()
    np.testing.assert_array_equal(batch.rewards, np.ones(n))


def test_episode_ends_are_where_the_env_ends_them(make_cartpole) -> None:
    """Replaying the recorded actions in an identically seeded env reproduces every observation,
    and the env reports an end exactly at each episode's last sample."""
    batch = sample_episodes(make_cartpole(3), noisy_balancer(np.random.default_rng(3)), 2000)
    replay = make_cartpole(3)
    start = 0
    for length, terminated in zip(batch.lengths, batch.terminated, strict=True):
        obs, _ = replay.reset()
        for t in range(start, start + length):
            np.testing.assert_array_equal(np.asarray(obs, dtype=np.float64), batch.obs[t])
            obs, reward, term, trunc, _ = replay.step(batch.actions[t])
            assert reward == batch.rewards[t]
            last = t == start + length - 1
            assert (term or trunc) == last
            if last:
                assert term == terminated
        start += length


def test_zero_init_softmax_batch_on_cartpole(make_cartpole) -> None:
    policy = LinearSoftmax(obs_dim=4, n_actions=2)
    theta = policy.init_params(torch.Generator().manual_seed(0))
    batch = sample_episodes(make_cartpole(1), policy.actor(theta, np.random.default_rng(1)), 500)
    assert batch.actions.dtype == np.int64 and set(np.unique(batch.actions)) == {0, 1}
    assert batch.steps >= 500 and batch.terminated.all()


@pytest.mark.parametrize(("min_steps", "episodes"), [(199, 1), (200, 1), (201, 2), (400, 2)])
def test_continuous_actions_on_pendulum(min_steps: int, episodes: int) -> None:
    """Pendulum's episodes are exactly 200 steps: a quota met exactly stops the batch."""
    env = gym.make("Pendulum-v1", disable_env_checker=True)
    env.reset(seed=0)
    policy = GaussianMLP(obs_dim=3, act_dim=1, hidden_units=4)
    theta = policy.init_params(torch.Generator().manual_seed(0))
    batch = sample_episodes(env, policy.actor(theta, np.random.default_rng(0)), min_steps)
    env.close()
    np.testing.assert_array_equal(batch.lengths, [200] * episodes)
    assert not batch.terminated.any()
    assert batch.actions.shape == (200 * episodes, 1) and batch.actions.dtype == np.float64
    assert (batch.rewards <= 0).all()


def test_seeded_env_and_rng_give_identical_batches(make_cartpole) -> None:
    def batch(env_seed: int, rng_seed: int) -> Episodes:
        act = noisy_balancer(np.random.default_rng(rng_seed))
        return sample_episodes(make_cartpole(env_seed), act, 1500)

    first, second = batch(5, 6), batch(5, 6)
    for field in ("obs", "actions", "rewards", "lengths", "terminated"):
        np.testing.assert_array_equal(getattr(first, field), getattr(second, field))
    assert not np.array_equal(first.obs, batch(5, 7).obs)
    assert not np.array_equal(first.obs, batch(8, 6).obs)


def test_episode_returns_and_timesteps() -> None:
    rng = np.random.default_rng(1)
    lengths = np.array([3, 1, 4, 2])
    n = int(lengths.sum())
    rewards = rng.normal(size=n)
    batch = Episodes(
        obs=np.zeros((n, 2)),
        actions=np.zeros(n, dtype=np.int64),
        rewards=rewards,
        lengths=lengths,
        terminated=np.array([True, True, False, True]),
    )
    assert batch.steps == 10
    expected = [rewards[0:3].sum(), rewards[3], rewards[4:8].sum(), rewards[8:10].sum()]
    np.testing.assert_allclose(batch.returns, expected, rtol=1e-12)
    np.testing.assert_array_equal(batch.timesteps, [0, 1, 2, 0, 0, 1, 2, 3, 0, 1])


def test_empty_episodes_have_empty_summaries() -> None:
    empty = Episodes(
        obs=np.zeros((0, 2)),
        actions=np.zeros(0, dtype=np.int64),
        rewards=np.zeros(0),
        lengths=np.zeros(0, dtype=np.int64),
        terminated=np.zeros(0, dtype=bool),
    )
    assert empty.steps == 0
    assert empty.returns.shape == (0,) and empty.timesteps.shape == (0,)
