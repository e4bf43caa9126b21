"""Baselines: KNN against a brute-force reference (ties, duplicates, k > n, leave-one-out), the
linear fit against numpy's least squares, the value network's fit, and the variance reduction the
KNN baseline buys on CartPole."""

from __future__ import annotations

import copy
import re
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import torch
from omegaconf import OmegaConf
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist
from scipy.special import softmax

from hrl_trpo.config import Config, EnvConfig, KNNConfig
from hrl_trpo.core import baselines
from hrl_trpo.core.baselines import (
    KNNBaseline,
    LinearFeatureBaseline,
    MLPBaseline,
    explained_variance,
    fit_ridge,
    knn_baseline,
    knn_neighbours,
    linear_features,
    make_baseline,
)
from hrl_trpo.core.policies import make_policy
from hrl_trpo.core.returns import discounted_returns
from hrl_trpo.core.trust_region import make_policy_batch, surrogate_grad
from hrl_trpo.envs.sampler import sample_episodes
from hrl_trpo.learners.flat import TRPOLearner


def brute_distances(obs: np.ndarray, leave_one_out: bool) -> np.ndarray:
    d = cdist(obs, obs)
    if leave_one_out:
        np.fill_diagonal(d, np.inf)
    return d


def brute_knn(obs: np.ndarray, q: np.ndarray, k: int, alpha: float, leave_one_out: bool):
    """Eq. 3.6 from the dense distance matrix; ties broken by index (stable sort)."""
    n = len(obs)
    m = min(k, n - 1 if leave_one_out else n)
    d = brute_distances(obs, leave_one_out)
    order = np.argsort(d, axis=1, kind="stable")[:, :m]
    w = softmax(-alpha * np.take_along_axis(d, order, axis=1), axis=1)
    return (w * q[order]).sum(axis=1)


CASES = [(k, loo) for k in (1, 5, 50, 199, 200, 500) for loo in (False, True)]


@pytest.mark.parametrize(("k", "leave_one_out"), CASES)
@pytest.mark.parametrize("alpha", [0.0, 10.0, 1e4])
def test_knn_equals_brute_force_on_random_data(k, leave_one_out, alpha):
    rng = np.random.default_rng(k)
    obs = rng.normal(size=(200, 4))
    q = rng.normal(size=200) * 10
    b = knn_baseline(obs, q, k, alpha, leave_one_out)
    assert np.isfinite(b).all()
    np.testing.assert_allclose(b, brute_knn(obs, q, k, alpha, leave_one_out), rtol=1e-10)


@pytest.mark.parametrize("leave_one_out", [False, True])
@pytest.mark.parametrize("k", [2, 4, 5, 10, 50, 300])
def test_knn_with_duplicate_states_equals_brute_force(k, leave_one_out):
    """Every state appears 4 times with one Q, so ties at the k-th distance are between copies
    and any tie-breaking gives the reference's value."""
    rng = np.random.default_rng(0)
    states = rng.normal(size=(50, 3))
    group = rng.permutation(np.repeat(np.arange(50), 4))
    obs, q = states[group], rng.normal(size=50)[group]
    b = knn_baseline(obs, q, k, 10.0, leave_one_out)
    np.testing.assert_allclose(b, brute_knn(obs, q, k, 10.0, leave_one_out), rtol=1e-10)


