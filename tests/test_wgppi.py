import math

import numpy as np
import pytest
import torch

from hrl_trpo.core import distances as D
from hrl_trpo.core.policies import GaussianMLP, LinearSoftmax
from hrl_trpo.core.trust_region import make_policy_batch, surrogate_grad, trpo_step
from hrl_trpo.core.wgppi import (
    GradientMemory,
    WeightedGradient,
    observe_and_weight,
    proximity_weights,
    wgppi_gradient,
)
from hrl_trpo.learners.base import default_trust_region as region

POLICIES = [LinearSoftmax(4, 2), GaussianMLP(3, 2)]


def pid(policy):
    return type(policy).__name__


def randn(*shape, seed):
    return torch.randn(*shape, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)


def tensors(entry):
    """A memory entry's parameters, gradient and states as tensors (they share its storage)."""
    return tuple(torch.from_numpy(x) for x in (entry.theta, entry.grad, entry.obs))


def filled_memory(policy, n_entries, capacity=50, step=0.05, seed=0):
    """A memory of a drifting policy: entry i sampled at theta_i with its own batch size."""
    memory = GradientMemory(capacity)
    theta = 0.3 * randn(policy.num_params, seed=seed)
    for i in range(n_entries):
        theta = theta + step * randn(policy.num_params, seed=seed + 1000 + i)
        obs = randn(5 + 7 * (i % 4), policy.obs_dim, seed=seed + 2000 + i)
        memory.append(theta, randn(policy.num_params, seed=seed + 3000 + i), obs)
    return memory


def test_fifo_keeps_exactly_capacity_entries_in_order():
    memory = GradientMemory(3)
    for i in range(5):
        memory.append(torch.full((2,), float(i)), torch.full((2,), 10.0 + i), torch.ones(i + 1, 4))
        assert len(memory) == min(i + 1, 3)
    assert memory.capacity == 3
    assert [float(e.theta[0]) for e in memory.entries] == [2.0, 3.0, 4.0]
    assert [float(e.grad[0]) for e in memory.entries] == [12.0, 13.0, 14.0]
    stacked = memory.stacked()
    assert stacked.thetas[:, 0].tolist() == [2.0, 3.0, 4.0]
    assert stacked.lengths.tolist() == [3, 4, 5]
    assert stacked.obs.shape == (3, 5, 4)
    assert torch.equal(stacked.obs[0, 3:], torch.zeros(2, 4, dtype=torch.float64))


def test_memory_rejects_bad_capacity_and_shapes():
    with pytest.raises(ValueError, match="capacity=0"):
        GradientMemory(0)
    memory = GradientMemory(2)
    with pytest.raises(ValueError, match="empty"):
        memory.stacked()
    with pytest.raises(ValueError, match="1-D"):
        memory.append(torch.zeros(3), torch.zeros(4), torch.zeros(2, 1))
    with pytest.raises(ValueError, match="non-empty"):
        memory.append(torch.zeros(3), torch.zeros(3), torch.zeros(0, 1))
    memory.append(torch.zeros(3), torch.zeros(3), torch.zeros(2, 1))
    with pytest.raises(ValueError, match="do not match"):
        memory.append(torch.zeros(3), torch.zeros(3), torch.zeros(2, 5))


@pytest.mark.parametrize("policy", POLICIES, ids=pid)
def test_infinite_beta_gives_exactly_the_current_gradient(policy):
    memory = filled_memory(policy, 12)
    result = wgppi_gradient(policy, memory, math.inf)
    assert torch.equal(result.grad, tensors(memory.entries[-1])[1])
    assert torch.equal(result.weights, torch.eye(12, dtype=torch.float64)[-1])


@pytest.mark.parametrize("policy", POLICIES, ids=pid)
def test_memory_of_one_gives_exactly_the_current_gradient(policy):
    memory = GradientMemory(1)
    for i in range(3):
        obs = randn(10, policy.obs_dim, seed=i)
        memory.append(
            randn(policy.num_params, seed=10 + i), randn(policy.num_params, seed=20 + i), obs
        )
    result = wgppi_gradient(policy, memory, 500.0)
    assert torch.equal(result.grad, tensors(memory.entries[0])[1])
    assert result.metrics()["wgppi_current_weight"] == 1.0


