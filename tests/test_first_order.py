"""The first-order steps (hrl_trpo/core/first_order.py) against what they must equal: plain
gradient ascent on the TRPO surrogate's gradient (eq. 3.1), torch's own optimiser run without
a break, and the clip's and the penalty's defining properties (eqs. 2.14, 2.15); WGPPI's earlier
batches in a step (eqs. 3.8-3.9) as each reading defines them."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from hrl_trpo.core.first_order import (
    FirstOrderSettings,
    Optimiser,
    adapt_kl_coef,
    first_order_step,
    minibatches,
    objective,
    objective_grad,
    past_batches,
)
from hrl_trpo.core.trust_region import mean_kl, surrogate_grad
from tests.test_trust_region import KINDS, synthetic_case


def settings(objective: str, **kw) -> FirstOrderSettings:
    base = dict(optimiser="sgd", lr=0.05, epochs=1, minibatch_size=0, max_grad_norm=0.0,
                entropy_coef=0.0, clip=0.2, kl_target=0.01)  # fmt: skip
    return FirstOrderSettings(objective=objective, **{**base, **kw})


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("objective_name", ["reinforce", "clip", "kl_penalty"])
def test_one_full_batch_sgd_step_is_gradient_ascent_on_eq_3_1(kind, objective_name) -> None:
    policy, theta, batch = synthetic_case(kind, seed=3)
    step = first_order_step(
        policy, theta, batch, settings(objective_name), Optimiser("sgd", 0.05),
        np.random.default_rng(0), kl_coef=0.7,
    )  # fmt: skip
    g = surrogate_grad(policy, theta, batch)  # at theta_old: r = 1, no clip, KL's gradient 0
    torch.testing.assert_close(step.theta, theta + 0.05 * g, rtol=1e-12, atol=1e-14)
    assert step.gradient_steps == 1 and step.grad_norm == pytest.approx(float(g.norm()), 1e-12)
    assert step.kl == pytest.approx(float(mean_kl(policy, step.theta, batch)), 1e-12)
    assert step.kl > 0 and step.objective_after > step.objective_before  # a small ascent step


def test_the_penalty_without_its_coefficient_is_the_unclipped_ratio() -> None:
    policy, theta, batch = synthetic_case("softmax", seed=5)
    rows = torch.arange(batch.size)
    far = theta + 0.3 * torch.randn(theta.shape, generator=torch.Generator().manual_seed(1),
                                    dtype=theta.dtype)  # fmt: skip
    unclipped = objective(policy, far, batch, rows, settings("clip", clip=1e300), 0.0)
    penalised = objective(policy, far, batch, rows, settings("kl_penalty"), 0.0)
    assert float(unclipped) == float(penalised)
    more = objective(policy, far, batch, rows, settings("kl_penalty"), 2.0)
    kl = float(mean_kl(policy, far, batch))
    assert float(more) == pytest.approx(float(penalised) - 2.0 * kl, rel=1e-12) and kl > 0


def test_the_clip_takes_the_pessimistic_term_and_stops_the_gradient_past_it() -> None:
    policy, theta, batch = synthetic_case("softmax", seed=7, n=512)
    rows, eps = torch.arange(batch.size), 0.2
    far = (theta + 2.0 * surrogate_grad(policy, theta, batch)).requires_grad_(True)
    value = objective(policy, far, batch, rows, settings("clip", clip=eps), 0.0)
    with torch.no_grad():
        logp = policy.log_prob(policy.dist(far, batch.obs), batch.actions)
        r, adv = torch.exp(logp - batch.logp_old), batch.advantages
        expected = torch.minimum(r * adv, r.clamp(1 - eps, 1 + eps) * adv).mean()
    assert float(value.detach()) == pytest.approx(float(expected), rel=1e-12)
    assert float(value.detach()) <= float((r * adv).mean())  # a lower bound of the unclipped
    (grad,) = torch.autograd.grad(value, far)
    past = ((r > 1 + eps) & (adv > 0)) | ((r < 1 - eps) & (adv < 0))  # clipped: no gradient
    assert 0 < int(past.sum()) < batch.size
    inside = ~past
    mask = torch.zeros(batch.size, dtype=torch.bool)
    mask[inside] = True
    only_inside = objective(policy, far, batch, torch.nonzero(mask).squeeze(1),
                            settings("clip", clip=1e300), 0.0)  # fmt: skip
    (grad_inside,) = torch.autograd.grad(only_inside * int(inside.sum()) / batch.size, far)
    torch.testing.assert_close(grad, grad_inside, rtol=1e-10, atol=1e-12)


def test_adam_carries_its_moments_from_step_to_step() -> None:
    """Two steps, each with a fresh torch optimiser in the kept state, equal one torch Adam
    stepping twice without a break."""
    policy, theta, batch = synthetic_case("gaussian", seed=2)
    kept = Optimiser("adam", 0.01)
    s = settings("reinforce", optimiser="adam", lr=0.01)
    rng = np.random.default_rng(0)
    first = first_order_step(policy, theta, batch, s, kept, rng)
    second = first_order_step(policy, first.theta, batch, s, kept, rng)
    param = theta.clone().requires_grad_(True)
    opt = torch.optim.Adam([param], lr=0.01)
    for _ in range(2):
        opt.zero_grad()
        (-objective(policy, param, batch, torch.arange(batch.size), s, 0.0)).backward()
        opt.step()
    assert torch.equal(second.theta, param.detach())
    fresh = first_order_step(policy, first.theta, batch, s, Optimiser("adam", 0.01), rng)
    assert not torch.equal(fresh.theta, second.theta)  # without the moments: another step


def test_minibatches_cover_each_state_once_a_pass() -> None:
    rng = np.random.default_rng(4)
    parts = minibatches(10, 4, rng)
    assert [len(p) for p in parts] == [4, 4, 2]
    assert sorted(torch.cat(parts).tolist()) == list(range(10))
    assert torch.cat(parts).tolist() != list(range(10))  # shuffled
    assert [p.tolist() for p in minibatches(5, 0, rng)] == [list(range(5))]
    assert [p.tolist() for p in minibatches(5, 9, rng)] == [list(range(5))]


def test_many_epochs_of_minibatches_and_grad_clipping() -> None:
    policy, theta, batch = synthetic_case("softmax", seed=9, n=300)
    s = settings("clip", optimiser="adam", lr=0.01, epochs=4, minibatch_size=64, max_grad_norm=0.5)
    step = first_order_step(policy, theta, batch, s, Optimiser("adam", 0.01),
                            np.random.default_rng(1))  # fmt: skip
    assert step.gradient_steps == 4 * math.ceil(300 / 64)
    assert step.objective_after > step.objective_before and math.isfinite(step.kl)
    assert float((step.theta - theta).abs().max()) > 0


def test_the_penalty_adapts_by_halves_and_doubles() -> None:
    assert adapt_kl_coef(1.0, 0.001, 0.01) == 0.5
    assert adapt_kl_coef(1.0, 0.02, 0.01) == 2.0
    assert adapt_kl_coef(1.0, 0.01, 0.01) == 1.0
    assert adapt_kl_coef(1.0, 0.01 / 1.5, 0.01) == 1.0 and adapt_kl_coef(1.0, 0.015, 0.01) == 1.0


def test_an_unknown_optimiser_is_named() -> None:
    with pytest.raises(ValueError, match="'rmsprop'"):
        Optimiser("rmsprop", 0.1)


def earlier_batches(kind: str):
    """A current batch and two earlier ones of the same policy, each at its own theta."""
    policy, theta, batch = synthetic_case(kind, seed=11)
    earlier = [synthetic_case(kind, seed=s)[1:] for s in (12, 13)]
    return policy, theta, batch, earlier


def sgd_step(policy, theta, batch, s, past) -> torch.Tensor:
    kept = Optimiser("sgd", s.lr)
    rng = np.random.default_rng(0)
    return first_order_step(policy, theta, batch, s, kept, rng, 0.0, past).theta


def test_the_current_batch_alone_is_the_plain_step() -> None:
    """Memory 1 (weights [1]) and beta = inf (all weight at distance 0) leave no earlier term."""
    grads = torch.zeros(3, 5, dtype=torch.float64)
    for weights in ([1.0], [0.0, 0.0, 1.0]):
        w = np.array(weights)
        assert past_batches(w, [], grads[: len(w)], "gradient") is None
        assert past_batches(w, [], grads[: len(w)], "surrogate") is None
    assert past_batches(np.array([0.5, 0.0, 0.5]), [], grads, "gradient").current == 0.5


@pytest.mark.parametrize("kind", KINDS)
def test_the_gradient_reading_steps_along_eq_3_9s_weighted_gradient(kind) -> None:
    """One full-batch SGD step: theta + lr sum_j w_j g_j, each g_j batch j's gradient at its
    own theta_j (Alg. 2's raw gradients); a batch of weight 0 adds nothing."""
    policy, theta, batch, earlier = earlier_batches(kind)
    s = settings("reinforce")
    g = [objective_grad(policy, t, b, s, 0.0) for t, b in earlier]
    g_n = objective_grad(policy, theta, batch, s, 0.0)
    weights = np.array([0.2, 0.0, 0.8])
    past = past_batches(weights, [b for _, b in earlier] + [batch], torch.stack([*g, g_n]),
                        "gradient")  # fmt: skip
    expected = theta + 0.05 * (0.2 * g[0] + 0.8 * g_n)
    torch.testing.assert_close(sgd_step(policy, theta, batch, s, past), expected,
                               rtol=1e-12, atol=1e-14)  # fmt: skip
    raw = surrogate_grad(policy, theta, batch)  # eq. 3.1 at theta_old: the raw gradient
    bonus = settings("clip", entropy_coef=0.5)  # the stored gradient leaves the bonus out
    for got in (g_n, objective_grad(policy, theta, batch, bonus, 0.0)):
        torch.testing.assert_close(got, raw, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("objective_name", ["reinforce", "clip"])
def test_the_surrogate_reading_weights_each_batchs_own_objective(kind, objective_name) -> None:
    """The earlier batches' term is sum_j w_j L_j(theta), L_j batch j's mean ratio term
    (clipped for PPO) with its own pi_old: its value and gradient at a theta far from every
    theta_j; at theta_j itself, L_j's gradient is batch j's raw gradient."""
    policy, theta, batch, earlier = earlier_batches(kind)
    s = settings(objective_name)
    ratio = settings("kl_penalty") if objective_name == "reinforce" else s  # r A, or the clip
    weights = np.array([0.3, 0.1, 0.6])
    batches = [b for _, b in earlier] + [batch]
    past = past_batches(weights, batches, torch.zeros(3, theta.numel()), "surrogate")
    param = theta.clone().requires_grad_(True)
    term = past.term(policy, param, s, 0.0)
    rows = [torch.arange(b.size) for b in batches]
    parts = [w * objective(policy, param, b, r, ratio, 0.0)
             for w, b, r in zip(weights[:2], batches[:2], rows[:2], strict=True)]  # fmt: skip
    assert float(term.detach()) == pytest.approx(float(sum(parts).detach()), rel=1e-12)
    (got,) = torch.autograd.grad(term, param)
    (want,) = torch.autograd.grad(sum(parts), param)
    torch.testing.assert_close(got, want, rtol=1e-10, atol=1e-13)
    theta_j, batch_j = earlier[0]
    own = past_batches(np.array([1.0, 0.0]), [batch_j, batch], torch.zeros(2, 1), "surrogate")
    at_j = theta_j.clone().requires_grad_(True)
    (g_j,) = torch.autograd.grad(own.term(policy, at_j, s, 0.0), at_j)
    torch.testing.assert_close(
        g_j, surrogate_grad(policy, theta_j, batch_j), rtol=1e-10, atol=1e-13
    )