@pytest.mark.parametrize("leave_one_out", [False, True])
@pytest.mark.parametrize("k", [1, 7, 30, 100])
def test_knn_ties_on_a_lattice(k, leave_one_out):
    """Integer states: exact distances, many equidistant points with different Q. The neighbour
    distances are unique whatever the tie-breaking, and b lies between the values obtained by
    taking the tied points with the smallest and with the largest Q."""
    rng = np.random.default_rng(k)
    obs = rng.integers(0, 4, size=(150, 2)).astype(float)
    q = rng.normal(size=150)
    alpha, n = 0.7, len(obs)
    m = min(k, n - 1 if leave_one_out else n)
    dist, idx = knn_neighbours(obs, k, leave_one_out)
    d_full = brute_distances(obs, leave_one_out)
    assert dist.shape == idx.shape == (n, m)
    np.testing.assert_array_equal(dist, np.sort(d_full, axis=1)[:, :m])
    np.testing.assert_array_equal(np.take_along_axis(d_full, idx, axis=1), dist)
    assert all(len(set(row)) == m for row in idx)

    b = knn_baseline(obs, q, k, alpha, leave_one_out)
    for i in range(n):
        d_k = dist[i, -1]
        strict, tied = d_full[i] < d_k, d_full[i] == d_k
        need = m - strict.sum()
        w = np.exp(-alpha * (d_full[i] - dist[i, 0]))
        z = w[strict].sum() + need * np.exp(-alpha * (d_k - dist[i, 0]))
        base = (w[strict] * q[strict]).sum()
        q_tied = np.sort(q[tied])
        lo = (base + w[tied][0] * q_tied[:need].sum()) / z
        hi = (base + w[tied][0] * q_tied[len(q_tied) - need :].sum()) / z
        assert lo - 1e-12 <= b[i] <= hi + 1e-12


def tied_states(states: str, seed: int) -> np.ndarray:
    """States without ties (random), with many equal distances (a lattice), and with every
    state repeated 4 times in shuffled order (duplicates)."""
    rng = np.random.default_rng(seed)
    return {
        "random": lambda: rng.normal(size=(300, 4)),
        "lattice": lambda: rng.integers(0, 4, size=(150, 2)).astype(float),
        "duplicates": lambda: rng.normal(size=(50, 3))[rng.permutation(np.repeat(range(50), 4))],
    }[states]()


@pytest.mark.parametrize("leave_one_out", [False, True])
@pytest.mark.parametrize(
    ("states", "k"),
    [
        ("random", 50),
        ("lattice", 7),
        ("lattice", 30),
        ("duplicates", 2),
        ("duplicates", 5),
        ("duplicates", 199),
    ],
)
def test_knn_neighbours_are_scipys_tree_bit_for_bit_ties_included(states, k, leave_one_out):
    """The records are made with scipy's cKDTree built with its defaults: its neighbours, in its
    order, at its distances, also where ties leave a choice (lattice and repeated states). With
    leave-one-out, the tree's ``m + 1`` neighbours less the sample itself, or less the last one
    where the tree returned only other copies of it (duplicates, k = 2: 3 of 4 copies)."""
    obs = tied_states(states, k)
    n = len(obs)
    m = min(k, n - 1 if leave_one_out else n)
    queried = m + 1 if leave_one_out else m
    want_d, want_i = (a.reshape(n, queried).tolist() for a in cKDTree(obs).query(obs, k=queried))
    if leave_one_out:
        for i, (row_d, row_i) in enumerate(zip(want_d, want_i, strict=True)):
            at = row_i.index(i) if i in row_i else queried - 1
            del row_d[at], row_i[at]
    dist, idx = knn_neighbours(obs, k, leave_one_out)
    assert idx.dtype == np.int64
    np.testing.assert_array_equal(dist, np.array(want_d).reshape(n, m))
    np.testing.assert_array_equal(idx, np.array(want_i).reshape(n, m))


@pytest.mark.parametrize(
    "build",
    [{"leafsize": 8}, {"leafsize": 32}, {"balanced_tree": False}, {"compact_nodes": False}],
)
@pytest.mark.parametrize(("states", "k"), [("lattice", 30), ("duplicates", 5)])
def test_tied_neighbours_depend_on_the_trees_build(states, k, build):
    """Why rows with ties go to scipy's tree as built by default: a tree built otherwise finds
    the same distances but keeps other tied neighbours, or orders them otherwise, on a quarter
    of the rows or more (measured: 35-100%), so the test above tells the builds apart."""
    obs = tied_states(states, k)
    dist, idx = knn_neighbours(obs, k)
    other_d, other_i = cKDTree(obs, **build).query(obs, k=k)
    np.testing.assert_array_equal(other_d, dist)
    assert (other_i != idx).any(axis=1).mean() > 0.25


