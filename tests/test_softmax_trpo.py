"""The closed-form step of linear-softmax runs against the autograd step it replaces, and
each run's numbers independent of the runs it is grouped with."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch.autograd.functional import hessian

from hrl_trpo.core import softmax_trpo as closed_form
from hrl_trpo.core.policies import LinearSoftmax
from hrl_trpo.core.step import RESIDUAL_TOL
from hrl_trpo.core.trust_region import (
    fisher_vector_product,
    make_policy_batch,
    mean_kl,
    surrogate_grad,
    trpo_step,
)
from hrl_trpo.core.wgppi import GradientMemory, wgppi_gradient
from hrl_trpo.learners.base import default_trust_region as region


def case(seed: int, n: int, obs_dim: int = 4, n_actions: int = 3, scale: float = 0.5):
    """A random softmax policy, its states, actions drawn from it and random advantages."""
    rng = np.random.default_rng(seed)
    policy = LinearSoftmax(obs_dim, n_actions)
    theta = scale * rng.standard_normal(policy.num_params)
    obs = rng.standard_normal((n, obs_dim))
    logits = obs @ theta[: obs_dim * n_actions].reshape(obs_dim, n_actions)
    p = np.exp(logits + theta[obs_dim * n_actions :])
    p /= p.sum(1, keepdims=True)
    actions = (rng.random(n)[:, None] > np.cumsum(p, 1)).sum(1)
    return policy, theta, obs, actions, rng.standard_normal(n)


def batches(cases):
    thetas = np.stack([c[1] for c in cases])
    return thetas, closed_form.SoftmaxBatches.of(
        thetas, [c[2] for c in cases], [c[3] for c in cases], [c[4] for c in cases]
    )


def torch_batch(policy, theta, obs, actions, adv):
    return make_policy_batch(
        policy,
        torch.as_tensor(theta),
        torch.as_tensor(obs),
        torch.as_tensor(actions),
        torch.as_tensor(adv),
    )


CASES = [case(0, 37), case(1, 250), case(2, 5), case(3, 120)]


@pytest.mark.parametrize(
    "sizes",
    [
        [1],
        [closed_form.STATE_CHUNK],
        [closed_form.STATE_CHUNK + 1, 3],
        [2 * closed_form.STATE_CHUNK + 7, 1, closed_form.STATE_CHUNK, 40],
    ],
)
@pytest.mark.parametrize("blocked_from", [closed_form.BLOCKED_FROM, 0, 10**9])
def test_outer_means_add_each_run_s_states_in_order(sizes, blocked_from, monkeypatch) -> None:
    """The sums over states, blocked or by cumsum, are each run's prefix sums over its own
    states, bit for bit: the order of a plain cumsum, whatever the padding, block boundary or
    group size."""
    monkeypatch.setattr(closed_form, "BLOCKED_FROM", blocked_from)
    _, b = batches([case(10 + i, n) for i, n in enumerate(sizes)])
    rng = np.random.default_rng(0)
    dz = rng.standard_normal(b.prob_old.shape) * 10.0 ** rng.integers(-8, 8, b.prob_old.shape)
    got = closed_form._outer_mean(b, dz)
    for r, n in enumerate(sizes):
        products = b.feats[:, None, r, :n] * dz[None, :, r, :n]  # (D+1, A, n)
        want = np.cumsum(products, axis=-1)[..., -1] / n
        assert np.array_equal(got[r], want.reshape(-1)), r


def test_gradient_and_fisher_products_equal_autograd_and_the_exact_hessian() -> None:
    thetas, b = batches(CASES)
    v = np.random.default_rng(9).standard_normal(thetas.shape)
    grads = closed_form.raw_gradients(b)
    fv = closed_form.fisher_vector_products(b, v, damping=0.1)
    for r, (policy, theta, *data) in enumerate(CASES):
        tb = torch_batch(policy, theta, *data)
        t = torch.as_tensor(theta)
        np.testing.assert_allclose(grads[r], surrogate_grad(policy, t, tb).numpy(), atol=1e-13)
        auto = fisher_vector_product(policy, t, tb, damping=0.1)(torch.as_tensor(v[r]))
        np.testing.assert_allclose(fv[r], auto.numpy(), atol=1e-13)
        h = hessian(lambda th: mean_kl(policy, th, tb), t).numpy()  # noqa: B023
        np.testing.assert_allclose(fv[r], h @ v[r] + 0.1 * v[r], atol=1e-13)


@pytest.mark.parametrize("delta", [0.01, 1e-3, 1e-9])
def test_steps_equal_the_autograd_step(delta: float) -> None:
    """To 1e-6 relative: CG stops after 10 iterations, short of convergence on these
    ill-conditioned Fisher matrices, so rounding-level differences in the products grow."""
    tr = region(delta)
    thetas, b = batches(CASES)
    for r, (step, (policy, theta, *data)) in enumerate(
        zip(closed_form.trpo_steps(thetas, b, tr), CASES, strict=True)
    ):
        ref = trpo_step(policy, torch.as_tensor(theta), torch_batch(policy, theta, *data), tr)
        assert (step.accepted, step.reason, step.backtracks) == (
            ref.accepted,
            ref.reason,
            ref.backtracks,
        ), r
        np.testing.assert_allclose(np.asarray(step.theta), np.asarray(ref.theta), rtol=1e-6)
        for name, value in step.metrics().items():
            other = ref.metrics()[name]
            if isinstance(value, float):
                assert math.isclose(value, other, rel_tol=1e-6, abs_tol=1e-13), (r, name)
            else:
                assert value == other, (r, name)
        if step.accepted:
            assert step.kl <= delta


def test_rejections_match_the_autograd_step() -> None:
    policy, theta, obs, actions, adv = case(4, 30)
    tr = region(0.01)
    runs = [
        (theta, adv * 0.0, "zero_gradient"),
        (theta, np.where(np.arange(30) == 3, np.nan, adv), "nonfinite_surrogate"),
        (theta, adv, "accepted"),
    ]
    thetas = np.stack([r[0] for r in runs])
    b = closed_form.SoftmaxBatches.of(thetas, [obs] * 3, [actions] * 3, [r[1] for r in runs])
    grads = closed_form.raw_gradients(b)
    grads[2] = np.nan  # a non-finite gradient handed in (WGPPI's)
    steps = closed_form.trpo_steps(thetas, b, tr, grads)
    assert [s.reason for s in steps] == [
        "zero_gradient",
        "nonfinite_surrogate",
        "nonfinite_gradient",
    ]
    for step in steps:
        assert not step.accepted
        assert np.array_equal(np.asarray(step.theta), theta)
    tb = torch_batch(policy, theta, obs, actions, adv)
    ref = trpo_step(policy, torch.as_tensor(theta), tb, tr, grad=torch.full((15,), math.nan))
    assert ref.reason == "nonfinite_gradient"


@pytest.mark.parametrize("max_backtracks", [1, 2, 3])
def test_a_failed_line_search_keeps_theta_and_counts_every_backtrack(max_backtracks: int) -> None:
    """Every candidate fails, the full step's alone included (``max_backtracks=1``)."""
    policy, theta, obs, actions, adv = case(5, 40)
    tr = region(0.01, max_backtracks=max_backtracks)
    thetas, b = batches([(policy, theta, obs, actions, adv)])
    grads = -closed_form.raw_gradients(b)  # uphill on -L: no candidate improves L
    (step,) = closed_form.trpo_steps(thetas, b, tr, grads)
    ref = trpo_step(
        policy, torch.as_tensor(theta), torch_batch(policy, theta, obs, actions, adv), tr,
        grad=torch.as_tensor(grads[0]),
    )  # fmt: skip
    assert (step.reason, step.backtracks, ref.reason) == (
        "line_search_failed",
        max_backtracks,
        ref.reason,
    )
    assert np.array_equal(np.asarray(step.theta), theta)
    assert math.isclose(step.expected_improvement, ref.expected_improvement, rel_tol=1e-9)


