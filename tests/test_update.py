"""One TRPO update of one policy: its samples become float64 tensors of the right kinds, and
with WGPPI the step follows the weighted gradient, masked for pruned options."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hrl_trpo.core.distances import get_divergence, policy_distance
from hrl_trpo.core.hier_policy import GatingSoftmax
from hrl_trpo.core.policies import GaussianMLP, LinearSoftmax
from hrl_trpo.core.trust_region import surrogate_grad, trpo_step
from hrl_trpo.core.update import WGPPISettings, policy_batch, policy_update
from hrl_trpo.core.wgppi import GradientMemory
from hrl_trpo.learners.base import default_trust_region as region


def test_samples_become_float64_states_and_typed_actions() -> None:
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(20, 3)).astype(np.float32)
    softmax = LinearSoftmax(3, 2)
    theta = torch.zeros(softmax.num_params, dtype=torch.float64)
    batch = policy_batch(softmax, theta, obs, rng.integers(2, size=20).astype(np.int32), obs[:, 0])
    assert batch.obs.dtype == torch.float64 and batch.actions.dtype == torch.long
    assert batch.advantages.dtype == torch.float64
    gauss = GaussianMLP(3, 2, 4)
    phi = gauss.init_params(torch.Generator().manual_seed(0))
    actions = rng.normal(size=(20, 2)).astype(np.float32)
    batch = policy_batch(gauss, phi, obs, actions, obs[:, 0])
    assert batch.actions.dtype == torch.float64
    np.testing.assert_allclose(batch.actions.numpy(), actions, rtol=1e-7)


def test_a_masked_wgppi_step_follows_the_masked_weighted_gradient() -> None:
    """After pruning option 1 of 3, the gating step's gradient is ``mask * sum_j w_j g_j``
    (eq. 3.9 on the alive coordinates), not the current batch's plain gradient."""
    g = torch.Generator().manual_seed(1)
    gating = GatingSoftmax(3, 3)
    divergence = get_divergence("symmetric_kl", gating)
    settings = WGPPISettings(GradientMemory(5), 5.0, divergence)
    tr = region(0.01)
    phi0 = torch.zeros(gating.num_params, dtype=torch.float64)
    obs = torch.randn(60, 3, generator=g, dtype=torch.float64).numpy()
    q = (1 + obs[:, 0] ** 2) * (1 + np.arange(60) % 3)
    opts = np.arange(60) % 3
    first = policy_update(gating, phi0, obs, opts, q, tr, settings)
    pruned, live = gating.without([1]), opts != 1
    mask = pruned.param_mask()
    phi1 = first.step.theta
    second = policy_update(pruned, phi1, obs[live], opts[live], q[live], tr, settings, mask)
    b0 = policy_batch(gating, phi0, obs, opts, q)
    b1 = policy_batch(pruned, phi1, obs[live], opts[live], q[live])
    d = policy_distance(pruned, divergence, phi1, b1.obs, phi0, b0.obs)
    w = torch.softmax(torch.stack([-5.0 * d, torch.zeros((), dtype=torch.float64)]), 0)
    weighted = mask * (
        w[0] * surrogate_grad(gating, phi0, b0) + w[1] * surrogate_grad(pruned, phi1, b1)
    )
    expected = trpo_step(pruned, phi1, b1, tr, grad=weighted)
    plain = trpo_step(pruned, phi1, b1, tr)
    assert second.step.grad_norm == pytest.approx(float(weighted.norm()), rel=1e-12)
    assert second.step.grad_norm != pytest.approx(plain.grad_norm, rel=1e-6)
    torch.testing.assert_close(second.step.theta, expected.theta, rtol=0, atol=1e-12)
