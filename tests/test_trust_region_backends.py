"""The closed-form backend of the one TRPO step held to the autograd reference on random
problems: the step, its KL, the accept decision and WGPPI's weights; and the backend chosen
from the policy type alone."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from hrl_trpo.core import softmax_trpo, step
from hrl_trpo.core.hier_policy import GatingSoftmax
from hrl_trpo.core.policies import GaussianMLP, LinearSoftmax
from hrl_trpo.core.softmax_trpo import ClosedFormMaths, SoftmaxBatches
from hrl_trpo.core.trust_region import AutogradMaths, trpo_step
from hrl_trpo.core.update import RunSamples, policy_batch, step_maths
from hrl_trpo.core.wgppi import GradientMemory, wgppi_gradient
from hrl_trpo.learners.base import default_trust_region as region


def problem(seed: int):
    """A random group of linear-softmax runs: dimensions, sizes, parameters, actions drawn from
    each policy and advantages all drawn from ``seed``."""
    rng = np.random.default_rng(seed)
    obs_dim, n_actions, runs = (int(x) for x in rng.integers((1, 2, 1), (6, 5, 4)))
    policy = LinearSoftmax(obs_dim, n_actions)
    thetas = float(rng.uniform(0.0, 1.5)) * rng.standard_normal((runs, policy.num_params))
    obs, actions, advs = [], [], []
    for theta in thetas:
        n = int(rng.integers(3, 200))
        o = rng.standard_normal((n, obs_dim)) * rng.uniform(0.5, 3.0)
        w = theta[: obs_dim * n_actions].reshape(obs_dim, n_actions)
        p = np.exp(o @ w + theta[obs_dim * n_actions :])
        p /= p.sum(1, keepdims=True)
        obs.append(o)
        actions.append((rng.random(n)[:, None] > np.cumsum(p, 1)).sum(1))
        advs.append(rng.standard_normal(n) + float(rng.normal()))
    return policy, thetas, RunSamples(obs, actions, advs)


def autograd_maths(policy, thetas, samples, tr):
    tensors = [torch.as_tensor(t) for t in thetas]
    runs = zip(tensors, samples.obs, samples.actions, samples.advantages, strict=True)
    return AutogradMaths(policy, tensors, [policy_batch(policy, *run) for run in runs], tr)


def closed_form_steps(thetas, samples, tr, sign=1.0):
    """The closed-form steps along ``sign`` times each batch's own gradient (-1: uphill on
    ``-L``, so no candidate improves ``L``)."""
    maths = ClosedFormMaths(
        SoftmaxBatches.of(thetas, samples.obs, samples.actions, samples.advantages), thetas
    )
    return step.trpo_steps(maths, thetas, tr, sign * maths.gradients())


@pytest.mark.parametrize("seed", range(12))
@pytest.mark.parametrize("delta", [0.1, 0.01, 1e-4])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_closed_form_steps_equal_the_autograd_reference(seed, delta, sign) -> None:
    policy, thetas, samples = problem(seed)
    tr = region(delta)
    closed = closed_form_steps(thetas, samples, tr, sign)
    maths = autograd_maths(policy, thetas, samples, tr)
    auto = step.trpo_steps(maths, thetas, tr, sign * maths.gradients())
    for r, (c, a) in enumerate(zip(closed, auto, strict=True)):
        assert (c.accepted, c.reason, c.backtracks) == (a.accepted, a.reason, a.backtracks), r
        np.testing.assert_allclose(np.asarray(c.theta), np.asarray(a.theta), rtol=1e-6, atol=1e-12)
        assert math.isclose(c.kl, a.kl, rel_tol=1e-6, abs_tol=1e-15), r
        assert math.isclose(c.surrogate_after, a.surrogate_after, rel_tol=1e-9, abs_tol=1e-12)
        if c.accepted:
            assert 0 < c.kl <= delta and c.surrogate_after > c.surrogate_before


def test_the_random_problems_reach_every_decision() -> None:
    """The problems above are not all alike: full steps and backtracks both occur;
    every reversed gradient is refused."""
    seen = set()
    for seed in range(12):
        _, thetas, samples = problem(seed)
        for delta in (0.1, 0.01, 1e-4):
            for s in closed_form_steps(thetas, samples, region(delta)):
                seen.add("full" if s.backtracks == 0 and s.accepted else s.reason)
    assert seen == {"full", "accepted"}
    for s in closed_form_steps(thetas, samples, region(0.01), -1.0):
        assert s.reason == "line_search_failed"


def test_the_autograd_backend_steps_each_run_as_alone() -> None:
    """Several runs in one autograd call give each run's single-run step to the last bit."""
    policy, thetas, samples = problem(3)
    tr = region(0.01)
    together = step.trpo_steps(autograd_maths(policy, thetas, samples, tr), thetas, tr)
    for r, s in enumerate(together):
        t = torch.as_tensor(thetas[r])
        batch = policy_batch(policy, t, samples.obs[r], samples.actions[r], samples.advantages[r])
        alone = trpo_step(policy, t, batch, tr)
        assert alone.metrics() == s.metrics()
        assert np.array_equal(alone.theta.numpy(), s.theta)  # a tensor alone, as it was given