def test_infinite_beta_gives_exactly_the_vanilla_trpo_update():
    policy = LinearSoftmax(4, 2)
    memory = filled_memory(policy, 6)
    theta = tensors(memory.entries[-1])[0] + 0.05 * randn(10, seed=4)
    obs = randn(40, 4, seed=5)
    actions = torch.randint(0, 2, (40,), generator=torch.Generator().manual_seed(6))
    batch = make_policy_batch(policy, theta, obs, actions, randn(40, seed=7).abs())
    memory.append(theta, surrogate_grad(policy, theta, batch), obs)
    tr = region(0.01)
    vanilla = trpo_step(policy, theta, batch, tr)
    weighted = trpo_step(
        policy, theta, batch, tr, grad=wgppi_gradient(policy, memory, math.inf).grad
    )
    assert vanilla.accepted
    assert torch.equal(weighted.theta, vanilla.theta)


@pytest.mark.parametrize("policy", POLICIES, ids=pid)
def test_identical_entries_get_equal_weights(policy):
    memory = filled_memory(policy, 4)
    twin = memory.entries[1]
    memory.append(twin.theta, twin.grad, twin.obs)
    current = filled_memory(policy, 1, seed=9).entries[0]
    memory.append(current.theta, current.grad, current.obs)
    result = wgppi_gradient(policy, memory, 50.0)
    assert torch.equal(result.weights[1], result.weights[4])
    assert torch.equal(result.distances[1], result.distances[4])
    assert not torch.equal(result.weights[1], result.weights[2])


@pytest.mark.parametrize("policy", POLICIES, ids=pid)
def test_entries_at_the_current_parameters_share_its_weight(policy):
    """After rejected steps theta is unchanged: those batches are at distance exactly 0."""
    memory = filled_memory(policy, 3)
    theta = tensors(memory.entries[-1])[0]
    for i in range(2):
        obs = randn(8 + i, policy.obs_dim, seed=40 + i)
        memory.append(theta.clone(), randn(policy.num_params, seed=50 + i), obs)
    for beta in (500.0, math.inf):
        result = wgppi_gradient(policy, memory, beta)
        assert torch.equal(result.distances[2:], torch.zeros(3, dtype=torch.float64))
        assert torch.equal(result.weights[2:], result.weights[-1].expand(3))
    result = wgppi_gradient(policy, memory, math.inf)
    assert result.weights[:2].tolist() == [0.0, 0.0]
    expected = torch.stack([tensors(e)[1] for e in memory.entries[2:]]).mean(0)
    torch.testing.assert_close(result.grad, expected, rtol=1e-14, atol=1e-15)


@pytest.mark.parametrize("policy", POLICIES, ids=pid)
@pytest.mark.parametrize("beta", [0.0, 1.0, 500.0, math.inf])
def test_weights_sum_to_one_and_gradient_is_their_combination(policy, beta):
    memory = filled_memory(policy, 7, step=0.02)
    result = wgppi_gradient(policy, memory, beta)
    assert float(result.weights.sum()) == pytest.approx(1.0, abs=1e-14)
    assert (result.weights >= 0).all()
    grads = [tensors(e)[1] for e in memory.entries]
    expected = sum(float(w) * g for w, g in zip(result.weights, grads, strict=True))
    torch.testing.assert_close(result.grad, expected, rtol=1e-12, atol=1e-14)
    if beta == 0.0:
        torch.testing.assert_close(result.weights, torch.full((7,), 1 / 7, dtype=torch.float64))


@pytest.mark.parametrize(
    ("policy", "name"),
    [(p, n) for p in POLICIES for n in D.DIVERGENCES if not (p.discrete and n == "wasserstein2")],
    ids=lambda x: x if isinstance(x, str) else pid(x),
)
def test_distances_are_the_pairwise_policy_distances(policy, name):
    div = D.get_divergence(name, policy)
    memory = filled_memory(policy, 5)
    result = wgppi_gradient(policy, memory, 500.0, div)
    theta_n, _, obs_n = tensors(memory.entries[-1])
    expected = [
        float(D.policy_distance(policy, div, theta_n, obs_n, *tensors(e)[::2]))
        for e in memory.entries[:-1]
    ]
    np.testing.assert_allclose(result.distances[:-1].numpy(), expected, rtol=1e-12)
    assert float(result.distances[-1]) == 0.0
    logits = -500.0 * np.array([*expected, 0.0])
    np.testing.assert_allclose(
        result.weights.numpy(), np.exp(logits) / np.exp(logits).sum(), rtol=1e-12
    )


