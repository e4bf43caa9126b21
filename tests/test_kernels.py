"""The compiled steps of CartPole and Acrobot (hrl_trpo/envs/kernels.py).

tests/test_vector.py compares the backends with gymnasium on visited states; here Acrobot's
kernel meets states drawn over its whole velocity range, where the squares' rounding shows, and
the compiled Gumbel actor meets logits whose sums depend on the order they are added in.
tests/test_sampler.py holds the compiled play loop to the sampler's own steps.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from hrl_trpo.core.policies import gumbel_max
from hrl_trpo.envs import kernels

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


def test_acrobot_kernel_squares_like_gymnasiums_pow() -> None:
    """20,000 states with velocities anywhere within Acrobot's bounds, stepped by the kernel and
    by gymnasium's env set to each: the same next state and termination, bit for bit. Among
    them are states whose ``dtheta1 ** 2`` by ``pow`` is not ``dtheta1 * dtheta1``, so a kernel
    that squared by multiplying (as a compiler does for a visible exponent 2) fails here."""
    rng = np.random.default_rng(0)
    n = 20_000
    bounds = (np.pi, np.pi, 4 * np.pi, 9 * np.pi)
    states = np.column_stack([rng.uniform(-b, b, n) for b in bounds])
    actions = rng.integers(3, size=n)
    assert (np.float_power(states[:, 2], 2.0) != states[:, 2] * states[:, 2]).sum() > 5
    out, obs = states.copy(), np.empty((n, 6))
    reward, terminated = np.empty(n), np.empty(n, dtype=bool)
    kernels.step(kernels.ACROBOT, out, np.arange(n), actions, 2.0, (obs, reward, terminated))
    env = gym.make("Acrobot-v1").unwrapped
    env.reset(seed=0)
    for i in range(n):
        env.state = states[i].copy()
        want_obs, want_reward, want_terminated, _, _ = env.step(int(actions[i]))
        assert np.array_equal(out[i], env.state), (i, states[i], actions[i])
        assert np.array_equal(obs[i], want_obs) and reward[i] == want_reward, i
        assert terminated[i] == want_terminated, (i, states[i], actions[i])
    assert terminated.any() and not terminated.all()


@pytest.mark.parametrize(("dims", "actions"), [(2, 4), (4, 2), (6, 3)])
def test_gumbel_action_is_every_actors_draw(dims: int, actions: int) -> None:
    """The compiled actor's action for each row is :func:`hrl_trpo.core.policies.gumbel_max`'s,
    with each row's own weights (as the stacked actors call it) and with one run's weights
    shared (as one actor calls it), on random rows and on five crafted runs: products that sum
    to 1 added in order but to 0 or 2 in other orders, against a rival logit of 0.5 or 1.5 (an
    actor adding them otherwise picks the other action); all logits tied (the first maximum);
    a NaN logit after the first, and a NaN first logit (numpy's argmax: the first NaN). The
    puddle world's, CartPole's and Acrobot's shapes."""
    rng = np.random.default_rng(dims)
    runs, n = 4, 3000
    w = np.zeros((runs + 5, dims, actions))
    b, noise = np.zeros((runs + 5, actions)), np.zeros((runs + 5, 64, actions))
    w[:runs], b[:runs] = rng.normal(size=(runs, dims, actions)), rng.normal(size=(runs, actions))
    noise[:runs] = rng.gumbel(size=(runs, 64, actions))
    obs = rng.normal(size=(n + 5, dims)) * rng.choice([1e-3, 1.0, 1e3], size=(n + 5, 1))
    owner = np.concatenate([rng.integers(runs, size=n), runs + np.arange(5)])
    row = rng.integers(64, size=n + 5)
    if dims >= 4:  # two products sum the same in any order: the order shows from four on
        obs[n:, :4] = [1e16, 1.0, -1e16, 1.0]  # in order: 1; (p0 + p1) + (p2 + p3): 0; else 2
        ordered, other = runs, runs + 1  # action 0's logit is the sum, action 1's b
        w[ordered, :4, 0], b[ordered, 1] = 1.0, 0.5
        w[other, :4, 0], b[other, 1] = 1.0, 1.5
    w[runs + 3, 0, 1:] = np.nan  # runs + 2: every logit 0
    w[runs + 4, 0, 0] = np.nan
    want = gumbel_max(obs, w[owner], b[owner], noise[owner, row])
    got = [kernels._gumbel_action(obs, i, w, b, noise, owner[i], row[i]) for i in range(len(obs))]
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(want[n:], [0, 1, 0, 1, 0] if dims >= 4 else [0, 0, 0, 1, 0])
    for m in range(runs + 5):
        mine = owner == m
        shared = gumbel_max(obs[mine], w[m], b[m], noise[m, row[mine]])
        np.testing.assert_array_equal(shared, want[mine])
