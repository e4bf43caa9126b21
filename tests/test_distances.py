import math
import re

import numpy as np
import pytest
import torch
from scipy import integrate, stats
from scipy.spatial.distance import jensenshannon
from scipy.special import rel_entr, xlogy

from hrl_trpo.config import DISTANCES
from hrl_trpo.core import distances as D
from hrl_trpo.core.hier_policy import GatingSoftmax
from hrl_trpo.core.policies import GaussianMLP, LinearSoftmax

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
    return [
        scale * torch.randn(policy.num_params, generator=g, dtype=torch.float64) for _ in range(n)
    ]


def random_obs(policy, n, seed):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(n, policy.obs_dim, generator=g, dtype=torch.float64)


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
    p = torch.log_softmax(torch.tensor(logits_p, dtype=torch.float64), -1)
    return p, torch.log_softmax(torch.tensor(logits_q, dtype=torch.float64), -1)


@pytest.mark.parametrize("case", VALID, ids=ids)
def test_identical_distributions_are_at_distance_zero(case):
    policy, name = case
    div = D.get_divergence(name, policy)
    for scale in (0.0, 0.3, 3.0):
        p, _ = dist_pair(policy, scale, seed=1)
        assert torch.equal(div(policy, p, p), torch.zeros(p.shape[0], dtype=torch.float64))


@pytest.mark.parametrize("case", SYMMETRIC, ids=ids)
def test_per_state_divergence_is_symmetric(case):
    policy, name = case
    div = D.get_divergence(name, policy)
    for scale in (0.05, 1.0):
        p, q = dist_pair(policy, scale, seed=2)
        assert torch.equal(div(policy, p, q), div(policy, q, p))


SCALES = (1e-3, 0.3, 3.0, 10.0)  # parameter scales: near-identical to far-apart policies


def gaussian_references(policy, p, q):
    """Closed forms for diagonal Gaussians, in numpy: KL(p||q), W2^2, and the Bhattacharyya
    coefficient BC, which bounds TV (1 - BC <= TV <= sqrt(1 - BC^2))."""
    (mp, lp), (mq, lq) = (tuple(t.numpy() for t in policy.split(d)) for d in (p, q))
    vp, vq = np.exp(2 * lp), np.exp(2 * lq)
    kl = (np.log(np.sqrt(vq / vp)) + (vp + (mp - mq) ** 2) / (2 * vq) - 0.5).sum(-1)
    w2 = ((mp - mq) ** 2 + (np.sqrt(vp) - np.sqrt(vq)) ** 2).sum(-1)
    v = (vp + vq) / 2
    db = ((mp - mq) ** 2 / (8 * v) + 0.5 * np.log(v / np.sqrt(vp * vq))).sum(-1)
    return kl, w2, np.exp(-db)


