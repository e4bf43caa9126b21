"""Monte Carlo Q against brute force, and the advantage normalisations."""

from __future__ import annotations

import numpy as np
import pytest

from hrl_trpo.core.returns import discounted_returns, gae, normalize


def brute_force_q(rewards: np.ndarray, lengths: np.ndarray, gamma: float) -> np.ndarray:
    q = np.zeros(len(rewards))
    start = 0
    for n in lengths:
        for t in range(start, start + n):
            for u in range(t, start + n):
                q[t] += gamma ** (u - t) * rewards[u]
        start += n
    return q


@pytest.mark.parametrize("gamma", [0.5, 0.99, 1.0])
def test_discounted_returns_match_brute_force(gamma: float) -> None:
    rng = np.random.default_rng(0)
    lengths = np.array([1, 5, 17, 3, 40, 2])
    rewards = rng.normal(size=lengths.sum())
    q = discounted_returns(rewards, lengths, gamma)
    np.testing.assert_allclose(q, brute_force_q(rewards, lengths, gamma), rtol=1e-12, atol=1e-12)
    starts = np.cumsum(lengths) - lengths
    ends = np.cumsum(lengths) - 1
    np.testing.assert_allclose(q[ends], rewards[ends], rtol=0, atol=0)
    if gamma == 1.0:
        np.testing.assert_allclose(q[starts], np.add.reduceat(rewards, starts), rtol=1e-12)


def test_normalize_options() -> None:
    q = np.array([1.0, 2.0, 6.0])
    assert normalize(q, "none") is q
    np.testing.assert_allclose(normalize(q, "center"), q - 3.0)
    sd = np.sqrt(((q - 3.0) ** 2).mean())
    np.testing.assert_allclose(normalize(q, "standardize"), (q - 3.0) / sd, rtol=1e-6)


def test_standardize_floor_keeps_a_tiny_spread_finite() -> None:
    """Advantages whose spread is exactly the 1e-8 floor are halved, not divided by zero."""
    adv = np.tile([1e-8, -1e-8], 5)
    assert adv.std() == 1e-8
    np.testing.assert_allclose(normalize(adv, "standardize"), adv / 2e-8, rtol=1e-12)


@pytest.mark.parametrize("dtype", [np.int64, np.float32])
def test_discounted_returns_are_float64_for_any_reward_dtype(dtype) -> None:
    """Integer or float32 rewards: Q is the float64 discounted sum, not truncated or rounded
    to the rewards' dtype."""
    rewards = np.array([1, 2, 3, 4, 5], dtype=dtype)
    lengths = np.array([2, 3])
    q = discounted_returns(rewards, lengths, 0.9)
    assert q.dtype == np.float64
    expected = brute_force_q(rewards.astype(np.float64), lengths, 0.9)
    np.testing.assert_allclose(q, expected, rtol=1e-15)


def test_an_episode_q_does_not_depend_on_the_rest_of_the_batch() -> None:
    """Bit for bit: each episode's Q alone equals its Q inside a batch of longer and shorter
    episodes (the padded backward pass adds exact zeros past an episode's end)."""
    rng = np.random.default_rng(3)
    lengths = np.array([7, 1, 300, 12, 55])
    rewards = rng.normal(size=lengths.sum()) * 100
    q = discounted_returns(rewards, lengths, 0.99)
    ends = np.cumsum(lengths)
    alone = [
        discounted_returns(rewards[e - n : e], np.array([n]), 0.99)
        for n, e in zip(lengths, ends, strict=True)
    ]
    assert np.array_equal(q, np.concatenate(alone))
    assert discounted_returns(np.zeros(0), np.zeros(0, dtype=np.int64), 0.99).shape == (0,)


def brute_force_gae(r: np.ndarray, v: np.ndarray, lengths: np.ndarray, gamma: float, lam: float):
    adv, start = np.zeros(len(r)), 0
    for n in lengths:
        for t in range(start, start + n):
            for u in range(t, start + n):
                v_next = v[u + 1] if u + 1 < start + n else 0.0
                adv[t] += (gamma * lam) ** (u - t) * (r[u] + gamma * v_next - v[u])
        start += n
    return adv


@pytest.mark.parametrize(("gamma", "lam"), [(0.99, 0.95), (0.9, 0.0), (1.0, 0.5), (0.98, 1.0)])
def test_gae_matches_brute_force_and_its_limits(gamma: float, lam: float) -> None:
    rng = np.random.default_rng(1)
    lengths = np.array([1, 6, 13, 2, 30])
    rewards, values = rng.normal(size=(2, lengths.sum()))
    adv = gae(rewards, values, lengths, gamma, lam)
    expected = brute_force_gae(rewards, values, lengths, gamma, lam)
    np.testing.assert_allclose(adv, expected, rtol=1e-11, atol=1e-11)
    if lam == 1.0:  # Q - V
        q = discounted_returns(rewards, lengths, gamma)
        np.testing.assert_allclose(adv, q - values, rtol=1e-11, atol=1e-11)
    if lam == 0.0:  # the one-step TD error; an episode's last state bootstraps from nothing
        ends = np.cumsum(lengths) - 1
        np.testing.assert_allclose(adv[ends], rewards[ends] - values[ends], rtol=1e-12)
    assert np.array_equal(gae(rewards, np.zeros_like(values), lengths, gamma, 1.0),
                          discounted_returns(rewards, lengths, gamma))  # fmt: skip