def test_the_search_loads_without_scikit_learn_and_pynanoflann_imports_after_it():
    """The KNN search takes nanoflann's compiled tree without pynanoflann's scikit-learn
    interface (1.5 s of imports), and ``import pynanoflann`` afterwards reuses that module (a
    second load of it aborts the process) and finds the same neighbours."""
    script = """
import sys
import numpy as np
from hrl_trpo.core.baselines import knn_neighbours
obs = np.random.default_rng(0).normal(size=(400, 4))
dist, idx = knn_neighbours(obs, 20)
assert "sklearn" not in sys.modules and "pynanoflann" not in sys.modules
from pynanoflann import KDTree
tree = KDTree(n_neighbors=20, metric="l2")
tree.fit(obs)
d, i = tree.kneighbors(obs)
assert np.array_equal(d, dist) and np.array_equal(i, idx), "other neighbours"
print("ok")
"""
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout == "ok\n"


def test_knn_edge_cases():
    q = np.array([3.0])
    np.testing.assert_array_equal(knn_baseline(np.zeros((1, 2)), q, 50, 10.0, True), [0.0])
    np.testing.assert_array_equal(knn_baseline(np.zeros((1, 2)), q, 50, 10.0, False), q)
    obs2, q2 = np.array([[0.0], [1.0]]), np.array([1.0, 5.0])
    np.testing.assert_array_equal(knn_baseline(obs2, q2, 50, 10.0, True), [5.0, 1.0])
    assert knn_baseline(np.zeros((0, 4)), np.zeros(0), 50, 10.0, False).shape == (0,)
    far = np.array([[0.0], [1e3], [3e3]])
    np.testing.assert_array_equal(
        knn_baseline(far, np.array([1.0, 2.0, 3.0]), k=2, alpha=10.0, leave_one_out=True),
        [2.0, 1.0, 2.0],
    )
    with pytest.raises(ValueError, match="k must be"):
        knn_baseline(obs2, q2, 0, 10.0, False)


def test_knn_baseline_object_ignores_time():
    rng = np.random.default_rng(1)
    obs, q = rng.normal(size=(40, 2)), rng.normal(size=40)
    b = KNNBaseline(k=5, alpha=2.0, leave_one_out=True)(obs, rng.integers(0, 9, 40), q)
    np.testing.assert_array_equal(b, knn_baseline(obs, q, 5, 2.0, True))


def episode_timesteps(lengths: list[int]) -> np.ndarray:
    return np.concatenate([np.arange(n) for n in lengths])


def test_linear_features_layout():
    obs = np.array([[1.0, -20.0], [0.5, 30.0]])
    x = linear_features(obs, np.array([0, 150]))
    np.testing.assert_array_equal(
        x,
        [
            [1.0, -10.0, 1.0, 100.0, 0.0, 0.0, 0.0, 1.0],
            [0.5, 10.0, 0.25, 100.0, 1.5, 2.25, 3.375, 1.0],
        ],
    )


def test_linear_fit_equals_lstsq():
    rng = np.random.default_rng(2)
    t = episode_timesteps([200, 57, 143, 12, 88])
    obs = rng.normal(size=(len(t), 4)) * [1.0, 2.0, 0.2, 1.5]
    q = (1 - 0.99 ** (200 - t)) / 0.01 + obs @ [1.0, -2.0, 0.5, 0.1] + rng.normal(size=len(t))
    x = linear_features(obs, t)
    exact = np.linalg.lstsq(x, q, rcond=None)[0]
    np.testing.assert_allclose(fit_ridge(x, q, reg_coeff=0.0), exact, rtol=1e-7, atol=1e-8)

    reg = 1e-2
    augmented = np.vstack([x, np.sqrt(reg) * np.eye(x.shape[1])])
    ridge = np.linalg.lstsq(augmented, np.concatenate([q, np.zeros(x.shape[1])]), rcond=None)[0]
    np.testing.assert_allclose(fit_ridge(x, q, reg_coeff=reg), ridge, rtol=1e-8, atol=1e-10)

    b = LinearFeatureBaseline(reg_coeff=reg)(obs, t, q)
    np.testing.assert_allclose(b, x @ ridge, rtol=1e-8)
    assert explained_variance(b, q) > 0.9