def test_the_line_search_phases_change_no_step(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every candidate evaluated at once, or in the backend's phases (the full step, the first
    backtrack, the rest): the same steps bit for bit. In phases, a run whose step is the full
    one or the first backtrack has no later candidate evaluated."""
    tr = region(0.01)
    thetas, b = batches([case(40 + s, 60 + 17 * s, scale=0.5 + s) for s in range(8)])
    asked: list[int] = []  # candidates evaluated, per run asked
    evaluate = closed_form.ClosedFormMaths.evaluate

    def counted(self, rows: np.ndarray, candidates: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        asked.extend(len(rows) * [candidates.shape[1]])
        return evaluate(self, rows, candidates)

    monkeypatch.setattr(closed_form.ClosedFormMaths, "evaluate", counted)
    phased = closed_form.trpo_steps(thetas, b, tr)
    in_phases = sum(asked)
    monkeypatch.setattr(closed_form.ClosedFormMaths, "phases", (slice(None),))
    at_once = closed_form.trpo_steps(thetas, b, tr)
    for p, o in zip(phased, at_once, strict=True):
        assert np.array_equal(np.asarray(p.theta), np.asarray(o.theta))
        assert p.metrics() == o.metrics()
    ks = [s.backtracks for s in phased]  # a failed search counts every backtrack
    assert {0, 1} <= set(ks)  # both early phases decide some run here
    assert in_phases == sum(1 + (k >= 1) + (k >= 2) * (tr.max_backtracks - 2) for k in ks)


def test_a_run_computes_the_same_bits_alone_and_in_any_group() -> None:
    """Padding and company never enter a run's numbers: step, gradient, entropy."""
    tr = region(0.01)
    thetas, b = batches(CASES)
    together = closed_form.trpo_steps(thetas, b, tr)
    for r, c in enumerate(CASES):
        for group in ([c], [c, CASES[1]], [CASES[(r + 1) % 4], c, CASES[1], CASES[0]]):
            th, bb = batches(group)
            k = next(i for i, g in enumerate(group) if g is c)
            alone = closed_form.trpo_steps(th, bb, tr)[k]
            assert alone.metrics() == together[r].metrics()
            assert np.array_equal(np.asarray(alone.theta), np.asarray(together[r].theta))
            assert closed_form.entropies(bb)[k] == closed_form.entropies(b)[r]


