"""Policies against torch.distributions, Monte Carlo KL and the numpy samplers' frequencies."""

from __future__ import annotations

import itertools
import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from scipy import stats
from torch.distributions import Categorical, Normal, kl_divergence

from hrl_trpo.config import PolicyConfig
from hrl_trpo.core.policies import (
    GaussianMLP,
    LinearSoftmax,
    PolicySpec,
    SingleEnv,
    StackedGumbelActors,
    make_policy,
    weighted_sum,
)
from hrl_trpo.lazy import SeededGenerator

N_STATES = 20
MC_DRAWS = 4000
Z_MAX = 5.0
"""Each Monte Carlo comparison is a z-test: |analytic - estimate| <= 5 standard errors per state.
Under a correct KL the chance of one state failing is 5.7e-7 (20 states: ~1e-5), and the seed is
fixed, so the test is deterministic. The standard error of the mean over states must also be
below 2% of the mean KL, so that the test has the power to see a wrong formula."""


def softmax_pair(seed: int) -> tuple[LinearSoftmax, torch.Tensor, torch.Tensor, torch.Tensor]:
    """A 3-action softmax, two random parameter vectors and random states."""
    g = torch.Generator().manual_seed(seed)
    policy = LinearSoftmax(obs_dim=4, n_actions=3)
    theta_p = torch.randn(policy.num_params, generator=g, dtype=torch.float64)
    theta_q = torch.randn(policy.num_params, generator=g, dtype=torch.float64)
    obs = torch.randn(N_STATES, 4, generator=g, dtype=torch.float64)
    return policy, theta_p, theta_q, obs


def gaussian_pair(seed: int) -> tuple[GaussianMLP, torch.Tensor, torch.Tensor, torch.Tensor]:
    """A 2-d Gaussian MLP, two random parameter vectors (log-std too) and random states."""
    g = torch.Generator().manual_seed(seed)
    policy = GaussianMLP(obs_dim=3, act_dim=2, hidden_units=5)
    theta_p = 0.7 * torch.randn(policy.num_params, generator=g, dtype=torch.float64)
    theta_q = 0.7 * torch.randn(policy.num_params, generator=g, dtype=torch.float64)
    obs = torch.randn(N_STATES, 3, generator=g, dtype=torch.float64)
    return policy, theta_p, theta_q, obs


def assert_mc_agrees(analytic: torch.Tensor, log_ratio: torch.Tensor) -> None:
    """``log_ratio`` (draws, states) holds ``log p(a) - log q(a)`` for ``a ~ p``."""
    estimate = log_ratio.mean(0)
    stderr = log_ratio.std(0) / math.sqrt(log_ratio.shape[0])
    pooled_stderr = float(stderr.square().sum().sqrt()) / len(stderr)
    assert pooled_stderr < 0.02 * float(analytic.mean()), "the Monte Carlo check has no power"
    z = (analytic - estimate) / stderr
    assert float(z.abs().max()) <= Z_MAX


def test_softmax_kl_matches_monte_carlo() -> None:
    policy, theta_p, theta_q, obs = softmax_pair(0)
    p, q = policy.dist(theta_p, obs), policy.dist(theta_q, obs)
    g = torch.Generator().manual_seed(1)
    a = torch.multinomial(p.exp(), MC_DRAWS, replacement=True, generator=g)
    log_ratio = (p.gather(-1, a) - q.gather(-1, a)).T
    assert_mc_agrees(policy.kl(p, q), log_ratio)


def test_gaussian_kl_matches_monte_carlo_and_torch() -> None:
    policy, theta_p, theta_q, obs = gaussian_pair(0)
    p, q = policy.dist(theta_p, obs), policy.dist(theta_q, obs)
    (mp, lp), (mq, lq) = policy.split(p), policy.split(q)
    normal_p, normal_q = Normal(mp, lp.exp()), Normal(mq, lq.exp())
    g = torch.Generator().manual_seed(1)
    a = mp + lp.exp() * torch.randn((MC_DRAWS, *mp.shape), generator=g, dtype=torch.float64)
    log_ratio = (normal_p.log_prob(a) - normal_q.log_prob(a)).sum(-1)
    analytic = policy.kl(p, q)
    assert_mc_agrees(analytic, log_ratio)
    torch.testing.assert_close(analytic, kl_divergence(normal_p, normal_q).sum(-1))