def test_ridge_raises_regularisation_while_not_finite(monkeypatch):
    x = np.random.default_rng(3).normal(size=(30, 3))
    y = x @ [1.0, 2.0, 3.0]
    regs: list[float] = []
    lstsq = np.linalg.lstsq

    def flaky(a, b, rcond=None):
        regs.append(float(a[0, 0] - (x.T @ x)[0, 0]))
        coeffs = lstsq(a, b, rcond=rcond)
        return (np.full(3, np.nan), *coeffs[1:]) if len(regs) < 3 else coeffs

    monkeypatch.setattr(baselines.np.linalg, "lstsq", flaky)
    coeffs = fit_ridge(x, y, reg_coeff=1e-5)
    np.testing.assert_allclose(regs, [1e-5, 1e-4, 1e-3], rtol=1e-6)
    np.testing.assert_allclose(coeffs, [1.0, 2.0, 3.0], rtol=1e-4)


def smooth_batch(seed: int, n: int = 5000) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    s = rng.uniform(-1, 1, size=(n, 4)) * [1.0, 3.0, 0.5, 2.0] + [0.0, 5.0, 0.0, -1.0]
    z = (s - [0.0, 5.0, 0.0, -1.0]) / [1.0, 3.0, 0.5, 2.0]
    f = np.sin(2 * z[:, 0]) + z[:, 1] ** 2 - z[:, 2] * z[:, 3]
    return s, 50.0 + 20.0 * f + 2.0 * rng.normal(size=n)


def test_ridge_gives_up_after_the_given_attempts(monkeypatch):
    x = np.random.default_rng(3).normal(size=(30, 3))
    calls: list[int] = []

    def never(a, b, rcond=None):
        calls.append(1)
        return np.full(3, np.nan), None, 3, None

    monkeypatch.setattr(baselines.np.linalg, "lstsq", never)
    assert np.isnan(fit_ridge(x, x[:, 0], attempts=2)).all() and len(calls) == 2
    calls.clear()
    fit_ridge(x, x[:, 0])
    assert len(calls) == 5


def test_default_baseline_settings():
    """rllab's ridge coefficient 1e-5; the value network's 32-32 tanh layers, Glorot-uniform
    weights, zero biases and 25 L-BFGS steps per call."""
    assert LinearFeatureBaseline().reg_coeff == 1e-5
    assert make_baseline("linear", 4) == LinearFeatureBaseline(1e-5)
    mlp = make_baseline("mlp", 6, generator=torch.Generator().manual_seed(0))
    assert isinstance(mlp, MLPBaseline) and mlp.iterations == 25
    layers = [m for m in mlp.net if isinstance(m, torch.nn.Linear)]
    assert [tuple(m.weight.shape) for m in layers] == [(32, 6), (32, 32), (1, 32)]
    assert [type(m) for m in mlp.net].count(torch.nn.Tanh) == 2
    for i, m in enumerate(layers):
        bound = np.sqrt(6.0 / sum(m.weight.shape))
        w = m.weight.detach().abs()
        assert float(w.max()) <= bound and not m.bias.detach().any()
        if i < 2:  # 192 and 1024 weights: some lie near the bound
            assert float(w.max()) > 0.9 * bound


def test_mlp_fits_a_smooth_target_and_warm_starts():
    obs, q = smooth_batch(0)
    t = np.zeros(len(q), dtype=np.int64)
    mlp = MLPBaseline(4, torch.Generator().manual_seed(0))
    ev = [explained_variance(mlp(obs, t, q), q) for _ in range(3)]
    assert ev[-1] > 0.9
    assert ev[0] <= ev[1] + 1e-9 and ev[1] <= ev[2] + 1e-9
    fresh_obs, fresh_q = smooth_batch(1)
    assert explained_variance(mlp(fresh_obs, t, fresh_q), fresh_q) > 0.9