@pytest.mark.parametrize("beta", [0.0, 50.0, 500.0, math.inf])
def test_wgppi_gradients_equal_the_autograd_weighting(beta: float) -> None:
    capacity, steps = 4, 7
    for seed in (0, 1):
        memory, ref = GradientMemory(capacity), GradientMemory(capacity)
        rng = np.random.default_rng(seed)
        policy, theta, *_ = case(seed, 10)
        for i in range(steps):
            if i % 3 != 2:
                theta = theta + 0.05 * rng.standard_normal(theta.shape)
            _, _, obs, actions, adv = case(100 * seed + i, int(rng.integers(5, 60)))
            thetas, b = batches([(policy, theta, obs, actions, adv)])
            g = closed_form.raw_gradients(b)
            grad, (stats,), _ = closed_form.wgppi_gradients(thetas, b, g, [memory], beta)
            t = torch.as_tensor(theta)
            tb = torch_batch(policy, theta, obs, actions, adv)
            ref.append(t, surrogate_grad(policy, t, tb), tb.obs)
            expect = wgppi_gradient(policy, ref, beta)
            np.testing.assert_allclose(grad[0], expect.grad.numpy(), rtol=1e-9, atol=1e-14)
            for name, value in expect.metrics().items():
                assert math.isclose(stats[name], value, rel_tol=1e-9, abs_tol=1e-14) or (
                    math.isnan(stats[name]) and math.isnan(value)
                ), (i, name)
            assert stats["wgppi_memory"] == min(i + 1, capacity)


