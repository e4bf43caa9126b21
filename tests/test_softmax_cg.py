"""The compiled closed-form conjugate gradient (hrl_trpo/core/softmax_cg.py) against the numpy
code it compiles: the same bits for any runs, shapes and paddings, features that are all zero
(whose sums are zeros of either sign), runs left out, and gradients that stop CG at once."""

from __future__ import annotations

import numpy as np
import pytest

from hrl_trpo.core import softmax_cg, softmax_trpo
from hrl_trpo.core.step import RESIDUAL_TOL, conjugate_gradient


def _batches(rng: np.random.Generator, runs: int, dim: int, actions: int, zero: bool):
    lengths = rng.integers(1, 90, runs)
    obs = [rng.normal(size=(n, dim)) * rng.choice([0.01, 1.0, 10.0]) for n in lengths]
    if zero:
        for o in obs:
            o[:, 0] = 0.0
    acts = [rng.integers(0, actions, n) for n in lengths]
    adv = [rng.normal(size=n) for n in lengths]
    thetas = rng.normal(size=(runs, (dim + 1) * actions)) * rng.choice([0.1, 1.0, 5.0])
    b = softmax_trpo.SoftmaxBatches.of(thetas, obs, acts, adv)
    return b, softmax_trpo.ClosedFormMaths(b, thetas)


def _bits(a: np.ndarray) -> bytes:
    return np.ascontiguousarray(a).tobytes()


@pytest.mark.parametrize("runs", [1, 2, 3, 4, 7])
def test_compiled_fisher_products_and_cg_have_the_numpy_bits(runs: int) -> None:
    rng = np.random.default_rng(runs)
    for trial in range(12):
        dim, actions = int(rng.integers(1, 6)), int(rng.integers(2, 5))
        b, maths = _batches(rng, runs, dim, actions, zero=trial % 3 == 0)
        v = rng.normal(size=(runs, (dim + 1) * actions))
        damping = float(rng.choice([0.0, 0.1]))
        want = softmax_trpo.fisher_vector_products(b, v, damping)
        got = softmax_cg.fisher_vector_products(
            b.feats, b.prob_old, b.lengths, v, damping, maths._padded
        )
        assert _bits(got) == _bits(want)
        g = softmax_trpo.raw_gradients(b)
        g[0] *= trial % 4 != 1  # a zero gradient: CG stops before its first product
        active = rng.random(runs) > 0.25
        numpy_cg = conjugate_gradient(
            lambda p, rows, d=damping, b=b: softmax_trpo.fisher_vector_products(b, p, d),
            maths.dot,
            g,
            10,
            active,
        )
        compiled = softmax_cg.conjugate_gradients(
            b.feats, b.prob_old, b.lengths, g, 10, damping, active, RESIDUAL_TOL, maths._padded
        )
        assert _bits(compiled) == _bits(numpy_cg)
        assert not compiled[~active].any()


def test_a_non_finite_gradient_leaves_its_run_where_numpy_does() -> None:
    rng = np.random.default_rng(9)
    b, maths = _batches(rng, 3, 4, 2, zero=False)
    g = softmax_trpo.raw_gradients(b)
    g[1, 2] = np.nan
    active = np.ones(3, dtype=bool)
    want = conjugate_gradient(
        lambda p, rows: softmax_trpo.fisher_vector_products(b, p, 0.1), maths.dot, g, 10, active
    )
    got = softmax_cg.conjugate_gradients(
        b.feats, b.prob_old, b.lengths, g, 10, 0.1, active, RESIDUAL_TOL, maths._padded
    )
    assert _bits(got) == _bits(want)
    assert np.isfinite(got[[0, 2]]).all()


def test_the_backend_solves_with_the_compiled_cg_once_numba_is_loaded() -> None:
    """The step's backend takes the compiled CG where numba is loaded (as here: this file
    imports it), and its answer is the generic CG's with its own products."""
    rng = np.random.default_rng(3)
    b, maths = _batches(rng, 5, 4, 2, zero=False)
    g = softmax_trpo.raw_gradients(b)
    live = np.ones(5, dtype=bool)
    solved = maths.solve(g, 10, 0.1, live)
    assert solved is not None
    generic = conjugate_gradient(lambda p, rows: maths.fvp(p, 0.1, rows), maths.dot, g, 10, live)
    assert _bits(solved) == _bits(generic)
