"""The hierarchical policy: mixture probabilities against brute force, gradients against finite
differences, pruning masks, and the two option actors."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.integrate import quad
from scipy.special import softmax

from hrl_trpo.core.hier_policy import (
    EpisodeStartOption,
    GatingSoftmax,
    StackedOptionActors,
    StepOption,
    mixture_log_prob,
)
from hrl_trpo.core.policies import GaussianMLP, LinearSoftmax, SingleEnv
from hrl_trpo.core.trust_region import fisher_vector_product, make_policy_batch, surrogate_grad


def random_case(alive=None, n: int = 64, seed: int = 0):
    """3 options over a 3-action linear softmax, random parameters and states."""
    g = torch.Generator().manual_seed(seed)
    gating = GatingSoftmax(obs_dim=4, n_options=3, alive=alive)
    sub = LinearSoftmax(obs_dim=4, n_actions=3)
    phi = torch.randn(gating.num_params, generator=g, dtype=torch.float64)
    thetas = [torch.randn(sub.num_params, generator=g, dtype=torch.float64) for _ in range(3)]
    obs = torch.randn(n, 4, generator=g, dtype=torch.float64)
    return gating, sub, phi, thetas, obs


def brute_force_mixture(phi, thetas, obs, alive) -> np.ndarray:
    """``sum_o pi(o|s) pi(.|s,o)`` with explicit softmaxes, dead options dropped, ``(N, A)``."""
    x = obs.numpy()
    gate_logits = x @ phi[:12].numpy().reshape(4, 3) + phi[12:].numpy()
    gate = softmax(np.where(alive, gate_logits, -np.inf), axis=1)
    subs = [softmax(x @ t[:12].numpy().reshape(4, 3) + t[12:].numpy(), axis=1) for t in thetas]
    return sum(gate[:, [o]] * subs[o] for o in range(3))


@pytest.mark.parametrize("alive", [None, [True, False, True]])
def test_mixture_matches_brute_force_and_sums_to_one(alive) -> None:
    gating, sub, phi, thetas, obs = random_case(alive)
    probs = torch.stack(
        [
            mixture_log_prob(gating, sub, phi, thetas, obs, torch.full((len(obs),), a)).exp()
            for a in range(3)
        ],
        dim=1,
    )
    np.testing.assert_allclose(probs.sum(1).numpy(), 1.0, atol=1e-12)
    expected = brute_force_mixture(phi, thetas, obs, gating.alive)
    np.testing.assert_allclose(probs.numpy(), expected, atol=1e-12)


def test_gaussian_mixture_density_integrates_to_one() -> None:
    g = torch.Generator().manual_seed(1)
    gating, sub = GatingSoftmax(2, 2), GaussianMLP(2, 1, hidden_units=3)
    phi = torch.randn(gating.num_params, generator=g, dtype=torch.float64)
    thetas = [sub.init_params(g) for _ in range(2)]
    obs = torch.tensor([[0.3, -0.7]], dtype=torch.float64)

    def density(a: float) -> float:
        act = torch.tensor([[a]], dtype=torch.float64)
        return float(mixture_log_prob(gating, sub, phi, thetas, obs, act).exp())

    assert quad(density, -12, 12, limit=200)[0] == pytest.approx(1.0, abs=1e-8)


@pytest.mark.parametrize("alive", [None, [False, True, True]])
def test_mixture_log_prob_gradient_matches_finite_differences(alive) -> None:
    gating, sub, phi, thetas, obs = random_case(alive, n=8)
    actions = torch.arange(8) % 3

    def f(phi_, t0, t1, t2):
        return mixture_log_prob(gating, sub, phi_, [t0, t1, t2], obs, actions)

    inputs = tuple(p.clone().requires_grad_(True) for p in (phi, *thetas))
    assert torch.autograd.gradcheck(f, inputs, eps=1e-6, atol=1e-7)


def test_dead_option_has_no_probability_gradient_or_curvature() -> None:
    gating, _, phi, _, obs = random_case([True, False, True])
    dist = gating.dist(phi, obs)
    assert torch.isfinite(dist).all() and (dist[:, 1].exp() == 0).all()
    assert torch.allclose(dist.exp().sum(1), torch.ones(len(obs), dtype=torch.float64))
    options = torch.tensor([0, 2] * (len(obs) // 2))
    batch = make_policy_batch(gating, phi, obs, options, torch.randn(len(obs), dtype=torch.float64))
    dead = gating.param_mask() == 0
    assert int(dead.sum()) == 4 + 1  # one weight per state dimension and one bias
    g = surrogate_grad(gating, phi, batch)
    assert (g[dead] == 0).all() and (g[~dead] != 0).all()
    hv = fisher_vector_product(gating, phi, batch)(torch.ones_like(phi))
    assert torch.isfinite(hv).all() and (hv[dead] == 0).all()
    assert float(gating.entropy(dist).min()) >= 0


def test_pruned_options_are_never_drawn_and_the_last_cannot_go() -> None:
    gating, _, phi, _, _ = random_case()
    pruned = gating.without([0, 2])
    assert pruned.n_alive == 1 and gating.n_alive == 3  # `without` is pure
    act = pruned.actor(phi, np.random.default_rng(0))
    draws = {int(act(np.random.default_rng(i).normal(size=4))) for i in range(200)}
    assert draws == {1}
    with pytest.raises(ValueError, match="at least one"):
        pruned.without([1])


def test_unpruned_gating_samples_its_softmax() -> None:
    gating, _, phi, _, _ = random_case()
    obs = np.array([0.5, -1.0, 0.2, 0.3])
    act = gating.actor(phi, np.random.default_rng(0))
    freq = np.bincount([int(act(obs)) for _ in range(20000)], minlength=3) / 20000
    expected = torch.softmax(torch.as_tensor(obs) @ phi[:12].view(4, 3) + phi[12:], 0).numpy()
    np.testing.assert_allclose(freq, expected, atol=0.015)


def constant(value: int):
    return lambda obs: np.int64(value)


def test_episode_start_option_draws_once_at_the_first_state() -> None:
    draws = []

    def choose(obs):
        draws.append(obs.copy())
        return np.int64(1)

    actor = EpisodeStartOption(choose, [constant(10), constant(11)])
    states = [np.array([float(i), 0.0]) for i in range(5)]
    assert [int(actor(s)) for s in states] == [11] * 5
    assert len(draws) == 1 and actor.option == 1
    np.testing.assert_array_equal(actor.state, [0.0, 0.0])
    states[0][:] = 7.0  # a caller reusing its observation buffer does not rewrite the choice
    np.testing.assert_array_equal(actor.state, [0.0, 0.0])


def test_step_option_draws_every_step_and_records_the_options() -> None:
    sequence = iter([0, 1, 1, 0, 1])
    actor = StepOption(lambda obs: np.int64(next(sequence)), [constant(10), constant(11)])
    assert [int(actor(np.zeros(2))) for _ in range(3)] == [10, 11, 11]
    np.testing.assert_array_equal(actor.take(), [0, 1, 1])
    assert [int(actor(np.zeros(2))) for _ in range(2)] == [10, 11]
    np.testing.assert_array_equal(actor.take(), [0, 1])
    assert actor.take().shape == (0,)


def test_step_option_plays_a_replaced_sub_policy_from_the_next_step() -> None:
    """Alg. 4 swaps in an updated sub-policy's actor mid-run; the actor keeps its own list."""
    subs = (constant(10), constant(11))
    actor = StepOption(constant(1), subs)
    assert int(actor(np.zeros(2))) == 11
    actor.subs[1] = constant(12)
    assert [int(actor(np.zeros(2))) for _ in range(2)] == [12, 12]
    assert int(subs[1](np.zeros(2))) == 11
    np.testing.assert_array_equal(actor.take(), [1, 1, 1])