def test_weights_and_stats_on_a_hand_computed_example():
    d = torch.tensor([0.002, 0.001, 0.0], dtype=torch.float64)
    w = proximity_weights(d, 500.0)
    z = math.exp(-1.0) + math.exp(-0.5) + 1.0
    expected = [math.exp(-1.0) / z, math.exp(-0.5) / z, 1.0 / z]
    np.testing.assert_allclose(w.numpy(), expected, rtol=1e-15)
    grads = torch.tensor([[1.0, 0.0], [0.0, 1.0], [2.0, 2.0]], dtype=torch.float64)
    result = WeightedGradient(w @ grads, w, d)
    stats = result.metrics()
    assert stats["wgppi_ess"] == pytest.approx(1.0 / sum(x * x for x in expected), rel=1e-14)
    assert stats["wgppi_current_weight"] == pytest.approx(1.0 / z, rel=1e-15)
    assert stats["wgppi_min_distance"] == 0.001
    assert stats["wgppi_mean_distance"] == pytest.approx(0.0015, rel=1e-15)
    assert stats["wgppi_memory"] == 3


def test_stats_of_a_single_entry():
    memory = GradientMemory(5)
    memory.append(torch.zeros(10), torch.ones(10), torch.ones(3, 4))
    stats = wgppi_gradient(LinearSoftmax(4, 2), memory, 500.0).metrics()
    assert stats["wgppi_ess"] == 1.0 and stats["wgppi_current_weight"] == 1.0
    assert math.isnan(stats["wgppi_min_distance"]) and math.isnan(stats["wgppi_mean_distance"])
    assert stats["wgppi_memory"] == 1


def test_infinite_beta_and_zero_distances_never_give_nan():
    d = torch.tensor([0.0, 0.3, 0.0, math.inf, math.nan], dtype=torch.float64)
    for beta in (0.0, 500.0, math.inf):
        w = proximity_weights(d, beta)
        assert torch.isfinite(w).all()
        assert w[3] == 0.0 and w[4] == 0.0
        assert w[0] == w[2]
    assert proximity_weights(d, math.inf).tolist() == [0.5, 0.0, 0.5, 0.0, 0.0]


def test_a_diverged_entry_gets_no_weight():
    policy = LinearSoftmax(4, 2)
    memory = filled_memory(policy, 2)
    memory.append(torch.full((10,), math.nan), torch.full((10,), math.nan), torch.ones(4, 4))
    current = filled_memory(policy, 1, seed=3).entries[0]
    memory.append(current.theta, current.grad, current.obs)
    result = wgppi_gradient(policy, memory, 500.0)
    assert float(result.weights[2]) == 0.0
    assert torch.isfinite(result.grad).all()


@pytest.mark.parametrize("beta", [-1.0, math.nan])
def test_bad_beta_is_rejected(beta):
    with pytest.raises(ValueError, match="beta"):
        proximity_weights(torch.zeros(2, dtype=torch.float64), beta)


def test_memory_stores_float64_whatever_it_is_given():
    """float32 parameters, gradient and states are stored, and stacked, as the policies'
    float64, with their values."""
    memory = GradientMemory(2)
    theta32, grad32 = torch.tensor([0.1, -0.2]), torch.tensor([1.3, 0.7])
    memory.append(theta32, grad32, torch.tensor([[0.3], [0.9]]))
    entry = memory.entries[-1]
    theta, grad, obs = tensors(entry)
    assert theta.dtype == grad.dtype == obs.dtype == torch.float64
    assert torch.equal(grad, grad32.double()) and torch.equal(theta, theta32.double())
    assert memory.stacked().grads.dtype == torch.float64


def test_empty_memory_error_wording():
    with pytest.raises(ValueError, match=r"^the gradient memory is empty$"):
        GradientMemory(1).stacked()


def test_a_non_finite_raw_gradient_is_never_stored():
    """The batch's gradient comes back as is (so the step rejects it), with NaN statistics, and
    the memory is left as it was."""
    policy = LinearSoftmax(4, 2)
    memory = filled_memory(policy, 3)
    before = memory.entries
    theta = tensors(memory.entries[-1])[0] + 0.05 * randn(10, seed=4)
    obs = randn(30, 4, seed=5)
    actions = torch.randint(0, 2, (30,), generator=torch.Generator().manual_seed(6))
    adv = randn(30, seed=7)
    adv[4] = math.inf
    batch = make_policy_batch(policy, theta, obs, actions, adv)
    weighted = observe_and_weight(policy, theta, batch, memory, 50.0)
    assert memory.entries == before
    assert not torch.isfinite(weighted.grad).all()
    stats = weighted.metrics()
    assert stats["wgppi_memory"] == 3
    assert all(math.isnan(v) for k, v in stats.items() if k != "wgppi_memory")
    step = trpo_step(policy, theta, batch, region(0.01), grad=weighted.grad)
    assert step.reason in ("nonfinite_surrogate", "nonfinite_gradient") and not step.accepted