def test_mlp_standardises_each_input_feature():
    """A target that depends on a feature a million times smaller than the other: fitted
    only if every feature is scaled by its own spread. The fit is on Q's scale and level, not
    just correlated with it (explained variance ignores an offset)."""
    rng = np.random.default_rng(6)
    z = rng.uniform(-1, 1, size=(300, 2))
    obs = z * [1e-3, 1e3]
    q = 50.0 + 20.0 * np.sin(2 * z[:, 0]) + 0.1 * rng.normal(size=300)
    mlp = MLPBaseline(2, torch.Generator().manual_seed(0), hidden=(8,))
    b = mlp(obs, np.zeros(300, dtype=np.int64), q)
    assert explained_variance(b, q) > 0.95
    assert np.mean((q - b) ** 2) < 0.05 * np.var(q)


def test_mlp_is_deterministic_given_the_generator():
    obs, q = smooth_batch(2, n=500)
    t = np.zeros(len(q), dtype=np.int64)
    runs = [MLPBaseline(4, torch.Generator().manual_seed(s), hidden=(8,)) for s in (7, 7, 8)]
    out = [[m(obs, t, q) for _ in range(2)] for m in runs]
    np.testing.assert_array_equal(out[0], out[1])
    assert not np.array_equal(out[0][1], out[2][1])


def test_explained_variance_by_hand():
    """``1 - Var(q - b) / Var(q)``: Var(q) = 1.25 for q = 1, 2, 3, 4."""
    q = np.array([1.0, 2.0, 3.0, 4.0])
    cases = [
        (q, 1.0),  # b = q
        (q + 5.0, 1.0),  # an offset: Var, not the mean square, of q - b
        (np.full(4, q.mean()), 0.0),  # b = mean
        (np.zeros(4), 0.0),  # no baseline
        (np.array([1.0, 1.0, 3.0, 3.0]), 0.8),  # Var(q - b) = Var(0, 1, 0, 1) = 0.25
        (np.array([2.0, 1.0, 4.0, 3.0]), 0.2),  # Var(-1, 1, -1, 1) = 1
        (2 * q, 0.0),  # Var(-q) = Var(q)
        (-q, -3.0),  # worse than no baseline: Var(2q) = 4 Var(q)
        (np.array([4.0, 3.0, 2.0, 1.0]), -3.0),  # Var(-3, -1, 1, 3) = 5
    ]
    for b, expected in cases:
        assert explained_variance(b, q) == pytest.approx(expected, abs=1e-12), b
    rng = np.random.default_rng(4)
    y, b = rng.normal(size=100), rng.normal(size=100)
    assert explained_variance(b, y) == pytest.approx(1 - np.var(y - b) / np.var(y), rel=1e-12)
    assert np.isnan(explained_variance(y, np.ones(100)))


def test_knn_defaults_are_the_thesis_values():
    """k = 50 and alpha = 10 (Fig. 3.1), the sample itself included: the schema's defaults (the
    only place they live) reach the learner's baseline."""
    rng = np.random.default_rng(5)
    obs, q = rng.normal(size=(300, 2)), rng.normal(size=300)
    expected = brute_knn(obs, q, 50, 10.0, False)
    np.testing.assert_allclose(knn_baseline(obs, q, 50, 10.0, False), expected, rtol=1e-10)
    cfg = OmegaConf.structured(Config(algo=KNNConfig(), env=EnvConfig(id="CartPole-v0")))
    env = gym.make("CartPole-v0", disable_env_checker=True)
    learner = TRPOLearner(cfg, env, np.random.default_rng(0), torch.Generator().manual_seed(0))
    env.close()
    assert learner.baseline == KNNBaseline(50, 10.0, False)
    other = knn_baseline(obs, q, 50, 1.0, False)
    assert np.abs(other - expected).max() > 1e-3  # alpha matters on these data


def test_mlp_settings_are_passed_through():
    obs, q = smooth_batch(3, n=400)
    t = np.zeros(len(q), dtype=np.int64)
    net = MLPBaseline(4, torch.Generator().manual_seed(0), hidden=(8, 3)).net
    shapes = [tuple(m.weight.shape) for m in net if isinstance(m, torch.nn.Linear)]
    assert shapes == [(8, 4), (3, 8), (1, 3)]
    one, many = (
        MLPBaseline(4, torch.Generator().manual_seed(0), hidden=(8,), iterations=n) for n in (1, 25)
    )
    ev_one, ev_many = explained_variance(one(obs, t, q), q), explained_variance(many(obs, t, q), q)
    assert ev_one < ev_many - 0.05, (ev_one, ev_many)


