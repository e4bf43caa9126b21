import math

import numpy as np
import pytest
import torch
from scipy import integrate, stats
from scipy.spatial.distance import jensenshannon
from scipy.special import xlogy

from hrl_trpo.core import distances as D
from hrl_trpo.config import DISTANCES
from hrl_trpo.core.policies import DTYPE, GaussianMLP, LinearSoftmax

SOFTMAX = LinearSoftmax(3, 4)
GAUSS = GaussianMLP(3, 2)
GAUSS_1D = GaussianMLP(1, 1)
VALID = [
    (SOFTMAX, "symmetric_kl"),
    (SOFTMAX, "jensen_shannon"),
    (SOFTMAX, "total_variation"),
    (GAUSS, "symmetric_kl"),
    (GAUSS, "jensen_shannon"),
    (GAUSS, "total_variation"),
    (GAUSS, "wasserstein2"),
]
SYMMETRIC = [(p, n) for p, n in VALID if n != "symmetric_kl"]


def ids(case):
    return f"{type(case[0]).__name__}-{case[1]}"


def random_thetas(policy, n, scale, seed):
    g = torch.Generator().manual_seed(seed)
    return [scale * torch.randn(policy.num_params, generator=g, dtype=DTYPE) for _ in range(n)]


def random_obs(policy, n, seed):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(n, policy.obs_dim, generator=g, dtype=DTYPE)


def dist_pair(policy, scale, seed, n_states=64):
    """Two policies' ``dist`` tensors on the same states, from near-identical to far apart."""
    obs = random_obs(policy, n_states, seed)
    a, b = random_thetas(policy, 2, scale, seed + 1)
    return policy.dist(a, obs), policy.dist(b, obs)


def extreme_categorical():
    """Hand-made categorical pairs: disjoint supports, zero-probability actions, a near one-hot."""
    ninf = -math.inf
    logits_p = [[0.0, ninf, ninf, ninf], [ninf, 0.0, ninf, ninf], [-1.0, -2.0, ninf, -0.5]]
    logits_q = [[ninf, 0.0, ninf, ninf], [ninf, 0.0, ninf, ninf], [-3.0, -0.1, -2.0, ninf]]
    logits_p.append([0.0, 0.0, 0.0, 0.0])
    logits_q.append([800.0, -800.0, 0.0, 1.0])
    p = torch.log_softmax(torch.tensor(logits_p, dtype=DTYPE), -1)
    return p, torch.log_softmax(torch.tensor(logits_q, dtype=DTYPE), -1)


@pytest.mark.parametrize("case", VALID, ids=ids)
def test_identical_distributions_are_at_distance_zero(case):
    policy, name = case
    div = D.get_divergence(name, policy)
    for scale in (0.0, 0.3, 3.0):
        p, _ = dist_pair(policy, scale, seed=1)
        assert torch.equal(div(policy, p, p), torch.zeros(p.shape[0], dtype=DTYPE))


@pytest.mark.parametrize("case", SYMMETRIC, ids=ids)
def test_per_state_divergence_is_symmetric(case):
    policy, name = case
    div = D.get_divergence(name, policy)
    for scale in (0.05, 1.0):
        p, q = dist_pair(policy, scale, seed=2)
        assert torch.equal(div(policy, p, q), div(policy, q, p))


@pytest.mark.parametrize("case", VALID, ids=ids)
def test_divergences_are_non_negative_and_bounded(case):
    policy, name = case
    div = D.get_divergence(name, policy)
    pairs = [dist_pair(policy, s, seed=3) for s in (1e-3, 0.3, 3.0, 10.0)]
    if policy.discrete and name != "symmetric_kl":  # KL is unbounded: inf on disjoint supports
        pairs.append(extreme_categorical())
    for p, q in pairs:
        d = div(policy, p, q)
        assert torch.isfinite(d).all() and (d >= 0).all()
        if name == "total_variation":
            assert (d <= 1.0).all()
        if name == "jensen_shannon":
            assert (d <= math.log(2)).all()