def test_param_mask_is_a_float_mask_in_the_parameter_layout() -> None:
    """Weights ``(obs_dim, n_options)`` row-major, then the biases: 1.0 alive, 0.0 pruned."""
    mask = GatingSoftmax(obs_dim=2, n_options=3, alive=[True, False, True]).param_mask()
    expected = torch.tensor([1, 0, 1, 1, 0, 1, 1, 0, 1], dtype=torch.float64)
    torch.testing.assert_close(mask, expected, rtol=0, atol=0)  # dtype checked too
    full = GatingSoftmax(obs_dim=2, n_options=3).param_mask()
    torch.testing.assert_close(full, torch.ones(9, dtype=torch.float64), rtol=0, atol=0)


@pytest.mark.parametrize("alive", [None, [True, False, True]])
def test_mixture_log_prob_of_one_unbatched_state_is_the_batched_row(alive) -> None:
    gating, sub, phi, thetas, obs = random_case(alive, n=5)
    actions = torch.tensor([2, 0, 1, 1, 0])
    batched = mixture_log_prob(gating, sub, phi, thetas, obs, actions)
    for i in range(5):
        one = mixture_log_prob(gating, sub, phi, thetas, obs[i], actions[i])
        assert one.shape == () and float(one) == pytest.approx(float(batched[i]), rel=1e-12)


def test_option_actors_have_no_choice_before_their_first_step() -> None:
    episode_start = EpisodeStartOption(constant(0), [constant(10)])
    assert episode_start.option is None and episode_start.state is None
    step = StepOption(constant(0), [constant(10)])
    empty = step.take()
    assert empty.shape == (0,) and empty.dtype == np.int64  # concatenates with drawn options
    assert np.concatenate([empty, np.array([1, 0], dtype=np.int64)]).dtype == np.int64


@pytest.mark.parametrize("alive", [None, [True, False, True]])
def test_gating_actor_draws_its_noise_in_blocks_of_the_given_size(alive) -> None:
    """One step of an actor with ``block=2`` takes exactly two rows of Gumbel noise from the
    generator (a rebuilt actor on the same generator continues after that block)."""
    gating, _, phi, _, obs = random_case(alive)
    rng, reference = np.random.default_rng(4), np.random.default_rng(4)
    act = gating.actor(phi, rng, block=2)
    logits = obs[0].numpy() @ phi[:12].numpy().reshape(4, 3) + phi[12:].numpy()
    logits = np.where(gating.alive, logits, -np.inf)
    noise = reference.gumbel(size=(2, 3))
    assert int(act(obs[0].numpy())) == int(np.argmax(logits + noise[0]))
    assert rng.random() == reference.random()


