"""The planes' log-softmax, sum and KL give what numpy's reductions over a row give, bit for bit:
the closed-form steps moved onto them without changing a number."""

from __future__ import annotations

import numpy as np
import pytest

from hrl_trpo.core.softmax import kl, log_softmax, plane_sum

ACTIONS = range(2, 8)


def _rows(actions: int, seed: int, dtype: type = np.float64) -> np.ndarray:
    """Logits (n, A) of every scale, with ties, signed zeros, infinities and NaNs among them."""
    rng = np.random.default_rng(seed)
    z = rng.normal(size=(4000, actions)) * rng.choice([1e-3, 1.0, 30.0, 800.0], size=(4000, 1))
    special = [0.0, -0.0, np.inf, -np.inf, np.nan, 1e-310, -1e-310]
    mask = rng.random(z.shape) < 0.03
    z[mask] = rng.choice(special, size=mask.sum())
    z[:50] = rng.choice([0.0, -0.0], size=(50, actions))  # all-zero rows of either sign
    z[50:60] = z[50:60, :1]  # ties
    return z.astype(dtype)


def _same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    ints = np.int64 if a.dtype == np.float64 else np.int32
    return a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a.view(ints), b.view(ints))


@pytest.mark.parametrize("dtype", [np.float64, np.float32])  # the rollout learner acts in float32
@pytest.mark.parametrize("actions", ACTIONS)
def test_log_softmax_of_planes_is_numpys_over_rows(actions: int, dtype: type) -> None:
    z = _rows(actions, actions, dtype)
    with np.errstate(all="ignore"):
        shifted = z - z.max(axis=1, keepdims=True)
        want = shifted - np.log(np.exp(shifted).sum(axis=1, keepdims=True))
        got = log_softmax(z.copy().T).T
    assert _same_bits(np.nan_to_num(got, nan=7.0), np.nan_to_num(want, nan=7.0))
    assert np.array_equal(np.isnan(got), np.isnan(want))


@pytest.mark.parametrize("actions", ACTIONS)
def test_plane_sum_and_kl_are_numpys_row_sums(actions: int) -> None:
    p, q = _rows(actions, 10 + actions), _rows(actions, 20 + actions)
    with np.errstate(all="ignore"):
        assert _same_bits(plane_sum(p.T), p.sum(axis=1))  # all -0.0 rows sum to +0.0 in both
        prob = np.exp(p)
        want = (prob * (p - q)).sum(axis=1)
        got = kl(p.T, q.T, prob.T)
    assert _same_bits(np.nan_to_num(got, nan=7.0), np.nan_to_num(want, nan=7.0))


def test_log_softmax_normalises_and_keeps_the_ordering() -> None:
    z = np.random.default_rng(0).normal(size=(3, 100)) * 50
    logp = log_softmax(z.copy())
    assert np.allclose(np.exp(logp).sum(axis=0), 1.0, atol=1e-12)
    assert np.array_equal(logp.argmax(axis=0), z.argmax(axis=0))
    assert np.all(logp <= 0.0)