@pytest.mark.parametrize("pair", [softmax_pair, gaussian_pair])
def test_kl_is_zero_on_itself_and_asymmetric(pair) -> None:
    policy, theta_p, theta_q, obs = pair(2)
    p, q = policy.dist(theta_p, obs), policy.dist(theta_q, obs)
    torch.testing.assert_close(policy.kl(p, p), torch.zeros(N_STATES, dtype=torch.float64))
    assert bool((policy.kl(p, q) > 0).all())
    assert not torch.allclose(policy.kl(p, q), policy.kl(q, p))


def test_softmax_log_prob_and_entropy_match_categorical() -> None:
    policy, theta, _, obs = softmax_pair(3)
    dist = policy.dist(theta, obs)
    torch.testing.assert_close(dist.logsumexp(-1), torch.zeros(N_STATES, dtype=torch.float64))
    reference = Categorical(logits=dist)
    actions = torch.arange(N_STATES) % 3
    torch.testing.assert_close(policy.log_prob(dist, actions), reference.log_prob(actions))
    torch.testing.assert_close(policy.entropy(dist), reference.entropy())


def test_gaussian_log_prob_and_entropy_match_normal() -> None:
    policy, theta, _, obs = gaussian_pair(3)
    dist = policy.dist(theta, obs)
    mean, log_std = policy.split(dist)
    reference = Normal(mean, log_std.exp())
    g = torch.Generator().manual_seed(4)
    actions = torch.randn(N_STATES, 2, generator=g, dtype=torch.float64) * 2.0
    torch.testing.assert_close(policy.log_prob(dist, actions), reference.log_prob(actions).sum(-1))
    torch.testing.assert_close(policy.entropy(dist), reference.entropy().sum(-1))
    torch.testing.assert_close(log_std, theta[-2:].expand(N_STATES, 2))


def test_softmax_actor_samples_the_policy_distribution() -> None:
    policy = LinearSoftmax(obs_dim=2, n_actions=3)
    theta = torch.tensor([1.0, -0.5, 0.0, 0.3, 0.2, -1.0, 0.1, 0.0, -0.4], dtype=torch.float64)
    obs = np.array([0.8, -1.2])
    probs = policy.dist(theta, torch.as_tensor(obs)[None]).exp()[0].numpy()
    assert probs.min() > 0.05 and probs.max() < 0.8
    act = policy.actor(theta, np.random.default_rng(0))
    draws = np.array([act(obs) for _ in range(20000)])
    assert draws.dtype.kind == "i"
    counts = np.bincount(draws, minlength=3)
    assert len(counts) == 3
    assert stats.chisquare(counts, 20000 * probs).pvalue > 1e-3
    assert stats.chisquare(counts, np.full(3, 20000 / 3)).pvalue < 1e-6


def test_softmax_actor_is_stable_for_huge_logits() -> None:
    policy = LinearSoftmax(obs_dim=1, n_actions=3)
    theta = torch.tensor([1000.0, 0.0, -1000.0, 0.0, 0.0, 0.0], dtype=torch.float64)
    act = policy.actor(theta, np.random.default_rng(0))
    assert {int(act(np.array([1.0]))) for _ in range(200)} == {0}
    assert {int(act(np.array([-1.0]))) for _ in range(200)} == {2}


def test_gaussian_actor_samples_the_policy_distribution() -> None:
    policy, theta, _, _ = gaussian_pair(5)
    obs = np.array([0.3, -0.7, 1.1])
    mean, log_std = policy.split(policy.dist(theta, torch.as_tensor(obs)[None]))
    mean, std = mean[0].numpy(), log_std.exp()[0].numpy()
    act = policy.actor(theta, np.random.default_rng(0))
    draws = np.stack([act(obs) for _ in range(20000)])
    assert draws.shape == (20000, 2)
    for d in range(2):
        assert stats.kstest(draws[:, d], stats.norm(mean[d], std[d]).cdf).pvalue > 1e-3
    np.testing.assert_allclose(draws.mean(0), mean, atol=float(5 * std.max() / math.sqrt(20000)))
    np.testing.assert_allclose(draws.std(0), std, rtol=5 / math.sqrt(2 * 20000))