def test_wgppi_gradients_are_the_same_bits_alone_and_grouped() -> None:
    def feed(seeds: list[int]) -> list[tuple[np.ndarray, dict]]:
        memories = [GradientMemory(3) for _ in seeds]
        out = []
        thetas = np.stack([case(s, 10)[1] for s in seeds])
        for i in range(5):
            data = [case(100 * s + i, 7 + 13 * ((s + i) % 4)) for s in seeds]
            thetas = thetas + 0.05 * (i % 2)
            b = closed_form.SoftmaxBatches.of(
                thetas, [d[2] for d in data], [d[3] for d in data], [d[4] for d in data]
            )
            grad, stats, _ = closed_form.wgppi_gradients(
                thetas, b, closed_form.raw_gradients(b), memories, 500.0
            )
            out.append((grad[0], stats[0]))
        return out

    alone, grouped = feed([0]), feed([0, 1, 2])
    for (g1, s1), (g2, s2) in zip(alone, grouped, strict=True):
        assert np.array_equal(g1, g2)
        assert s1.keys() == s2.keys()
        assert all(s1[k] == s2[k] or (math.isnan(s1[k]) and math.isnan(s2[k])) for k in s1)


def test_a_memory_s_kept_arrays_weigh_as_its_entries_copied_afresh() -> None:
    """The arrays a memory keeps between weightings (entries evicted, slots reused by longer
    and shorter batches, the ring widened) give the bits of a memory holding the same entries
    that is weighed for the first time."""
    kept = GradientMemory(3)
    theta = case(0, 10)[1]
    for i, n in enumerate([5, 40, 9, 120, 3, 64, 7]):
        theta = theta + 0.05 * (i % 2)
        data = case(200 + i, n)
        thetas, b = batches([(None, theta, *data[2:])])
        raw = closed_form.raw_gradients(b)
        fresh = GradientMemory(3)
        for e in kept.entries:
            fresh.append(e.theta, e.grad, e.obs, e.own)
        got = closed_form.wgppi_gradients(thetas, b, raw, [kept], 50.0)
        expect = closed_form.wgppi_gradients(thetas, b, raw, [fresh], 50.0)
        assert np.array_equal(got[0], expect[0]) and got[1] == expect[1], i
        assert np.array_equal(got[2][0], expect[2][0]) and len(kept) == min(i + 1, 3)


def test_a_non_finite_raw_gradient_is_never_stored() -> None:
    """Its run gets the raw gradient back (so its step is rejected) and NaN statistics; the
    other run, and the same run's later weightings, are what they are without that batch."""
    feed = [case(100 + i, 20 + 7 * i) for i in range(4)]
    thetas = np.stack([case(0, 10)[1], case(1, 10)[1]])

    def weigh(memories, i, spoil):
        data = [feed[i], feed[(i + 1) % 4]]
        b = closed_form.SoftmaxBatches.of(thetas, [d[2] for d in data], [d[3] for d in data],
                                   [d[4] for d in data])  # fmt: skip
        raw = closed_form.raw_gradients(b)
        if spoil:
            raw[0, 3] = np.nan
        return raw, closed_form.wgppi_gradients(thetas, b, raw, memories, 50.0)[:2]

    spoilt, clean = (
        [GradientMemory(5) for _ in range(2)],
        [GradientMemory(5) for _ in range(2)],
    )
    raw, (grad, stats) = weigh(spoilt, 0, spoil=True)
    assert len(spoilt[0]) == 0 and len(spoilt[1]) == 1
    assert np.array_equal(grad[0], raw[0], equal_nan=True)
    assert all(math.isnan(stats[0][k]) for k in stats[0] if k != "wgppi_memory")
    assert stats[0]["wgppi_memory"] == 0
    (steps,) = [closed_form.trpo_steps(thetas, closed_form.SoftmaxBatches.of(
        thetas, [feed[0][2], feed[1][2]], [feed[0][3], feed[1][3]], [feed[0][4], feed[1][4]]
    ), region(0.01), grad)]  # fmt: skip
    assert steps[0].reason == "nonfinite_gradient" and steps[1].accepted
    weigh(clean, 0, spoil=False)
    clean[0] = GradientMemory(5)  # run 0 as if batch 0 had never been stored
    for i in (1, 2):  # memories of sizes 1 and 2 side by side, padded: the same bits as alone
        _, (g_spoilt, s_spoilt) = weigh(spoilt, i, spoil=False)
        _, (g_clean, s_clean) = weigh(clean, i, spoil=False)
        assert np.array_equal(g_spoilt, g_clean) and s_spoilt == s_clean
        alone = GradientMemory(5)
        for e in spoilt[0].entries[:-1]:
            alone.append(e.theta, e.grad, e.obs, e.own)
        data = feed[i]
        b1 = closed_form.SoftmaxBatches.of(thetas[:1], [data[2]], [data[3]], [data[4]])
        raw1 = closed_form.raw_gradients(b1)
        g1, (st1,), _ = closed_form.wgppi_gradients(thetas[:1], b1, raw1, [alone], 50.0)
        assert np.array_equal(g1[0], g_spoilt[0]) and st1 == s_spoilt[0]