def test_categorical_extremes_hit_the_bounds():
    p, q = extreme_categorical()
    assert D.total_variation(SOFTMAX, p, q)[0] == 1.0
    assert D.jensen_shannon(SOFTMAX, p, q)[0] == pytest.approx(math.log(2), rel=1e-15)
    assert D.jensen_shannon(SOFTMAX, p, q)[1] == 0.0


def test_categorical_js_and_tv_match_references():
    p, q = dist_pair(SOFTMAX, 0.7, seed=4)
    pe, qe = extreme_categorical()
    p, q = torch.cat([p, pe]), torch.cat([q, qe])
    pn, qn = p.exp().numpy(), q.exp().numpy()
    js_ref = jensenshannon(pn, qn, axis=1) ** 2
    tv_ref = 1.0 - np.minimum(pn, qn).sum(1)
    np.testing.assert_allclose(D.jensen_shannon(SOFTMAX, p, q).numpy(), js_ref, rtol=1e-9)
    np.testing.assert_allclose(D.total_variation(SOFTMAX, p, q).numpy(), tv_ref, atol=1e-14)


def w2_quantile_reference(m1, s1, m2, s2):
    """``W2^2 = int_0^1 (F^-1(u) - G^-1(u))^2 du`` of two 1-D Gaussians by scipy quadrature."""
    p, q = stats.norm(m1, s1), stats.norm(m2, s2)
    return integrate.quad(lambda u: (p.ppf(u) - q.ppf(u)) ** 2, 0, 1, limit=200)[0]


def gaussian_1d_reference(m1, s1, m2, s2):
    """TV, JS and W2^2 of two 1-D Gaussians by scipy quadrature."""
    p, q = stats.norm(m1, s1), stats.norm(m2, s2)
    lo, hi = min(m1 - 12 * s1, m2 - 12 * s2), max(m1 + 12 * s1, m2 + 12 * s2)
    opts = {"points": sorted({m1, m2}), "limit": 500, "epsabs": 1e-15, "epsrel": 1e-12}

    def js(x):
        a, b = p.pdf(x), q.pdf(x)
        m = 0.5 * (a + b)
        return 0.5 * (xlogy(a, a / m) + xlogy(b, b / m)) if m > 0 else 0.0

    tv = integrate.quad(lambda x: 0.5 * abs(p.pdf(x) - q.pdf(x)), lo, hi, **opts)[0]
    return tv, integrate.quad(js, lo, hi, **opts)[0], w2_quantile_reference(m1, s1, m2, s2)


GAUSS_1D_PAIRS = [  # (mean, log_std) pairs, from close to far apart
    ((0.0, 0.0), (0.01, 0.005)),
    ((0.3, -0.2), (0.31, -0.21)),
    ((0.0, 0.0), (0.5, 0.0)),
    ((1.0, 0.5), (-0.5, -0.3)),
    ((0.0, -1.0), (3.0, 1.0)),
    ((2.0, 0.0), (-4.0, 0.2)),
]


def test_gaussian_divergences_match_scipy_quadrature():
    p = torch.tensor([a for a, _ in GAUSS_1D_PAIRS], dtype=DTYPE)
    q = torch.tensor([b for _, b in GAUSS_1D_PAIRS], dtype=DTYPE)
    refs = np.array(
        [
            gaussian_1d_reference(m1, math.exp(l1), m2, math.exp(l2))
            for (m1, l1), (m2, l2) in GAUSS_1D_PAIRS
        ]
    )
    np.testing.assert_allclose(D.total_variation(GAUSS_1D, p, q).numpy(), refs[:, 0], rtol=1e-2)
    np.testing.assert_allclose(D.jensen_shannon(GAUSS_1D, p, q).numpy(), refs[:, 1], rtol=2.5e-2)
    np.testing.assert_allclose(D.wasserstein2(GAUSS_1D, p, q).numpy(), refs[:, 2], rtol=1e-6)