def test_mlp_fit_with_non_finite_targets_is_undone():
    obs, q = smooth_batch(4, n=200)
    t = np.zeros(len(q), dtype=np.int64)
    mlp = MLPBaseline(4, torch.Generator().manual_seed(0), hidden=(8,))
    mlp(obs, t, q)
    before = {k: v.clone() for k, v in mlp.net.state_dict().items()}
    bad = q.copy()
    bad[7] = np.inf
    with np.errstate(invalid="ignore"):  # inf - inf in the standardisation: NaN targets
        mlp(obs, t, bad)
    after = mlp.net.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)


def test_make_baseline():
    gen = torch.Generator().manual_seed(0)
    assert make_baseline("none", 4) is None
    assert make_baseline("knn", 4, knn=KNNBaseline(7, 2.0, True)) == KNNBaseline(7, 2.0, True)
    assert isinstance(make_baseline("linear", 4), LinearFeatureBaseline)
    mlp = make_baseline("mlp", 6, generator=gen)
    assert isinstance(mlp, MLPBaseline)
    assert mlp(np.zeros((3, 6)), np.arange(3), np.arange(3.0)).shape == (3,)
    with pytest.raises(ValueError, match="'knnn'"):
        make_baseline("knnn", 4)
    with pytest.raises(ValueError, match="Generator"):
        make_baseline("mlp", 4)
    with pytest.raises(ValueError) as missing:
        make_baseline("knn", 4)
    assert str(missing.value) == (
        "baseline='knn' needs its settings: knn=KNNBaseline(k, alpha, ...)"
    )


def test_knn_baseline_reduces_gradient_variance_on_cartpole():
    """Trace of the covariance of ``g = mean[grad log pi * A]`` over 30 independent batches of
    ~1000 steps at a fixed theta, with ``A = Q`` and with ``A = Q - b_knn`` on the same batches.
    Measured ratios (knn / none) at seed 0: 0.526 (zero init) and 0.493 (random theta); over
    seeds 0-3: 0.07-0.53. The upper bound 0.75 fails for a baseline that does not reduce the
    variance (b = 0 gives 1, b = mean(Q) 1.09 and 0.88); the lower bound 0.25 fails for one that
    reproduces Q itself (b = Q zeroes every advantage and the gradient: ratio 0)."""
    env = gym.make("CartPole-v0", disable_env_checker=True)
    env.reset(seed=0)
    policy = make_policy(env.observation_space, env.action_space)
    rng = np.random.default_rng(0)
    thetas = [
        torch.zeros(policy.num_params, dtype=torch.float64),
        torch.as_tensor(rng.normal(size=policy.num_params) * 0.5),
    ]
    for theta in thetas:
        grads: dict[str, list[np.ndarray]] = {"none": [], "knn": []}
        for _ in range(30):
            batch = sample_episodes(env, policy.actor(theta, rng), 1000)
            q = discounted_returns(batch.rewards, batch.lengths, 0.99)
            obs, actions = torch.as_tensor(batch.obs), torch.as_tensor(batch.actions)
            for name, adv in (
                ("none", q),
                ("knn", q - knn_baseline(batch.obs, q, 50, 10.0, False)),
            ):
                pb = make_policy_batch(policy, theta, obs, actions, torch.as_tensor(adv))
                grads[name].append(surrogate_grad(policy, theta, pb).numpy())
        var = {name: np.trace(np.cov(np.stack(g), rowvar=False)) for name, g in grads.items()}
        assert 0.25 * var["none"] < var["knn"] < 0.75 * var["none"], var