def test_cg_stops_each_run_on_its_own() -> None:
    """A run whose CG stops at once (a zero right-hand side) does not stop or disturb a run
    that needs many iterations, which solves its system."""
    thetas, b = batches([CASES[0], CASES[1]])
    rhs = np.random.default_rng(3).standard_normal(thetas.shape)
    rhs[0] = 0.0
    x = closed_form.conjugate_gradients(b, rhs, iters=50, damping=0.1)
    assert np.array_equal(x[0], np.zeros(15))  # residual 0: CG stops at once
    fx = closed_form.fisher_vector_products(b, x, 0.1)[1]  # CG stops at |r|^2 <= 1e-10
    assert 1e-12 < np.sum((fx - rhs[1]) ** 2) <= RESIDUAL_TOL
    alone = closed_form.conjugate_gradients(batches([CASES[1]])[1], rhs[1:], 50, 0.1)
    assert np.array_equal(x[1], alone[0])


def test_a_step_whose_curvature_overflows_is_refused_as_the_autograd_step_refuses_it() -> None:
    """Advantages of 1e200 make ``s^T F s`` overflow to inf while ``s`` stays finite: no step
    (``nonpositive_curvature``), not a zero-length search."""
    policy, theta, obs, actions, adv = case(6, 40)
    adv = 1e200 * (1.0 + adv**2)
    tr = region(0.01)
    (step,) = closed_form.trpo_steps(*batches([(policy, theta, obs, actions, adv)]), tr)
    ref = trpo_step(
        policy, torch.as_tensor(theta), torch_batch(policy, theta, obs, actions, adv), tr
    )
    assert step.reason == ref.reason == "nonpositive_curvature"
    assert np.array_equal(np.asarray(step.theta), theta)


def test_prefix_mean_picks_the_in_order_sums_whatever_the_lengths() -> None:
    """Means of the first ``lengths`` entries, lengths equal for every row (a run alone) or not,
    shaped as the rows or broadcast to them: the bits of ``take_along_axis`` on the cumsum."""
    rng = np.random.default_rng(0)

    def reference(x: np.ndarray, lengths: np.ndarray) -> np.ndarray:
        lengths = np.broadcast_to(lengths, x.shape[:-1])
        sums = np.cumsum(x, axis=-1)
        return np.take_along_axis(sums, (lengths - 1)[..., None], axis=-1)[..., 0] / lengths

    uniform = 0
    for _ in range(500):
        rows = tuple(int(n) for n in rng.integers(1, 4, size=rng.integers(1, 4)))
        n = int(rng.integers(1, 30))
        x = rng.normal(size=(*rows, n)) * 10.0 ** rng.uniform(-6, 6)
        if rng.random() < 0.5:
            lengths = np.full(rows[-1:], rng.integers(1, n + 1))
            uniform += 1
        else:
            lengths = rng.integers(1, n + 1, size=rows[-1:])
        got, want = closed_form._prefix_mean(x, lengths), reference(x, lengths)
        assert got.shape == want.shape and np.array_equal(got, want)
        assert np.array_equal(closed_form._prefix_mean(x, lengths[:1]), reference(x, lengths[:1]))
    assert 100 < uniform < 400