@pytest.mark.parametrize("pair", [softmax_pair, gaussian_pair])
def test_actor_is_deterministic_for_a_seeded_rng(pair) -> None:
    policy, theta, _, obs = pair(6)
    states = obs.numpy()

    def play(seed: int) -> np.ndarray:
        act = policy.actor(theta, np.random.default_rng(seed))
        return np.stack([act(s) for _ in range(10) for s in states])

    np.testing.assert_array_equal(play(7), play(7))
    assert not np.array_equal(play(7), play(8))


def test_softmax_init_is_zero_and_uniform() -> None:
    policy = LinearSoftmax(obs_dim=4, n_actions=3)
    theta = policy.init_params(torch.Generator().manual_seed(0))
    assert policy.num_params == 4 * 3 + 3
    assert isinstance(theta, np.ndarray) and theta.dtype == np.float64  # closed form's kind
    assert np.array_equal(theta, np.zeros(15))
    obs = torch.randn(5, 4, dtype=torch.float64)
    torch.testing.assert_close(
        policy.dist(theta, obs), torch.full((5, 3), -math.log(3), dtype=torch.float64)
    )


def test_gaussian_init_is_glorot_with_zero_biases_and_the_given_log_std() -> None:
    policy = GaussianMLP(obs_dim=3, act_dim=2, hidden_units=10, init_log_std=-0.5)
    theta = policy.init_params(torch.Generator().manual_seed(0))
    again = policy.init_params(torch.Generator().manual_seed(0))
    assert torch.equal(theta, again)
    w1, b1, w2, b2, log_std = policy._unflatten(theta)
    assert policy.num_params == 3 * 10 + 10 + 10 * 2 + 2 + 2 == theta.numel()
    assert float(w1.abs().max()) <= math.sqrt(6 / 13) and float(w2.abs().max()) <= math.sqrt(6 / 12)
    assert float(w1.std()) > 0.1
    assert torch.equal(b1, torch.zeros(10, dtype=torch.float64)) and torch.equal(
        b2, torch.zeros(2, dtype=torch.float64)
    )
    assert torch.equal(log_std, torch.full((2,), -0.5, dtype=torch.float64))


def test_make_policy_picks_the_kind_from_the_action_space() -> None:
    policy = make_policy(gym.spaces.Box(-np.inf, np.inf, (4,)), gym.spaces.Discrete(2))
    assert isinstance(policy, LinearSoftmax)
    assert (policy.obs_dim, policy.n_actions) == (4, 2)
    obs_space = gym.spaces.Box(-np.inf, np.inf, (8,), np.float64)
    act_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    gaussian = make_policy(obs_space, act_space, PolicySpec(hidden_units=7, init_log_std=-1.0))
    assert isinstance(gaussian, GaussianMLP)
    assert (gaussian.obs_dim, gaussian.act_dim, gaussian.hidden) == (8, 2, 7)
    assert gaussian.init_log_std == -1.0


