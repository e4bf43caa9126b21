"""The TRPO step against exact Hessians, a dense solver and a re-derived line search."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch.autograd.functional import hessian, jacobian

from hrl_trpo.core.policies import GaussianMLP, LinearSoftmax, Policy
from hrl_trpo.core.returns import discounted_returns
from hrl_trpo.core.step import TrustRegion
from hrl_trpo.core.step import conjugate_gradient as batch_cg
from hrl_trpo.core.trust_region import (
    PolicyBatch,
    fisher_vector_product,
    make_policy_batch,
    mean_kl,
    surrogate,
    surrogate_grad,
    trpo_step,
)
from hrl_trpo.envs.sampler import sample_episodes
from hrl_trpo.learners.base import default_trust_region as region

KINDS = ["softmax", "gaussian"]


def synthetic_case(
    kind: str, seed: int = 0, n: int = 256
) -> tuple[Policy, torch.Tensor, PolicyBatch]:
    """A random (not initial) theta, states, actions drawn from pi_theta and random advantages."""
    g = torch.Generator().manual_seed(seed)
    policy: Policy
    if kind == "softmax":
        policy = LinearSoftmax(obs_dim=4, n_actions=3)
    else:
        policy = GaussianMLP(obs_dim=3, act_dim=2, hidden_units=4)
    theta = 0.5 * torch.randn(policy.num_params, generator=g, dtype=torch.float64)
    obs = torch.randn(n, policy.obs_dim, generator=g, dtype=torch.float64)
    dist = policy.dist(theta, obs)
    if kind == "softmax":
        actions = torch.multinomial(dist.exp(), 1, generator=g).squeeze(-1)
    else:
        mean, log_std = policy.split(dist)
        actions = mean + log_std.exp() * torch.randn(mean.shape, generator=g, dtype=torch.float64)
    advantages = torch.randn(n, generator=g, dtype=torch.float64)
    return policy, theta, make_policy_batch(policy, theta, obs, actions, advantages)


def cartpole_case(make_cartpole, min_steps: int = 1000) -> tuple[Policy, torch.Tensor, PolicyBatch]:
    """A real first batch: zero-init softmax on CartPole-v0, A = Q (gamma 0.99), as in Alg. 1."""
    env = make_cartpole(0)
    policy = LinearSoftmax(obs_dim=4, n_actions=2)
    theta = torch.as_tensor(policy.init_params(torch.Generator().manual_seed(0)))  # autograd's
    episodes = sample_episodes(env, policy.actor(theta, np.random.default_rng(0)), min_steps)
    q = discounted_returns(episodes.rewards, episodes.lengths, 0.99)
    obs, actions = torch.as_tensor(episodes.obs), torch.as_tensor(episodes.actions)
    return policy, theta, make_policy_batch(policy, theta, obs, actions, torch.as_tensor(q))


def exact_kl_hessian(policy: Policy, theta: torch.Tensor, batch: PolicyBatch) -> torch.Tensor:
    return hessian(lambda t: mean_kl(policy, t, batch), theta, vectorize=True)


@pytest.mark.parametrize("kind", KINDS)
def test_fisher_vector_product_is_the_exact_kl_hessian_times_v(kind: str) -> None:
    policy, theta_old, batch = synthetic_case(kind)
    g = torch.Generator().manual_seed(1)
    theta_other = theta_old + 0.3 * torch.randn(theta_old.shape, generator=g, dtype=torch.float64)
    v = torch.randn(theta_old.shape, generator=g, dtype=torch.float64)
    for theta in (theta_old, theta_other):
        h = exact_kl_hessian(policy, theta, batch)
        fvp = fisher_vector_product(policy, theta, batch)
        torch.testing.assert_close(fvp(v), h @ v, rtol=1e-10, atol=1e-12)
        torch.testing.assert_close(fvp(2 * v), 2 * (h @ v), rtol=1e-10, atol=1e-12)
    assert not theta_old.requires_grad


@pytest.mark.parametrize("kind", KINDS)
def test_damping_adds_damping_times_v(kind: str) -> None:
    policy, theta, batch = synthetic_case(kind)
    v = torch.randn(theta.shape, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    plain = fisher_vector_product(policy, theta, batch)(v)
    damped = fisher_vector_product(policy, theta, batch, damping=0.3)(v)
    torch.testing.assert_close(damped - plain, 0.3 * v, rtol=1e-12, atol=1e-12)


def test_softmax_kl_hessian_at_theta_old_is_the_fisher_matrix() -> None:
    """``F = E_s sum_a pi(a|s) grad log pi grad log pi^T`` exactly, for the categorical policy."""
    policy, theta, batch = synthetic_case("softmax")
    p = policy.dist(theta, batch.obs).exp()
    grads = jacobian(lambda t: policy.dist(t, batch.obs), theta, vectorize=True)
    fisher = torch.einsum("sa,sap,saq->pq", p, grads, grads) / batch.size
    torch.testing.assert_close(exact_kl_hessian(policy, theta, batch), fisher)


@pytest.mark.parametrize("kind", KINDS)
def test_surrogate_and_gradient_at_theta_old(kind: str) -> None:
    """At ``theta_old`` the ratio is 1: ``L = mean A``, ``g = mean[grad log pi * A]`` (eq. 3.1)."""
    policy, theta, batch = synthetic_case(kind)
    torch.testing.assert_close(surrogate(policy, theta, batch), batch.advantages.mean())
    grads = jacobian(
        lambda t: policy.log_prob(policy.dist(t, batch.obs), batch.actions), theta, vectorize=True
    )
    expected = grads.T @ batch.advantages / batch.size
    torch.testing.assert_close(surrogate_grad(policy, theta, batch), expected)


def conjugate_gradient(
    avp, b: torch.Tensor, iters: int, residual_tol: float = 1e-10
) -> torch.Tensor:
    """:func:`hrl_trpo.core.step.conjugate_gradient` of one run, with torch's products."""

    def product(v: np.ndarray, rows: np.ndarray) -> np.ndarray:
        return avp(torch.from_numpy(v[0]).clone()).numpy()[None]

    def dot(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.array([float(torch.from_numpy(x[0]) @ torch.from_numpy(y[0]))])

    x = batch_cg(product, dot, b.numpy()[None], iters, residual_tol=residual_tol)
    return torch.from_numpy(x[0])


def spd_matrix(n: int, seed: int) -> torch.Tensor:
    """``Q diag(1..10) Q^T``: condition number 10, distinct eigenvalues."""
    g = torch.Generator().manual_seed(seed)
    q, _ = torch.linalg.qr(torch.randn(n, n, generator=g, dtype=torch.float64))
    return q @ torch.diag(torch.linspace(1.0, 10.0, n, dtype=torch.float64)) @ q.T


def test_conjugate_gradient_matches_a_dense_solve() -> None:
    a = spd_matrix(8, 0)
    b = torch.randn(8, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    exact = torch.linalg.solve(a, b)
    x = conjugate_gradient(lambda v: a @ v, b, iters=10)
    torch.testing.assert_close(x, exact, rtol=1e-5, atol=1e-6)


def test_conjugate_gradient_is_exact_after_n_iterations() -> None:
    a = spd_matrix(8, 2)
    b = torch.randn(8, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    exact = torch.linalg.solve(a, b)
    calls: list[torch.Tensor] = []

    def avp(v: torch.Tensor) -> torch.Tensor:
        calls.append(v)
        return a @ v

    x = conjugate_gradient(avp, b, iters=50, residual_tol=1e-28)
    assert len(calls) <= 8
    torch.testing.assert_close(x, exact, rtol=1e-10, atol=1e-12)
    short = conjugate_gradient(avp, b, iters=7, residual_tol=0.0)
    assert float(torch.linalg.vector_norm(short - exact)) > 1e-8


def test_conjugate_gradient_stops_at_a_residual_at_the_tolerance() -> None:
    """``r.r <= residual_tol`` stops CG before any product: a residual exactly at the tolerance
    leaves x = 0; just above it, CG takes its steps."""
    a = spd_matrix(4, 5)
    b = torch.tensor([3e-6, 4e-6, 0.0, 0.0], dtype=torch.float64)
    at = float(b @ b)
    calls: list[torch.Tensor] = []

    def avp(v: torch.Tensor) -> torch.Tensor:
        calls.append(v)
        return a @ v

    assert torch.equal(conjugate_gradient(avp, b, iters=5, residual_tol=at), torch.zeros(4))
    assert calls == []
    assert bool(conjugate_gradient(avp, b, iters=5, residual_tol=at * 0.999).abs().sum() > 0)
    assert len(calls) >= 1


def test_conjugate_gradient_stops_on_nonpositive_curvature() -> None:
    b = torch.ones(4, dtype=torch.float64)
    x = conjugate_gradient(lambda v: -v, b, 10)
    assert torch.equal(x, torch.zeros(4, dtype=torch.float64))
    assert torch.equal(
        conjugate_gradient(lambda v: v, torch.zeros(4, dtype=torch.float64), 10),
        torch.zeros(4, dtype=torch.float64),
    )
    flat = conjugate_gradient(torch.zeros_like, b, 10)  # zero curvature: stop, never divide by 0
    assert torch.equal(flat, torch.zeros(4, dtype=torch.float64))


def test_float32_gradients_and_advantages_are_taken_in_float64() -> None:
    """A float32 WGPPI gradient or advantage gives the float64 step."""
    policy, theta, batch = synthetic_case("softmax")
    tr = region(0.01)
    g = surrogate_grad(policy, theta, batch)
    reference = trpo_step(policy, theta, batch, tr, grad=g)
    single = trpo_step(policy, theta, batch, tr, grad=g.float())
    assert single.accepted and single.grad_norm == pytest.approx(reference.grad_norm, rel=1e-6)
    torch.testing.assert_close(single.theta, reference.theta, rtol=1e-5, atol=1e-7)
    low = make_policy_batch(policy, theta, batch.obs, batch.actions, batch.advantages.float())
    assert low.advantages.dtype == torch.float64


def accepted_case(make_cartpole, name: str) -> tuple[Policy, torch.Tensor, PolicyBatch]:
    return cartpole_case(make_cartpole) if name == "cartpole" else synthetic_case(name)


ACCEPTED = ["cartpole", *KINDS]


@pytest.mark.parametrize("case", ACCEPTED)
def test_accepted_step_respects_the_trust_region_and_improves(make_cartpole, case: str) -> None:
    policy, theta, batch = accepted_case(make_cartpole, case)
    theta_before = theta.clone()
    tr = region(0.01)
    result = trpo_step(policy, theta, batch, tr)
    assert result.accepted and result.reason == "accepted"
    assert torch.equal(theta, theta_before)
    assert not torch.equal(result.theta, theta)
    assert 0 < result.kl <= tr.delta
    assert result.kl == pytest.approx(float(mean_kl(policy, result.theta, batch)), rel=1e-12)
    assert result.surrogate_before == pytest.approx(
        float(surrogate(policy, theta, batch)), rel=1e-12
    )
    assert result.surrogate_after == pytest.approx(
        float(surrogate(policy, result.theta, batch)), rel=1e-12
    )
    assert result.surrogate_after > result.surrogate_before
    g = surrogate_grad(policy, theta, batch)
    assert result.grad_norm == pytest.approx(float(torch.linalg.vector_norm(g)), rel=1e-12)
    assert result.expected_improvement == pytest.approx(float(g @ (result.theta - theta)), rel=1e-9)
    assert result.metrics()["accepted"] is True


@pytest.mark.parametrize("case", ACCEPTED)
def test_maximal_step_has_quadratic_kl_delta(make_cartpole, case: str) -> None:
    """``0.5 beta^2 s^T F s = delta`` for the full step ``beta s`` (F: exact Hessian + damping)."""
    policy, theta, batch = accepted_case(make_cartpole, case)
    tr = region(0.01, cg_damping=1e-3)
    result = trpo_step(policy, theta, batch, tr)
    assert result.accepted
    full_step = (result.theta - theta) / tr.backtrack_ratio**result.backtracks
    f = exact_kl_hessian(policy, theta, batch) + tr.cg_damping * torch.eye(
        theta.numel(), dtype=torch.float64
    )
    assert float(0.5 * full_step @ f @ full_step) == pytest.approx(tr.delta, rel=1e-9)
    s = conjugate_gradient(lambda v: f @ v, surrogate_grad(policy, theta, batch), tr.cg_iters)
    assert result.step_size * tr.backtrack_ratio**-result.backtracks == pytest.approx(
        math.sqrt(2 * tr.delta / float(s @ f @ s)), rel=1e-9
    )


def test_cartpole_step_follows_the_natural_gradient(make_cartpole) -> None:
    """With 10 parameters and 10 CG iterations the direction is ``(F + damping I)^-1 g``."""
    policy, theta, batch = cartpole_case(make_cartpole)
    tr = region(0.01)
    result = trpo_step(policy, theta, batch, tr)
    f = exact_kl_hessian(policy, theta, batch) + tr.cg_damping * torch.eye(10, dtype=torch.float64)
    natural = torch.linalg.solve(f, surrogate_grad(policy, theta, batch))
    step = result.theta - theta
    cosine = float(
        step @ natural / (torch.linalg.vector_norm(step) * torch.linalg.vector_norm(natural))
    )
    assert cosine == pytest.approx(1.0, abs=1e-9)


def shrink_std_case() -> tuple[GaussianMLP, torch.Tensor, PolicyBatch]:
    """Advantages ``1 - z^2`` reward actions near the mean, so the step lowers the log-std; the
    exact KL ``u + exp(-2u)/2 - 1/2`` then exceeds its quadratic model ``u^2`` (cubic term), and
    the full step leaves the trust region."""
    g = torch.Generator().manual_seed(4)
    policy = GaussianMLP(obs_dim=3, act_dim=2, hidden_units=4)
    theta = 0.5 * torch.randn(policy.num_params, generator=g, dtype=torch.float64)
    obs = torch.randn(512, 3, generator=g, dtype=torch.float64)
    mean, log_std = policy.split(policy.dist(theta, obs))
    z = torch.randn(mean.shape, generator=g, dtype=torch.float64)
    actions = mean + log_std.exp() * z
    advantages = 1.0 - (z**2).mean(-1)
    return policy, theta, make_policy_batch(policy, theta, obs, actions, advantages)


def test_line_search_takes_the_first_acceptable_backtrack() -> None:
    policy, theta, batch = shrink_std_case()
    tr = region(0.1)
    g = surrogate_grad(policy, theta, batch)
    fvp = fisher_vector_product(policy, theta, batch, tr.cg_damping)
    s = conjugate_gradient(fvp, g, tr.cg_iters)
    full_step = math.sqrt(2 * tr.delta / float(s @ fvp(s))) * s
    before = surrogate(policy, theta, batch)
    candidates = [theta + tr.backtrack_ratio**k * full_step for k in range(tr.max_backtracks)]
    kls = [float(mean_kl(policy, c, batch)) for c in candidates]
    ok = [
        kl <= tr.delta and bool(surrogate(policy, c, batch) > before)
        for c, kl in zip(candidates, kls, strict=True)
    ]
    first = ok.index(True)
    assert first >= 1 and kls[0] > tr.delta, "the full step must violate the KL bound here"
    assert ok[first + 1], "a later backtrack is acceptable too, so 'first' is what is tested"
    result = trpo_step(policy, theta, batch, tr)
    assert result.accepted and result.backtracks == first
    torch.testing.assert_close(result.theta, candidates[first], rtol=1e-12, atol=1e-14)
    assert result.kl == pytest.approx(kls[first], rel=1e-12)
    assert result.kl <= tr.delta < kls[first - 1]


@pytest.mark.parametrize("ratio", [0.8, 0.5])
def test_line_search_tries_exactly_max_backtracks_points(ratio: float) -> None:
    """With the first acceptable point at index ``first``, ``max_backtracks = first`` must fail
    (points 0..first-1 only) and ``first + 1`` must take it; the ratio sets the tried points."""
    policy, theta, batch = shrink_std_case()
    found = trpo_step(policy, theta, batch, region(0.1, backtrack_ratio=ratio))
    first = found.backtracks
    assert found.accepted and first >= 1
    short = trpo_step(
        policy, theta, batch, region(0.1, backtrack_ratio=ratio, max_backtracks=first)
    )
    assert not short.accepted and short.reason == "line_search_failed"
    assert short.backtracks == first and torch.equal(short.theta, theta)
    # a failed search still reports the full step's expected improvement g . (beta s)
    assert short.expected_improvement == pytest.approx(
        found.expected_improvement / ratio**first, rel=1e-12
    )
    exact = trpo_step(
        policy,
        theta,
        batch,
        region(0.1, backtrack_ratio=ratio, max_backtracks=first + 1),
    )
    assert exact.accepted and exact.backtracks == first
    torch.testing.assert_close(exact.theta, found.theta, rtol=0, atol=0)
    g = surrogate_grad(policy, theta, batch)
    fvp = fisher_vector_product(policy, theta, batch, 1e-5)
    s = conjugate_gradient(fvp, g, 10)
    beta = math.sqrt(2 * 0.1 / float(s @ fvp(s)))
    assert found.step_size == pytest.approx(beta * ratio**first, rel=1e-12)
    torch.testing.assert_close(found.theta, theta + beta * ratio**first * s, rtol=1e-12, atol=1e-14)


def test_step_settings_reach_the_step(make_cartpole) -> None:
    """delta scales the maximal step as sqrt(delta); cg_iters and cg_damping change the
    direction (one CG iteration is the plain gradient direction)."""
    policy, theta, batch = cartpole_case(make_cartpole)
    base = trpo_step(policy, theta, batch, region(0.01))
    quarter = trpo_step(policy, theta, batch, region(0.0025))
    assert base.backtracks == quarter.backtracks == 0
    assert quarter.step_size == pytest.approx(base.step_size / 2, rel=1e-9)
    one = trpo_step(policy, theta, batch, region(0.01, cg_iters=1))
    g = surrogate_grad(policy, theta, batch)
    direction = one.theta - theta
    cosine = float(direction @ g / (direction.norm() * g.norm()))
    assert cosine == pytest.approx(1.0, abs=1e-12)
    assert float((base.theta - theta) @ g / ((base.theta - theta).norm() * g.norm())) < 0.999
    damped = trpo_step(policy, theta, batch, region(0.01, cg_damping=10.0))
    assert not torch.allclose(damped.theta, base.theta, rtol=1e-6, atol=0)


def bad_advantages(value: float) -> tuple[Policy, torch.Tensor, PolicyBatch]:
    policy, theta, batch = synthetic_case("softmax")
    advantages = batch.advantages.clone()
    advantages[7] = value
    if value == 0.0:
        advantages.zero_()
    return policy, theta, make_policy_batch(policy, theta, batch.obs, batch.actions, advantages)


def forced_failure(
    name: str,
) -> tuple[Policy, torch.Tensor, PolicyBatch, TrustRegion, torch.Tensor | None]:
    tr = region(0.01)
    if name == "zero_advantages":
        return (*bad_advantages(0.0), tr, None)
    if name == "nan_advantage":
        return (*bad_advantages(math.nan), tr, None)
    if name == "inf_advantage":
        return (*bad_advantages(math.inf), tr, None)
    policy, theta, batch = synthetic_case("gaussian")
    g = surrogate_grad(policy, theta, batch)
    if name == "inf_grad":
        g[3] = math.inf
        return policy, theta, batch, tr, g
    if name == "nan_grad":
        g[0] = math.nan
        return policy, theta, batch, tr, g
    if name == "descent_grad":
        return policy, theta, batch, tr, -g
    if name == "tiny_delta":
        return policy, theta, batch, region(1e-300), None
    if name == "negative_curvature":
        return policy, theta, batch, region(0.01, cg_damping=-1e6), None
    raise ValueError(name)


FAILURES = {
    "zero_advantages": "zero_gradient",
    "nan_advantage": "nonfinite_surrogate",
    "inf_advantage": "nonfinite_surrogate",
    "inf_grad": "nonfinite_gradient",
    "nan_grad": "nonfinite_gradient",
    "descent_grad": "line_search_failed",
    "tiny_delta": "line_search_failed",
    "negative_curvature": "nonpositive_curvature",
}


@pytest.mark.parametrize("name", FAILURES)
def test_forced_failure_leaves_theta_bit_identical(name: str) -> None:
    policy, theta, batch, tr, grad = forced_failure(name)
    raw = theta.numpy().tobytes()
    result = trpo_step(policy, theta, batch, tr, grad=grad)
    assert not result.accepted
    assert result.reason == FAILURES[name]
    assert torch.equal(result.theta, theta)
    assert result.theta.numpy().tobytes() == raw == theta.numpy().tobytes()
    assert result.theta.data_ptr() == theta.data_ptr()
    assert result.kl == 0.0 and result.step_size == 0.0
    assert result.surrogate_after == result.surrogate_before or math.isnan(result.surrogate_before)
    if result.reason != "line_search_failed":  # rejected before any step was tried
        assert result.backtracks == 0 and result.expected_improvement == 0.0


@pytest.mark.parametrize("kind", KINDS)
def test_mean_kl_is_old_to_new_as_in_eq_2_11(kind: str) -> None:
    """The trust region bounds KL(pi_old || pi_theta), not the reverse (they differ here)."""
    policy, theta, batch = synthetic_case(kind)
    new = theta + 0.3 * torch.randn(
        theta.shape, generator=torch.Generator().manual_seed(1), dtype=torch.float64
    )
    new_dist = policy.dist(new, batch.obs)
    if kind == "softmax":
        old_d = torch.distributions.Categorical(logits=batch.dist_old)
        new_d = torch.distributions.Categorical(logits=new_dist)
        forward = torch.distributions.kl_divergence(old_d, new_d)
        backward = torch.distributions.kl_divergence(new_d, old_d)
    else:
        (mo, lo), (mn, ln) = policy.split(batch.dist_old), policy.split(new_dist)
        old_d, new_d = (
            torch.distributions.Normal(mo, lo.exp()),
            torch.distributions.Normal(mn, ln.exp()),
        )
        forward = torch.distributions.kl_divergence(old_d, new_d).sum(-1)
        backward = torch.distributions.kl_divergence(new_d, old_d).sum(-1)
    kl = mean_kl(policy, new, batch)
    torch.testing.assert_close(kl, forward.mean())
    assert not torch.isclose(kl, backward.mean(), rtol=1e-3)
