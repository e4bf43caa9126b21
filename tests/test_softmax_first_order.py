"""PPO's closed-form linear-softmax step (hrl_trpo/core/softmax_first_order.py) against the
autograd reference it must equal to rounding (hrl_trpo/core/first_order.py): whole runs of
several batches, every objective option, WGPPI's earlier batches in both readings, and the
optimiser state carried between steps."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hrl_trpo.core.first_order import (
    FirstOrderSettings,
    Optimiser,
    first_order_step,
    objective_grad,
    past_batches,
)
from hrl_trpo.core.policies import GaussianMLP, LinearSoftmax
from hrl_trpo.core.softmax_first_order import applies, closed_form_step
from hrl_trpo.core.trust_region import make_policy_batch
from tests.test_first_order import settings as first_order_settings
from tests.test_trust_region import synthetic_case


def settings(objective: str, **kw) -> FirstOrderSettings:
    """test_first_order's settings with Adam and several minibatch passes by default."""
    return first_order_settings(
        objective, **{"optimiser": "adam", "lr": 0.01, "epochs": 3, "minibatch_size": 48, **kw}
    )


CASES = [
    settings("clip"),
    settings("clip", clip=0.05, lr=0.05),  # many ratios clipped
    settings("clip", entropy_coef=0.1, max_grad_norm=0.05),  # every step's gradient clipped
    settings("clip", optimiser="sgd", lr=0.2, minibatch_size=0, epochs=4),
    settings("kl_penalty"),
    settings("kl_penalty", entropy_coef=0.02, minibatch_size=100),
]


def batches(seeds=(1, 2, 3)):
    return [synthetic_case("softmax", seed=s, n=200) for s in seeds]


def assert_same_step(a, b) -> None:
    torch.testing.assert_close(a.theta, b.theta, rtol=1e-9, atol=1e-12)
    for name in ("objective_before", "objective_after", "kl", "grad_norm"):
        assert getattr(a, name) == pytest.approx(getattr(b, name), rel=1e-9, abs=1e-13), name
    assert a.gradient_steps == b.gradient_steps


@pytest.mark.parametrize("s", CASES, ids=lambda s: f"{s.objective}-{s.optimiser}-{s.lr}")
def test_a_run_of_closed_form_steps_is_the_autograd_run(s: FirstOrderSettings) -> None:
    """Three batches in turn from one theta, the optimiser's state and shuffle carried over,
    with the penalty coefficient > 0: every step's parameters and metrics agree."""
    theta_ref = theta_cf = synthetic_case("softmax", seed=1)[1]
    opt_ref, opt_cf = Optimiser(s.optimiser, s.lr), Optimiser(s.optimiser, s.lr)
    rng_ref, rng_cf = np.random.default_rng(5), np.random.default_rng(5)
    for policy, _, batch in batches():
        ref = first_order_step(policy, theta_ref, batch, s, opt_ref, rng_ref, kl_coef=0.7)
        cf = closed_form_step(theta_cf, batch, s, opt_cf, rng_cf, kl_coef=0.7)
        assert_same_step(cf, ref)
        theta_ref, theta_cf = ref.theta, cf.theta
    assert not torch.allclose(theta_ref, synthetic_case("softmax", seed=1)[1], atol=1e-3)


@pytest.mark.parametrize("reading", ["gradient", "surrogate"])
def test_wgppi_earlier_batches_enter_as_in_the_reference(reading: str) -> None:
    """Eq. 3.9's earlier batches, weighted, in either reading: the same step as autograd's."""
    s = settings("clip")
    cases = batches((4, 5, 6))
    policy, theta, current = cases[-1]
    grads = torch.stack([objective_grad(p, t, b, s, 0.0) for p, t, b in cases])
    weights = np.array([0.2, 0.3, 0.5])
    past = past_batches(weights, [b for _, _, b in cases], grads, reading)
    assert past is not None
    ref = first_order_step(policy, theta, current, s, Optimiser("adam", 0.01),
                           np.random.default_rng(0), past=past)  # fmt: skip
    cf = closed_form_step(theta, current, s, Optimiser("adam", 0.01), np.random.default_rng(0),
                          past=past)  # fmt: skip
    assert_same_step(cf, ref)


def test_a_real_cartpole_batch_at_zero_init(make_cartpole) -> None:
    """Alg. 1's first batch (theta = 0, A = Q, returns in the tens): the default PPO step."""
    from tests.test_trust_region import cartpole_case

    policy, theta, batch = cartpole_case(make_cartpole)
    s = settings("clip", lr=3e-4, epochs=10, minibatch_size=64)
    ref = first_order_step(policy, theta, batch, s, Optimiser("adam", 3e-4),
                           np.random.default_rng(1))  # fmt: skip
    cf = closed_form_step(theta, batch, s, Optimiser("adam", 3e-4), np.random.default_rng(1))
    assert_same_step(cf, ref)
    assert cf.gradient_steps == 10 * -(-batch.size // 64)


def test_the_closed_form_serves_ppo_of_the_linear_softmax_only() -> None:
    softmax, mlp = LinearSoftmax(4, 2), GaussianMLP(obs_dim=3, act_dim=2, hidden_units=4)
    assert applies(softmax, settings("clip")) and applies(softmax, settings("kl_penalty"))
    assert not applies(softmax, settings("reinforce"))
    assert not applies(mlp, settings("clip"))


def test_tied_ratios_split_the_gradient_as_torch_does() -> None:
    """At theta_old every ratio is 1: inside the clip, both sides of the minimum tie."""
    policy, theta, _ = synthetic_case("softmax", seed=9)
    g = torch.Generator().manual_seed(3)
    obs = torch.randn(64, 4, generator=g, dtype=torch.float64)
    actions = torch.multinomial(policy.dist(theta, obs).exp(), 1, generator=g).squeeze(-1)
    adv = torch.randn(64, generator=g, dtype=torch.float64)
    batch = make_policy_batch(policy, theta, obs, actions, adv)
    s = settings("clip", optimiser="sgd", lr=0.1, epochs=1, minibatch_size=0)
    ref = first_order_step(policy, theta, batch, s, Optimiser("sgd", 0.1), np.random.default_rng(0))
    cf = closed_form_step(theta, batch, s, Optimiser("sgd", 0.1), np.random.default_rng(0))
    assert_same_step(cf, ref)


def test_adams_state_from_an_autograd_step_carries_into_the_closed_form() -> None:
    """A run checkpointed with torch's Adam state (the autograd step) resumes in closed form:
    its second step is the autograd run's second step."""
    s = settings("clip")
    (policy, theta, first), (_, _, second) = batches((1, 2))
    opt_ref, opt_cf = Optimiser("adam", 0.01), Optimiser("adam", 0.01)
    rng_ref, rng_cf = np.random.default_rng(3), np.random.default_rng(3)
    one = first_order_step(policy, theta, first, s, opt_ref, rng_ref)
    first_order_step(policy, theta, first, s, opt_cf, rng_cf)  # torch's state in opt_cf
    ref = first_order_step(policy, one.theta, second, s, opt_ref, rng_ref)
    cf = closed_form_step(one.theta, second, s, opt_cf, rng_cf)
    assert_same_step(cf, ref)