def test_gaussian_js_is_second_order_exact_for_close_policies():
    """The moment-matched rule makes JS of nearby Gaussians (the WGPPI regime) near exact."""
    pairs = GAUSS_1D_PAIRS[:2]
    p = torch.tensor([a for a, _ in pairs], dtype=DTYPE)
    q = torch.tensor([b for _, b in pairs], dtype=DTYPE)
    refs = [
        gaussian_1d_reference(m1, math.exp(l1), m2, math.exp(l2))[1] for (m1, l1), (m2, l2) in pairs
    ]
    np.testing.assert_allclose(D.jensen_shannon(GAUSS_1D, p, q).numpy(), refs, rtol=1e-3)


def test_diagonal_gaussian_js_and_tv_match_a_2d_grid():
    policy = GaussianMLP(1, 2)
    p = torch.tensor([[0.1, -0.2, 0.05, -0.1], [0.0, 1.0, 0.0, 0.3]], dtype=DTYPE)
    q = torch.tensor([[0.2, -0.1, 0.0, 0.1], [1.5, -0.5, -0.4, -0.2]], dtype=DTYPE)
    for row in range(2):
        mp, lp, mq, lq = (t.numpy() for t in (*policy.split(p[row]), *policy.split(q[row])))
        sp, sq = np.exp(lp), np.exp(lq)
        axes = [
            np.linspace(
                min(mp[i] - 10 * sp[i], mq[i] - 10 * sq[i]),
                max(mp[i] + 10 * sp[i], mq[i] + 10 * sq[i]),
                1201,
            )
            for i in range(2)
        ]
        cell = (axes[0][1] - axes[0][0]) * (axes[1][1] - axes[1][0])
        x, y = np.meshgrid(*axes, indexing="ij")
        dp = stats.norm.pdf(x, mp[0], sp[0]) * stats.norm.pdf(y, mp[1], sp[1])
        dq = stats.norm.pdf(x, mq[0], sq[0]) * stats.norm.pdf(y, mq[1], sq[1])
        m = 0.5 * (dp + dq)
        tv = 0.5 * np.abs(dp - dq).sum() * cell
        js = 0.5 * (xlogy(dp, dp) - xlogy(dp, m) + xlogy(dq, dq) - xlogy(dq, m)).sum() * cell
        assert float(D.total_variation(policy, p[row], q[row])) == pytest.approx(tv, rel=1e-2)
        assert float(D.jensen_shannon(policy, p[row], q[row])) == pytest.approx(js, rel=1e-2)


def test_gaussian_rule_matches_moments_up_to_degree_four():
    z, w = D.gaussian_rule(3)
    assert float(w.sum()) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose((w @ z).numpy(), 0.0, atol=1e-12)
    np.testing.assert_allclose((w @ z**2).numpy(), 1.0, atol=1e-12)
    np.testing.assert_allclose((w @ z**4).numpy(), 3.0, atol=1e-11)
    np.testing.assert_allclose(float(w @ (z[:, 0] * z[:, 2]) ** 2), 1.0, atol=1e-12)


def test_gaussian_rule_rejects_too_few_points():
    with pytest.raises(ValueError, match="n_points=13"):
        D.gaussian_rule(1, 13)
    with pytest.raises(ValueError, match="n_points=64"):
        D.gaussian_rule(6, 64)


def test_wasserstein2_of_diagonal_gaussians_is_the_sum_over_dimensions():
    p, q = dist_pair(GAUSS, 0.5, seed=5, n_states=3)
    (mp, lp), (mq, lq) = GAUSS.split(p), GAUSS.split(q)
    expected = [
        sum(
            w2_quantile_reference(
                *(float(v) for v in (mp[s, i], lp[s, i].exp(), mq[s, i], lq[s, i].exp()))
            )
            for i in range(GAUSS.act_dim)
        )
        for s in range(3)
    ]
    np.testing.assert_allclose(D.wasserstein2(GAUSS, p, q).numpy(), expected, rtol=1e-6)