def test_gating_alive_flags_may_be_zeros_and_ones() -> None:
    """``alive=[1, 0, 1]`` (e.g. a saved 0/1 array) is the same network as the booleans."""
    _, _, phi, _, obs = random_case()
    flags = GatingSoftmax(4, 3, alive=[True, False, True])
    ints = GatingSoftmax(4, 3, alive=np.array([1, 0, 1]))
    assert ints.alive.dtype == bool and ints.n_alive == 2
    torch.testing.assert_close(ints.dist(phi, obs), flags.dist(phi, obs), rtol=0, atol=0)
    torch.testing.assert_close(ints.param_mask(), flags.param_mask(), rtol=0, atol=0)
    act = ints.actor(phi, np.random.default_rng(0))
    assert {int(act(s)) for s in obs.numpy()} <= {0, 2}


def option_actors(kind, runs: int, block: int = 4, alive=None) -> list:
    """``runs`` hierarchical actors of ``kind`` over 3 options of a 3-action softmax, each run
    with its own parameters and generators (gating and sub-policies on separate streams)."""
    actors = []
    for r in range(runs):
        gating, sub, phi, thetas, _ = random_case(alive, seed=r)
        rng, option_rng = np.random.default_rng(r), np.random.default_rng(100 + r)
        subs = [sub.actor(t, rng, block) for t in thetas]
        actors.append(kind(gating.actor(phi, option_rng, block), subs))
    return actors


@pytest.mark.parametrize("kind", [EpisodeStartOption, StepOption])
def test_stacked_option_actors_play_what_each_run_plays_alone(kind) -> None:
    """Four runs' Alg. 3 or Alg. 4 actors stacked, the runs playing in changing subsets (noise
    blocks of 4 rows, crossed many times): every run gets its own actor's actions and options,
    also after a sub-policy's actor is replaced (Alg. 4's update) or the outer step's option
    is dropped (Alg. 3's discarded first episode), and draws exactly the same noise."""
    own, fresh = option_actors(kind, 4), option_actors(kind, 4)
    stacked = StackedOptionActors.of([SingleEnv(a) for a in fresh])
    assert stacked is not None
    states = random_case(n=200)[-1].numpy() * 3.0
    rng = np.random.default_rng(0)
    for step in range(60):
        runs = np.flatnonzero(rng.random(4) < 0.8)
        if not len(runs):
            continue
        rows = states[rng.integers(len(states), size=len(runs))]
        bounds = np.searchsorted(runs, np.arange(5))
        got = stacked(rows, runs, bounds)
        want = [int(own[r](row)) for r, row in zip(runs, rows, strict=True)]
        assert got.tolist() == want, step
        if step == 20:  # an update swaps in a new actor for sub-policy 1 / drops the option
            for r, (a, b) in enumerate(zip(own, fresh, strict=True)):
                if kind is StepOption:
                    _, sub, _, thetas, _ = random_case(seed=50 + r)
                    a.subs[1] = sub.actor(thetas[1], a.subs[0].batch.rng, 4)
                    b.subs[1] = sub.actor(thetas[1], b.subs[0].batch.rng, 4)
                else:
                    a.option = b.option = None
    for a, b in zip(own, fresh, strict=True):
        if kind is StepOption:
            np.testing.assert_array_equal(a.take(), b.take())
        else:
            assert a.option == b.option
        for x, y in zip((a.choose, *a.subs), (b.choose, *b.subs), strict=True):
            assert x.batch.rng.bit_generator.state == y.batch.rng.bit_generator.state


def test_only_one_sub_env_hierarchical_actors_of_one_kind_stack() -> None:
    alg3, alg4 = option_actors(EpisodeStartOption, 2), option_actors(StepOption, 2)
    assert StackedOptionActors.of([SingleEnv(alg3[0]), SingleEnv(alg4[0])]) is None
    assert StackedOptionActors.of([SingleEnv(alg4[0])]) is None  # one run: no stack
    assert StackedOptionActors.of([alg4[0], alg4[1]]) is None  # not one sub-env each
    gauss = GaussianMLP(obs_dim=4, act_dim=1)
    theta = gauss.init_params(torch.Generator().manual_seed(0))
    mlp = StepOption(alg4[0].choose, [gauss.actor(theta, np.random.default_rng(0))])
    assert StackedOptionActors.of([SingleEnv(mlp), SingleEnv(alg4[1])]) is None
    stacked = StackedOptionActors.of([SingleEnv(a) for a in alg4])
    with pytest.raises(ValueError, match="one sub-env each"):
        stacked(np.zeros((3, 4)), np.array([0, 0, 1]), np.array([0, 2, 3]))