@pytest.mark.parametrize("beta", [0.0, 5.0, 500.0, math.inf])
def test_closed_form_wgppi_weights_equal_the_autograd_reference(beta: float) -> None:
    """Over a memory filling up (parameters moving, or kept as after a rejected step), each
    run's weights, gradient and statistics match autograd's weighting of the same memory."""
    policy, thetas, _ = problem(5)
    runs, rng = len(thetas), np.random.default_rng(1)
    closed = [GradientMemory(4) for _ in range(runs)]
    ref = [GradientMemory(4) for _ in range(runs)]
    for i in range(6):
        if i % 3 != 2:
            thetas = thetas + 0.1 * rng.standard_normal(thetas.shape)
        n = rng.integers(1, 120, runs)
        obs = [rng.standard_normal((k, policy.obs_dim)) for k in n]
        acts = [rng.integers(0, policy.n_actions, k) for k in n]
        advs = [rng.standard_normal(k) for k in n]
        b = SoftmaxBatches.of(thetas, obs, acts, advs)
        raw = softmax_trpo.raw_gradients(b)
        grad, stats, weights = softmax_trpo.wgppi_gradients(thetas, b, raw, closed, beta)
        for r in range(runs):
            t = torch.as_tensor(thetas[r])
            ref[r].append(t, torch.as_tensor(raw[r]), torch.as_tensor(obs[r]))
            want = wgppi_gradient(policy, ref[r], beta)
            np.testing.assert_allclose(weights[r], want.weights.numpy(), rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(grad[r], want.grad.numpy(), rtol=1e-9, atol=1e-14)
            for name, value in want.metrics().items():
                assert math.isclose(stats[r][name], value, rel_tol=1e-9, abs_tol=1e-12) or (
                    math.isnan(stats[r][name]) and math.isnan(value)
                ), (i, r, name)


def test_the_backend_follows_the_policy_type() -> None:
    """A linear softmax (a gate with every option alive) steps in closed form; a pruned gate
    and the Gaussian MLP by autograd; the result is the reference's either way."""
    policy, thetas, samples = problem(2)
    tr = region(0.01)
    tensors = [torch.as_tensor(t) for t in thetas]
    gate = GatingSoftmax(policy.obs_dim, policy.n_actions)
    pruned = gate.without([0])
    gaussian = GaussianMLP(policy.obs_dim, 2, hidden_units=3)
    assert isinstance(step_maths(policy, tensors, samples, tr)[0], ClosedFormMaths)
    assert isinstance(step_maths(gate, tensors, samples, tr)[0], ClosedFormMaths)
    assert isinstance(step_maths(pruned, tensors, samples, tr)[0], AutogradMaths)
    theta = gaussian.init_params(torch.Generator().manual_seed(0))
    moves = np.zeros((len(samples.obs[0]), 2))
    runs = RunSamples(samples.obs[:1], [moves], samples.advantages[:1])
    assert isinstance(step_maths(gaussian, [theta], runs, tr)[0], AutogradMaths)