def test_wasserstein2_rejects_categorical_policies():
    p, q = dist_pair(SOFTMAX, 0.5, seed=6)
    with pytest.raises(ValueError, match="'wasserstein2'"):
        D.wasserstein2(SOFTMAX, p, q)
    with pytest.raises(ValueError, match="'wasserstein2'"):
        D.get_divergence("wasserstein2", SOFTMAX)


def test_registry_lookup():
    assert tuple(D.DIVERGENCES) == DISTANCES  # the names the config schema validates against
    assert D.get_divergence("symmetric_kl", SOFTMAX) is D.kl
    assert D.get_divergence("wasserstein2", GAUSS) is D.wasserstein2
    with pytest.raises(ValueError, match="'hellinger'"):
        D.get_divergence("hellinger", GAUSS)


def test_symmetric_kl_equals_a_loop_over_states_of_eq_3_8():
    policy = LinearSoftmax(4, 2)
    theta_n, theta_j = random_thetas(policy, 2, 0.5, seed=7)
    obs_n, obs_j = random_obs(policy, 13, seed=8), random_obs(policy, 21, seed=9)
    pn_n, pj_n = policy.dist(theta_n, obs_n).exp(), policy.dist(theta_j, obs_n).exp()
    pj_j, pn_j = policy.dist(theta_j, obs_j).exp(), policy.dist(theta_n, obs_j).exp()
    first = sum(
        float(pn_n[i, a] * math.log(pn_n[i, a] / pj_n[i, a])) for i in range(13) for a in range(2)
    )
    second = sum(
        float(pj_j[i, a] * math.log(pj_j[i, a] / pn_j[i, a])) for i in range(21) for a in range(2)
    )
    expected = 0.5 * (first / 13 + second / 21)
    got = D.policy_distance(policy, D.kl, theta_n, obs_n, theta_j, obs_j)
    assert float(got) == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("case", VALID, ids=ids)
def test_policy_distance_is_symmetric_and_zero_at_equal_parameters(case):
    policy, name = case
    div = D.get_divergence(name, policy)
    theta_n, theta_j = random_thetas(policy, 2, 0.3, seed=10)
    obs_n, obs_j = random_obs(policy, 30, seed=11), random_obs(policy, 17, seed=12)
    d_nj = D.policy_distance(policy, div, theta_n, obs_n, theta_j, obs_j)
    d_jn = D.policy_distance(policy, div, theta_j, obs_j, theta_n, obs_n)
    assert float(d_nj) > 0
    assert float(d_nj) == pytest.approx(float(d_jn), rel=1e-12)
    assert abs(float(D.policy_distance(policy, div, theta_n, obs_n, theta_n, obs_j))) < 1e-15


@pytest.mark.parametrize("case", VALID, ids=ids)
def test_batched_distances_over_ragged_batches_equal_pairwise(case):
    policy, name = case
    div = D.get_divergence(name, policy)
    theta_n, *thetas = random_thetas(policy, 4, 0.3, seed=13)
    obs_n = random_obs(policy, 9, seed=14)
    batches = [random_obs(policy, n, seed=15 + n) for n in (5, 12, 1)]
    padded = torch.nn.utils.rnn.pad_sequence(batches, batch_first=True)
    lengths = torch.tensor([b.shape[0] for b in batches])
    got = D.policy_distances(policy, div, theta_n, obs_n, torch.stack(thetas), padded, lengths)
    expected = torch.stack(
        [
            D.policy_distance(policy, div, theta_n, obs_n, t, b)
            for t, b in zip(thetas, batches, strict=True)
        ]
    )
    torch.testing.assert_close(got, expected, rtol=1e-12, atol=1e-15)