@pytest.mark.parametrize("scale", SCALES)
def test_categorical_tv_and_kl_equal_references_at_every_scale(scale):
    """TV against ``sum |p - q| / 2``, KL(p || q) against ``scipy.special.rel_entr``."""
    p, q = dist_pair(SOFTMAX, scale, seed=3)
    pn, qn = p.exp().numpy(), q.exp().numpy()
    tv = D.total_variation(SOFTMAX, p, q).numpy()
    np.testing.assert_allclose(tv, 0.5 * np.abs(pn - qn).sum(1), rtol=1e-12, atol=1e-15)
    kl = D.kl(SOFTMAX, p, q).numpy()
    np.testing.assert_allclose(kl, rel_entr(pn, qn).sum(1), rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize(
    "scale",
    [1e-3, 0.3, 3.0, 10.0],
)
def test_categorical_js_equals_scipy_at_every_scale(scale):
    """Against ``scipy.spatial.distance.jensenshannon`` squared (natural log, as ours)."""
    p, q = dist_pair(SOFTMAX, scale, seed=3)
    js_ref = jensenshannon(p.exp().numpy(), q.exp().numpy(), axis=1) ** 2
    js = D.jensen_shannon(SOFTMAX, p, q).numpy()
    np.testing.assert_allclose(js, js_ref, rtol=1e-6, atol=1e-15)


def test_categorical_js_of_nearly_disjoint_distributions_is_near_log_2():
    p = torch.log(torch.tensor([[1.0, 1e-30]], dtype=torch.float64))
    q = torch.log(torch.tensor([[1e-30, 1.0]], dtype=torch.float64))
    assert float(D.jensen_shannon(SOFTMAX, p, q)) == pytest.approx(math.log(2), rel=1e-12)


@pytest.mark.parametrize("scale", SCALES)
def test_gaussian_divergences_against_closed_forms_at_every_scale(scale):
    """KL and W2 exactly; JS and TV between bounds computed independently from the
    Bhattacharyya coefficient: 1 - BC <= TV <= sqrt(1 - BC^2), TV^2 / 2 <= JS <= TV log 2."""
    p, q = dist_pair(GAUSS, scale, seed=3)
    kl, w2, bc = gaussian_references(GAUSS, p, q)
    np.testing.assert_allclose(D.kl(GAUSS, p, q).numpy(), kl, rtol=1e-9)
    np.testing.assert_allclose(D.wasserstein2(GAUSS, p, q).numpy(), w2, rtol=1e-9)
    tv = D.total_variation(GAUSS, p, q).numpy()
    js = D.jensen_shannon(GAUSS, p, q).numpy()
    assert np.isfinite(tv).all() and np.isfinite(js).all()
    tv_low, tv_high = 1 - bc, np.sqrt(1 - bc**2)
    assert (tv >= tv_low * (1 - 1e-2) - 1e-12).all() and (tv <= tv_high * (1 + 1e-2) + 1e-12).all()
    assert (js >= tv_low**2 / 2 * (1 - 2e-2) - 1e-12).all()
    assert (js <= tv_high * math.log(2) * (1 + 2e-2) + 1e-12).all()
    if scale == 0.3:  # mid-range: the bounds are away from the clamps at 1 and log 2
        assert tv_high.max() < 0.9 and tv_low.min() > 0


@pytest.mark.parametrize("delta", [0.01, 0.3, 1.0, 3.0, 8.0, 20.0])
def test_equal_spread_gaussians_have_the_one_dimensional_js_and_tv(delta):
    """Two 2-D Gaussians with one covariance, Mahalanobis distance ``delta`` apart: TV is
    ``2 Phi(delta / 2) - 1`` and JS is that of N(0, 1) and N(delta, 1) (scipy quadrature)."""
    policy = GaussianMLP(1, 2)
    log_std = np.array([0.4, -0.7])
    direction = np.array([0.6, 0.8]) * delta * np.exp(log_std)  # |direction / std| = delta
    p = torch.tensor([[0.2, -0.1, *log_std]], dtype=torch.float64)
    q = torch.tensor([[0.2 + direction[0], -0.1 + direction[1], *log_std]], dtype=torch.float64)
    tv_ref = 2 * stats.norm.cdf(delta / 2) - 1
    _, js_ref, _ = gaussian_1d_reference(0.0, 1.0, delta, 1.0)
    assert float(D.total_variation(policy, p, q)[0]) == pytest.approx(tv_ref, rel=1e-2)
    assert float(D.jensen_shannon(policy, p, q)[0]) == pytest.approx(js_ref, rel=2e-2, abs=1e-12)


def test_categorical_exact_values_inside_and_at_the_bounds():
    """Hand distributions whose TV and JS are known exactly; only the last two reach a bound."""
    rows = [  # p, q, TV, JS (nats)
        ([1, 0, 0, 0], [0.5, 0.5, 0, 0], 0.5, 0.75 * math.log(4 / 3)),
        ([0.5, 0.5, 0, 0], [0, 0.5, 0.5, 0], 0.5, 0.5 * math.log(2)),
        (
            [0.25] * 4,
            [1, 0, 0, 0],
            0.75,
            0.5 * (0.25 * math.log(0.4) + 0.75 * math.log(2) + math.log(1.6)),
        ),
        ([0.5, 0.25, 0.25, 0], [0.25, 0.25, 0.25, 0.25], 0.25, None),
        ([1, 0, 0, 0], [0, 1, 0, 0], 1.0, math.log(2)),
        ([0, 1, 0, 0], [0, 1, 0, 0], 0.0, 0.0),
    ]
    p = torch.log(torch.tensor([r[0] for r in rows], dtype=torch.float64))
    q = torch.log(torch.tensor([r[1] for r in rows], dtype=torch.float64))
    tv = D.total_variation(SOFTMAX, p, q).tolist()
    js = D.jensen_shannon(SOFTMAX, p, q).tolist()
    assert tv == pytest.approx([r[2] for r in rows], abs=1e-15)
    m = 0.5 * (np.array(rows[3][0]) + np.array(rows[3][1]))
    js_row3 = 0.5 * (rel_entr(rows[3][0], m).sum() + rel_entr(rows[3][1], m).sum())
    expected = [r[3] if r[3] is not None else js_row3 for r in rows]
    assert js == pytest.approx(expected, rel=1e-12, abs=1e-15)
    # the one-hot q of softmax([800, -800, 0, 1]) (exp(-800) underflows to 0): row 3 again
    near = torch.log_softmax(torch.tensor([[800.0, -800.0, 0.0, 1.0]], dtype=torch.float64), -1)
    assert float(D.total_variation(SOFTMAX, p[2:3], near)) == pytest.approx(0.75, abs=1e-15)
    assert float(D.jensen_shannon(SOFTMAX, p[2:3], near)) == pytest.approx(expected[2], rel=1e-12)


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
    p = torch.tensor([a for a, _ in GAUSS_1D_PAIRS], dtype=torch.float64)
    q = torch.tensor([b for _, b in GAUSS_1D_PAIRS], dtype=torch.float64)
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
    p = torch.tensor([a for a, _ in pairs], dtype=torch.float64)
    q = torch.tensor([b for _, b in pairs], dtype=torch.float64)
    refs = [
        gaussian_1d_reference(m1, math.exp(l1), m2, math.exp(l2))[1] for (m1, l1), (m2, l2) in pairs
    ]
    np.testing.assert_allclose(D.jensen_shannon(GAUSS_1D, p, q).numpy(), refs, rtol=1e-3)


def test_diagonal_gaussian_js_and_tv_match_a_2d_grid():
    policy = GaussianMLP(1, 2)
    p = torch.tensor([[0.1, -0.2, 0.05, -0.1], [0.0, 1.0, 0.0, 0.3]], dtype=torch.float64)
    q = torch.tensor([[0.2, -0.1, 0.0, 0.1], [1.5, -0.5, -0.4, -0.2]], dtype=torch.float64)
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


def rule_reference(z, w, m1, s1, m2, s2):
    """JS and TV of two 1-D Gaussians by the rule's nodes and weights, from scipy densities."""

    def side(ma, sa, mb, sb):
        x = ma + sa * z
        la, lb = stats.norm.logpdf(x, ma, sa), stats.norm.logpdf(x, mb, sb)
        js = math.log(2) + la - np.logaddexp(la, lb)
        return w @ js, w @ np.clip(1 - np.exp(lb - la), 0, None)

    (js_p, tv_p), (js_q, tv_q) = side(m1, s1, m2, s2), side(m2, s2, m1, s1)
    return 0.5 * (js_p + js_q), 0.5 * (tv_p + tv_q)


@pytest.mark.parametrize("n_points", [64, 256])
def test_the_number_of_nodes_is_passed_through(n_points):
    pairs = GAUSS_1D_PAIRS[2:]
    p = torch.tensor([a for a, _ in pairs], dtype=torch.float64)
    q = torch.tensor([b for _, b in pairs], dtype=torch.float64)
    z, w = D.gaussian_rule(1, n_points)
    z, w = z.numpy()[:, 0], w.numpy()
    ref = np.array(
        [rule_reference(z, w, m1, math.exp(l1), m2, math.exp(l2)) for (m1, l1), (m2, l2) in pairs]
    )
    js = D.jensen_shannon(GAUSS_1D, p, q, n_points=n_points).numpy()
    tv = D.total_variation(GAUSS_1D, p, q, n_points=n_points).numpy()
    np.testing.assert_allclose(js, ref[:, 0], rtol=1e-9)
    np.testing.assert_allclose(tv, ref[:, 1], rtol=1e-9)
    assert (np.abs(js - D.jensen_shannon(GAUSS_1D, p, q).numpy()) > 1e-9).all()
    assert (np.abs(tv - D.total_variation(GAUSS_1D, p, q).numpy()) > 1e-9).all()


def test_many_states_are_evaluated_in_chunks_that_agree():
    """One state more than a chunk of the rule holds (2^22 / 1024 = 4096): the same values
    as computing each state alone."""
    n = (1 << 22) // D.QMC_POINTS + 1  # the last chunk holds one state
    g = torch.Generator().manual_seed(21)
    p = 0.5 * torch.randn(n, 2, generator=g, dtype=torch.float64)
    q = p + 0.3 * torch.randn(n, 2, generator=g, dtype=torch.float64)
    picks = [0, 1, 4095, 4096]
    whole = D.jensen_shannon(GAUSS_1D, p, q)  # TV shares the chunked path
    alone = torch.stack([D.jensen_shannon(GAUSS_1D, p[i], q[i]) for i in picks])
    torch.testing.assert_close(whole[picks], alone, rtol=1e-12, atol=0)
    torch.testing.assert_close(whole[100:110], D.jensen_shannon(GAUSS_1D, p[100:110], q[100:110]))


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


STACKING = {
    "softmax-4x2": LinearSoftmax(4, 2),
    "softmax-6x3": LinearSoftmax(6, 3),
    "gating-one-dead": GatingSoftmax(4, 3, [True, False, True]),
}


@pytest.mark.parametrize("name", ["symmetric_kl", "jensen_shannon", "total_variation"])
@pytest.mark.parametrize("policy", STACKING.values(), ids=STACKING.keys())
def test_stacked_softmax_policies_give_vmaps_distances_bit_for_bit(policy, name) -> None:
    """The softmax policies' ``dist`` of stacked parameters (no vmap) is what vmap gives, to the
    last bit, on ragged batches (the WGPPI records depend on it); each policy's row equals its
    own ``dist``."""
    div = D.get_divergence(name, policy)
    theta_n, *thetas = random_thetas(policy, 6, 0.5, seed=21)
    obs_n = random_obs(policy, 40, seed=22)
    batches = [random_obs(policy, n, seed=23 + n) for n in (40, 7, 33, 1, 25)]
    padded = torch.nn.utils.rnn.pad_sequence(batches, batch_first=True)
    lengths = torch.tensor([b.shape[0] for b in batches])
    args = (theta_n, obs_n, torch.stack(thetas), padded, lengths)
    assert policy.stacks
    stacked = D.policy_distances(policy, div, *args)
    policy.stacks = False  # this instance only: the same policy mapped by vmap
    try:
        mapped = D.policy_distances(policy, div, *args)
    finally:
        del policy.stacks
    assert torch.equal(stacked, mapped) and (stacked > 0).all()
    rows = policy.dist(torch.stack(thetas), padded)
    for m, theta in enumerate(thetas):
        torch.testing.assert_close(rows[m], policy.dist(theta, padded[m]), rtol=1e-14, atol=0.0)


def test_wasserstein2_error_names_the_policy_kind():
    """The one-line error a user sees for ``distance=wasserstein2`` with discrete actions."""
    p, q = dist_pair(SOFTMAX, 0.5, seed=6)
    msg = "distance 'wasserstein2' needs a Gaussian (continuous-action) policy, got LinearSoftmax"
    with pytest.raises(ValueError, match=f"^{re.escape(msg)}$"):
        D.wasserstein2(SOFTMAX, p, q)
    with pytest.raises(ValueError, match=f"^{re.escape(msg)}$"):
        D.get_divergence("wasserstein2", SOFTMAX)


def disjoint_categorical(n, actions, seed):
    """``n`` random pairs of categorical distributions on disjoint sets of actions."""
    g = torch.Generator().manual_seed(seed)
    on_p = torch.rand(n, actions, generator=g) < 0.5
    on_p[:, 0], on_p[:, 1] = True, False
    logits = 2 * torch.randn(2, n, actions, generator=g, dtype=torch.float64)
    p = torch.log_softmax(logits[0].masked_fill(~on_p, -math.inf), -1)
    return p, torch.log_softmax(logits[1].masked_fill(on_p, -math.inf), -1)


def test_divergences_stay_inside_their_bounds_where_rounding_would_leave_them():
    """JS in [0, log 2] and TV in [0, 1] exactly, also where the unclamped sums round past a
    bound: near-identical distributions (JS a few ulp below 0), disjoint categorical ones
    (TV and JS an ulp above 1 and log 2), Gaussians 40 std apart (JS above
    log 2) and a small
    rule whose corrected weights are negative (TV above 1 by ~1e-1)."""
    g = torch.Generator().manual_seed(30)
    p = torch.log_softmax(3 * torch.randn(500, 4, generator=g, dtype=torch.float64), -1)
    q = torch.log_softmax(p + 1e-9 * torch.randn(500, 4, generator=g, dtype=torch.float64), -1)
    js = D.jensen_shannon(SOFTMAX, p, q)
    assert (js >= 0).all() and (js < 1e-15).all()

    p, q = disjoint_categorical(2000, 6, seed=31)
    js, tv = D.jensen_shannon(SOFTMAX, p, q), D.total_variation(SOFTMAX, p, q)
    assert (js <= D.LOG2).all() and (tv <= 1.0).all()
    np.testing.assert_allclose(js.numpy(), math.log(2), rtol=1e-15)
    np.testing.assert_allclose(tv.numpy(), 1.0, rtol=1e-15)

    p = torch.randn(2000, 2, generator=g, dtype=torch.float64)
    near = p.clone()
    near[:, 0] += 1e-9 * torch.randn(2000, generator=g, dtype=torch.float64)
    js = D.jensen_shannon(GAUSS_1D, p, near)
    assert (js >= 0).all() and (js < 1e-15).all()
    far = p.clone()
    far[:, 0] += 40 * p[:, 1].exp() * torch.where(p[:, 0] > 0, 1.0, -1.0)
    for n_points in (64, D.QMC_POINTS):  # the weights' sum rounds above 1 (BLAS order)
        js = D.jensen_shannon(GAUSS_1D, p, far, n_points=n_points)
        assert (js <= D.LOG2).all()
        np.testing.assert_allclose(js.numpy(), math.log(2), rtol=1e-6)

    policy = GaussianMLP(1, 2)
    _, w = D.gaussian_rule(2, 28)
    assert float(w.min()) < 0
    p = torch.zeros(5000, 4, dtype=torch.float64)
    q = torch.cat(
        [
            3
            * torch.rand(5000, 1, generator=g, dtype=torch.float64)
            * torch.randn(5000, 2, generator=g, dtype=torch.float64),
            4
            * torch.rand(5000, 1, generator=g, dtype=torch.float64)
            * torch.randn(5000, 2, generator=g, dtype=torch.float64),
        ],
        dim=1,
    )
    tv = D.total_variation(policy, p, q, n_points=28)
    assert (tv >= 0).all() and (tv <= 1.0).all() and float(tv.max()) == 1.0


def test_unknown_distance_error_lists_the_choices():
    msg = (
        "unknown distance 'hellinger': choose one of "
        "symmetric_kl, jensen_shannon, total_variation, wasserstein2"
    )
    with pytest.raises(ValueError, match=f"^{re.escape(msg)}$"):
        D.get_divergence("hellinger", GAUSS)