def test_knn_neighbours_include_the_sample_itself_by_default():
    rng = np.random.default_rng(7)
    obs = rng.normal(size=(60, 3))
    dist, idx = knn_neighbours(obs, 4)
    d_full = cdist(obs, obs)
    np.testing.assert_array_equal(idx[:, 0], np.arange(60))
    np.testing.assert_array_equal(dist[:, 0], 0.0)
    np.testing.assert_allclose(dist, np.sort(d_full, axis=1)[:, :4], rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize(("n", "k"), [(1, 50), (0, 5)])
def test_knn_neighbours_without_any_neighbour_are_empty_and_index_arrays(n, k):
    """Leave-one-out with at most one sample: ``(n, 0)`` distances and integer indices that
    index Q like any neighbour set."""
    dist, idx = knn_neighbours(np.zeros((n, 2)), k, leave_one_out=True)
    assert dist.shape == idx.shape == (n, 0)
    assert dist.dtype == np.float64 and idx.dtype == np.int64
    assert np.arange(3.0)[idx].shape == (n, 0)


@pytest.mark.parametrize("dtype", [np.float32, np.int64])
def test_knn_neighbours_search_in_float64_whatever_the_dtype_of_the_states(dtype):
    """float32 observations (every gymnasium env's) are searched as float64: a float32 tree
    would round the distances and could pick other neighbours."""
    obs = (np.random.default_rng(0).normal(size=(400, 4)) * 50).astype(dtype)
    dist, idx = knn_neighbours(obs, 20)
    want_d, want_i = knn_neighbours(obs.astype(np.float64), 20)
    assert dist.dtype == np.float64
    np.testing.assert_array_equal(dist, want_d)
    np.testing.assert_array_equal(idx, want_i)


@pytest.mark.parametrize("dtype", [np.int64, np.float32])
def test_knn_baseline_is_float64_whatever_the_dtype_of_q(dtype):
    """With and without neighbours (the one-sample leave-one-out batch gets b = 0)."""
    obs = np.array([[0.0], [1.0], [3.0]])
    q = np.array([1, 2, 4], dtype=dtype)
    for o, qq, loo in ((obs, q, False), (obs, q, True), (obs[:1], q[:1], True)):
        b = knn_baseline(o, qq, 2, 1.0, loo)
        assert b.dtype == np.float64, (len(o), loo)
        expected = brute_knn(o, qq.astype(np.float64), 2, 1.0, loo) if len(o) > 1 else [0.0]
        np.testing.assert_allclose(b, expected, rtol=1e-12)


def test_linear_features_of_float32_inputs_are_computed_in_float64():
    """CartPole's states are float32: the squares and powers of t are those of the float64
    values, not float32 products rounded again."""
    rng = np.random.default_rng(8)
    obs = rng.normal(size=(50, 4)).astype(np.float32) * 3
    t = rng.integers(0, 200, size=50).astype(np.float32)
    x = linear_features(obs, t)
    s, tt = np.clip(obs.astype(np.float64), -10, 10), t.astype(np.float64)[:, None] / 100
    expected = np.concatenate([s, s**2, tt, tt**2, tt**3, np.ones((50, 1))], axis=1)
    assert x.dtype == np.float64
    np.testing.assert_array_equal(x, expected)


def test_fit_ridge_default_regularisation_is_rllab_1e_5():
    """On few, nearly collinear samples the ridge term decides the fit: the default must be
    the 1e-5 solve, not one with a larger coefficient."""
    rng = np.random.default_rng(9)
    base = rng.normal(size=(8, 1))
    x = np.hstack([base, base + 1e-3 * rng.normal(size=(8, 1)), np.ones((8, 1))])
    y = rng.normal(size=8)
    reg = 1e-5
    augmented = np.vstack([x, np.sqrt(reg) * np.eye(3)])
    ridge = np.linalg.lstsq(augmented, np.concatenate([y, np.zeros(3)]), rcond=None)[0]
    np.testing.assert_allclose(fit_ridge(x, y), ridge, rtol=1e-6)
    assert np.abs(fit_ridge(x, y, reg_coeff=1e-2) - ridge).max() > 1e-2  # reg matters here


def test_mlp_input_with_a_spread_at_the_standardisation_floor_stays_finite():
    """A feature whose spread is exactly 1e-8 (the floor added to every std) is scaled to
    about +-1/2, not divided by zero."""
    rng = np.random.default_rng(10)
    z = rng.uniform(-1, 1, size=300)
    tiny = np.tile([1e-8, -1e-8], 150)
    assert np.std(tiny) == 1e-8
    obs = np.stack([z, tiny], axis=1)
    q = 3.0 + np.sin(2 * z)
    b = MLPBaseline(2, torch.Generator().manual_seed(0), hidden=(8,))(obs, np.zeros(300), q)
    assert np.isfinite(b).all()
    assert explained_variance(b, q) > 0.95


def test_mlp_result_does_not_depend_on_the_input_dtypes():
    """float32 states (CartPole's) and Q give exactly the fit of the same values in float64:
    the standardisation statistics are float64."""
    obs, q = smooth_batch(11, n=300)
    obs32, q32 = obs.astype(np.float32), q.astype(np.float32)
    t = np.zeros(300, dtype=np.int64)
    runs = [MLPBaseline(4, torch.Generator().manual_seed(3), hidden=(8,)) for _ in range(2)]
    np.testing.assert_array_equal(
        runs[0](obs32, t, q32), runs[1](obs32.astype(np.float64), t, q32.astype(np.float64))
    )


def test_mlp_fits_states_far_from_the_origin():
    """States offset by a thousand of their spreads: centred before the network sees them."""
    obs, q = smooth_batch(12, n=1000)
    t = np.zeros(len(q), dtype=np.int64)
    b = MLPBaseline(4, torch.Generator().manual_seed(0))(obs + 1e3 * np.array([1, 3, 0.5, 2]), t, q)
    assert explained_variance(b, q) > 0.9


def reference_value_fit(net, obs, q, iterations):
    """The value-network baseline written out from its description: standardise states and Q
    by the batch (std + 1e-8), fit the float32 network by full-batch L-BFGS (lr 1, history 20,
    strong-Wolfe line search) on the mean squared error, undo the target standardisation."""
    x_mean, x_std = obs.mean(axis=0), obs.std(axis=0) + 1e-8
    q_mean, q_std = q.mean(), q.std() + 1e-8
    x = torch.tensor((obs - x_mean) / x_std, dtype=torch.float32)
    y = torch.tensor((q - q_mean) / q_std, dtype=torch.float32)
    opt = torch.optim.LBFGS(
        net.parameters(),
        lr=1.0,
        max_iter=iterations,
        history_size=20,
        line_search_fn="strong_wolfe",
    )

    def closure():
        opt.zero_grad()
        loss = torch.mean((net(x)[:, 0] - y) ** 2)
        loss.backward()
        return loss

    opt.step(closure)
    with torch.no_grad():
        return net(x)[:, 0].double().numpy() * q_std + q_mean


def test_mlp_equals_a_reference_lbfgs_fit_and_warm_starts():
    obs, q = smooth_batch(13, n=400)
    t = np.zeros(len(q), dtype=np.int64)
    mlp = MLPBaseline(4, torch.Generator().manual_seed(0), hidden=(16,), iterations=40)
    net = copy.deepcopy(mlp.net)
    for _ in range(2):  # the second call continues from the first fit
        np.testing.assert_allclose(mlp(obs, t, q), reference_value_fit(net, obs, q, 40), rtol=1e-9)


def test_make_baseline_mlp_is_initialised_by_the_given_generator():
    """The network's initial weights are drawn from the caller's generator (reproducible
    runs), exactly as constructing the baseline directly."""
    made = make_baseline("mlp", 3, generator=torch.Generator().manual_seed(4))
    direct = MLPBaseline(3, torch.Generator().manual_seed(4))
    for a, b in zip(made.net.parameters(), direct.net.parameters(), strict=True):
        assert torch.equal(a, b)


def test_make_baseline_mlp_without_generator_error_wording():
    msg = "baseline='mlp' needs a torch.Generator to initialise its network"
    with pytest.raises(ValueError, match=f"^{re.escape(msg)}$"):
        make_baseline("mlp", 4)