@pytest.mark.parametrize(
    ("obs_space", "act_space", "message"),
    [
        (gym.spaces.Discrete(5), gym.spaces.Discrete(2), "observations"),
        (gym.spaces.Box(0, 1, (4, 4)), gym.spaces.Discrete(2), "observations"),
        (gym.spaces.Box(0, 1, (4,)), gym.spaces.MultiDiscrete([2, 3]), "action space"),
        (gym.spaces.Box(0, 1, (4,)), gym.spaces.Box(-1, 1, (2, 2)), "action space"),
    ],
)
def test_make_policy_rejects_unsupported_spaces(obs_space, act_space, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        make_policy(obs_space, act_space)


def test_gaussian_init_params_are_float64_glorot_draws_in_layer_order() -> None:
    """The weights are ``U(-b, b)`` draws of the generator in float64, first layer first; the
    log-std is ``init_log_std`` to the last bit (0.1 is not a float32 number)."""
    policy = GaussianMLP(obs_dim=3, act_dim=2, hidden_units=4, init_log_std=0.1)
    theta = policy.init_params(torch.Generator().manual_seed(0))
    g = torch.Generator().manual_seed(0)
    b1, b2 = math.sqrt(6 / (3 + 4)), math.sqrt(6 / (4 + 2))
    w1 = torch.rand((3, 4), generator=g, dtype=torch.float64) * 2 * b1 - b1
    w2 = torch.rand((4, 2), generator=g, dtype=torch.float64) * 2 * b2 - b2
    zero_b1, zero_b2 = torch.zeros(4, dtype=torch.float64), torch.zeros(2, dtype=torch.float64)
    log_std = torch.tensor([0.1, 0.1], dtype=torch.float64)
    expected = torch.cat([w1.flatten(), zero_b1, w2.flatten(), zero_b2, log_std])
    torch.testing.assert_close(theta, expected, rtol=0, atol=0)


def test_gaussian_defaults_are_the_configs() -> None:
    """A policy built in code without a spec gets the run's defaults (``policy.*``)."""
    defaults = PolicyConfig()
    policy = GaussianMLP(obs_dim=3, act_dim=2)
    assert (policy.hidden, policy.init_log_std) == (defaults.hidden_units, defaults.init_log_std)
    assert policy.num_params == 3 * 10 + 10 + 10 * 2 + 2 + 2
    spec = PolicySpec()
    assert (spec.hidden_units, spec.init_log_std) == (defaults.hidden_units, defaults.init_log_std)


@pytest.mark.parametrize("pair", [softmax_pair, gaussian_pair])
def test_one_unbatched_state_gives_the_batched_row(pair) -> None:
    """``dist``, ``log_prob``, ``entropy`` and ``kl`` reduce over the last axis only, so one state
    without a batch axis gives row 0 of the batched call."""
    policy, theta_p, theta_q, obs = pair(7)
    batched_p, batched_q = policy.dist(theta_p, obs), policy.dist(theta_q, obs)
    p, q = policy.dist(theta_p, obs[0]), policy.dist(theta_q, obs[0])
    torch.testing.assert_close(p, batched_p[0])
    actions = torch.zeros(N_STATES, dtype=torch.long) if policy.discrete else 0.5 * obs[:, :2]
    torch.testing.assert_close(
        policy.log_prob(p, actions[0]), policy.log_prob(batched_p, actions)[0]
    )
    torch.testing.assert_close(policy.entropy(p), policy.entropy(batched_p)[0])
    torch.testing.assert_close(policy.kl(p, q), policy.kl(batched_p, batched_q)[0])


def test_gaussian_actor_adds_independent_scaled_noise_to_the_mean() -> None:
    """``a = mean(s) + std * z`` with ``z = rng.standard_normal(act_dim)`` drawn afresh every step:
    the exact stream of a seeded generator, and action dimensions uncorrelated."""
    policy, theta, _, obs = gaussian_pair(8)
    mean, log_std = policy.split(policy.dist(theta, obs))
    act = policy.actor(theta, np.random.default_rng(3))
    reference = np.random.default_rng(3)
    for s, m, ls in zip(obs.numpy(), mean.numpy(), log_std.numpy(), strict=True):
        expected = m + np.exp(ls) * reference.standard_normal(2)
        np.testing.assert_allclose(act(s), expected, rtol=1e-12, atol=1e-12)
    draws = np.stack([act(obs[0].numpy()) for _ in range(4000)])
    assert abs(np.corrcoef(draws.T)[0, 1]) < 5 / math.sqrt(4000)


@pytest.mark.parametrize("compiled", [False, True])
@pytest.mark.parametrize(
    ("obs_dim", "hidden", "act_dim"), [(8, 10, 2), (3, 7, 3), (5, 1, 2), (4, 6, 1)]
)
def test_gaussian_batch_actor_is_the_out_of_place_formula_bit_for_bit(
    obs_dim: int, hidden: int, act_dim: int, compiled: bool
) -> None:
    """Calls of 1 to 17 rows, sizes repeated (the actor keeps work arrays per size), by numpy's
    einsum or, numba loaded, by the compiled layers (a layer one unit wide keeps einsum): each
    gives ``weighted_sum(tanh(weighted_sum(s, w1) + b1), w2) + b2 + std * z`` computed out of
    place, ``z`` the generator's next normals, bit for bit; what a call returned stays as it
    was."""
    from hrl_trpo.core import mlp_kernels

    policy = GaussianMLP(obs_dim, act_dim, hidden_units=hidden, init_log_std=-0.3)
    g = torch.Generator().manual_seed(4)
    theta = torch.randn(policy.num_params, generator=g, dtype=torch.float64)
    w1, b1, w2, b2, log_std = (t.numpy() for t in policy._unflatten(theta))
    act, reference = policy.batch_actor(theta, np.random.default_rng(1)), np.random.default_rng(1)
    if not compiled:
        act._decided = True  # numpy's einsum throughout
    rng = np.random.default_rng(2)
    returned, expected = [], []
    for n in rng.integers(1, 18, size=60):
        obs = rng.normal(size=(n, obs_dim)) * rng.choice([0.1, 1.0, 30.0])
        mean = weighted_sum(np.tanh(weighted_sum(obs, w1) + b1), w2) + b2
        expected.append(mean + np.exp(log_std) * reference.standard_normal((n, act_dim)))
        returned.append(act(obs))
        assert returned[-1].tobytes() == expected[-1].tobytes(), n
    assert all(a.tobytes() == b.tobytes() for a, b in zip(returned, expected, strict=True))
    assert act._kernels is (mlp_kernels if compiled and min(hidden, act_dim) > 1 else None)


def test_softmax_actor_takes_one_row_of_gumbel_noise_per_step_in_blocks() -> None:
    """Step ``i`` plays ``argmax(logits + G_i)``, ``G`` the generator's ``gumbel`` rows drawn
    ``block`` at a time: with ``block=3``, seven steps use rows 0-2, 3-5 and 6 of three blocks."""
    policy, theta, _, obs = softmax_pair(9)
    act = policy.actor(theta, np.random.default_rng(5), block=3)
    reference = np.random.default_rng(5)
    noise = np.concatenate([reference.gumbel(size=(3, 3)) for _ in range(3)])
    logits = policy.dist(theta, obs).numpy()  # log-softmax: logits up to a per-state constant
    draws = [int(act(s)) for s in obs.numpy()[:7]]
    assert draws == [int(np.argmax(logits[i] + noise[i])) for i in range(7)]


@pytest.mark.parametrize("pair", [softmax_pair, gaussian_pair])
def test_batch_actor_plays_each_state_as_the_one_state_actor(pair) -> None:
    """The batch actor's actions for 20 states, in calls of 1, 3, 7 and 9 rows, equal the one-state
    actor's step by step, bit for bit: sub-envs and seeds sampled together change no action,
    and the noise is used row by row in order whatever the calls' sizes (blocks of 4 rows)."""
    policy, theta, _, obs = pair(11)
    states = obs.numpy() * 3.0
    kwargs = {"block": 4} if policy.discrete else {}
    one = policy.actor(theta, np.random.default_rng(2), **kwargs)
    expected = np.stack([one(s) for s in states])
    batch = policy.batch_actor(theta, np.random.default_rng(2), **kwargs)
    cuts = [0, 1, 4, 11, 20]
    got = np.concatenate([batch(states[a:b]) for a, b in itertools.pairwise(cuts)])
    assert np.array_equal(got, expected)


def test_weighted_sum_of_a_row_does_not_depend_on_the_other_rows() -> None:
    """Each row of ``weighted_sum`` equals that row alone, bit for bit, for batch sizes where
    BLAS's ``x @ w`` does not (its kernels block rows), and it equals ``x @ w`` to rounding;
    with each row's own weights (stacked) too, where a row's weights shared give its row."""
    rng = np.random.default_rng(0)
    for d, m in [(4, 2), (6, 3), (8, 10), (11, 4)]:
        w, x = rng.normal(size=(d, m)), rng.normal(size=(300, d))
        alone = np.concatenate([weighted_sum(x[i : i + 1], w) for i in range(len(x))])
        for n in (2, 3, 8, 17, 300):
            assert np.array_equal(weighted_sum(x[:n], w), alone[:n]), (d, m, n)
            assert np.array_equal(weighted_sum(x[:n], np.stack([w] * n)), alone[:n]), (d, m, n)
        np.testing.assert_allclose(weighted_sum(x, w), x @ w, rtol=1e-12, atol=1e-14)


def test_stacked_actors_play_each_run_as_its_own_actor() -> None:
    """Four runs' softmax actors stacked: calls with 0-7 rows per run (crossing one or two 3-row
    noise blocks) give each run exactly the actions of its own actor on its own rows, drawing
    exactly the blocks it draws; a used actor, a Gaussian one or another shape is not
    stacked."""
    policy, _, _, obs = softmax_pair(12)
    thetas = [
        torch.randn(policy.num_params, generator=torch.Generator().manual_seed(r)).double()
        for r in range(4)
    ]
    own = [policy.batch_actor(t, np.random.default_rng(r), block=3) for r, t in enumerate(thetas)]
    fresh = [policy.batch_actor(t, np.random.default_rng(r), block=3) for r, t in enumerate(thetas)]
    stacked = StackedGumbelActors.of(fresh)
    assert stacked is not None
    states = obs.numpy() * 2.0
    rng = np.random.default_rng(0)
    for _ in range(25):
        counts = rng.integers(0, 8, size=4)
        runs = np.repeat(np.arange(4), counts)
        bounds = np.searchsorted(runs, np.arange(5))
        for _ in range(2):  # the same runs again, as the sampler passes them while none changes
            rows = states[rng.integers(len(states), size=len(runs))]
            got = stacked(rows, runs, bounds)
            want = [own[m](rows[bounds[m] : bounds[m + 1]]) for m in range(4)]
            assert np.array_equal(got, np.concatenate(want))
    for a, b in zip(own, fresh, strict=True):
        assert a.rng.bit_generator.state == b.rng.bit_generator.state
    used = policy.batch_actor(thetas[0], np.random.default_rng(0))
    used(states[:1])
    unused = policy.batch_actor(thetas[1], np.random.default_rng(1))
    assert StackedGumbelActors.of([used, unused]) is None
    gauss, theta, _, _ = gaussian_pair(1)
    assert (
        StackedGumbelActors.of([gauss.batch_actor(theta, np.random.default_rng(0)), unused]) is None
    )
    other = LinearSoftmax(2, 3).batch_actor(torch.zeros(9).double(), np.random.default_rng(0))
    assert StackedGumbelActors.of([unused, other]) is None


def test_one_env_actor_refuses_several_states() -> None:
    act = SingleEnv(lambda obs: np.int64(1))
    assert act(np.zeros((1, 4))).tolist() == [1]
    with pytest.raises(ValueError) as many:
        act(np.zeros((3, 4)))
    assert str(many.value) == "this actor steps one sub-env at a time, got 3 states"


def test_linear_softmax_init_is_zero_or_a_seeded_normal_draw() -> None:
    zero = LinearSoftmax(4, 2)
    g = torch.Generator().manual_seed(3)
    assert np.array_equal(zero.init_params(g), np.zeros(10))
    assert torch.equal(g.get_state(), torch.Generator().manual_seed(3).get_state())  # no draw
    lazy = SeededGenerator(3)
    zero.init_params(lazy)
    assert lazy._made is None  # nothing drawn, so no torch generator made
    small = LinearSoftmax(4, 2, init_scale=0.01)
    a = small.init_params(torch.Generator().manual_seed(3))
    b = small.init_params(SeededGenerator(3))
    assert np.array_equal(a, b) and 0.001 < np.abs(a).mean() < 0.05
    draw = torch.randn(10, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    assert np.array_equal(a, (0.01 * draw).numpy())


def test_random_init_gives_distinct_sub_policies_and_a_uniform_gate() -> None:
    from hrl_trpo.core.hierarchy import make_hierarchy

    h = make_hierarchy(LinearSoftmax(4, 2, init_scale=0.01), 3, torch.Generator().manual_seed(0))
    assert not torch.equal(h.thetas[0], h.thetas[1]) and not torch.equal(h.thetas[1], h.thetas[2])
    assert torch.equal(h.phi, torch.zeros_like(h.phi))
    zero = make_hierarchy(LinearSoftmax(4, 2), 3, torch.Generator().manual_seed(0))
    assert all(torch.equal(t, torch.zeros_like(t)) for t in zero.thetas)
