"""The compiled closed-form maths (hrl_trpo/core/softmax_kernels.py) against the numpy code it
compiles: the same bits for any runs, shapes and paddings, features that are all zero (whose sums
are zeros of either sign), runs left out, and gradients that stop CG at once; and the same bits
of the policies' log-probabilities, the line search's surrogates and KLs, and WGPPI's distances,
including logits that overflow."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hrl_trpo.core import softmax_kernels, softmax_trpo
from hrl_trpo.core.step import RESIDUAL_TOL, conjugate_gradient
from hrl_trpo.core.wgppi import GradientMemory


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
        got = softmax_kernels.fisher_vector_products(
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
        compiled = softmax_kernels.conjugate_gradients(
            b.feats, b.prob_old, b.lengths, g, 10, damping, active, RESIDUAL_TOL, maths._padded
        )
        assert _bits(compiled) == _bits(numpy_cg)
        assert not compiled[~active].any()


def test_the_compiled_product_sums_over_the_padding_as_numpy_does() -> None:
    """Where numpy's state sums run over the padding (``padded``), its zero features times a
    non-finite term are NaN there: the compiled product adds them too, so a run whose padding
    holds an inf probability comes out NaN from both, and the other runs as they were."""
    rng = np.random.default_rng(5)
    b, maths = _batches(rng, 7, 3, 3, zero=False)
    assert maths._padded
    short = int(np.argmin(b.lengths))
    b.prob_old[0, short, b.lengths[short] :] = np.inf
    v = rng.normal(size=(7, 4 * 3))
    with np.errstate(invalid="ignore"):  # inf - inf and 0 * inf, as intended
        want = softmax_trpo.fisher_vector_products(b, v, 0.1)
    got = softmax_kernels.fisher_vector_products(b.feats, b.prob_old, b.lengths, v, 0.1, True)
    assert _bits(got) == _bits(want)
    assert np.isnan(got[short]).all() and np.isfinite(np.delete(got, short, axis=0)).all()


def test_a_non_finite_gradient_leaves_its_run_where_numpy_does() -> None:
    rng = np.random.default_rng(9)
    b, maths = _batches(rng, 3, 4, 2, zero=False)
    g = softmax_trpo.raw_gradients(b)
    g[1, 2] = np.nan
    active = np.ones(3, dtype=bool)
    want = conjugate_gradient(
        lambda p, rows: softmax_trpo.fisher_vector_products(b, p, 0.1), maths.dot, g, 10, active
    )
    got = softmax_kernels.conjugate_gradients(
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


def _numpy_only(monkeypatch: pytest.MonkeyPatch) -> None:
    """The numpy code alone, as where numba is not loaded; unpatched, the kernels run (this
    file's import loads numba)."""
    assert softmax_trpo._compiled() is softmax_kernels
    monkeypatch.setattr(softmax_trpo, "_compiled", lambda: None)


def _of(rng: np.random.Generator, runs: int, dim: int, actions: int, scale: float):
    lengths = rng.integers(1, 60, runs)
    obs = [rng.normal(size=(n, dim)) for n in lengths]
    obs[0][:, :] = 0.0  # every logit 0: ties between the actions
    acts = [rng.integers(0, actions, n) for n in lengths]
    adv = [rng.normal(size=n) for n in lengths]
    thetas = rng.normal(size=(runs, (dim + 1) * actions)) * scale
    return thetas, (obs, acts, adv)


@pytest.mark.parametrize("actions", [2, 3, 5])
@pytest.mark.filterwarnings("ignore:overflow encountered", "ignore:invalid value encountered")
def test_log_probabilities_and_line_search_values_have_the_numpy_bits(
    actions: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The batches' log-probabilities, and every candidate's surrogate and KL, compiled and by
    numpy; a scale of 1e308 makes logits overflow to inf, and so NaN values."""
    rng = np.random.default_rng(actions)
    for trial in range(8):
        runs, dim, scale = (
            int(rng.integers(1, 6)),
            int(rng.integers(1, 5)),
            [0.5, 3.0, 1e308][trial % 3],
        )
        thetas, data = _of(rng, runs, dim, actions, scale)
        rows = np.flatnonzero(rng.random(runs) < 0.7)
        rows = rows if len(rows) else np.arange(1)  # the line search asks for runs, never none
        step = rng.normal(size=(len(rows), 1, thetas.shape[1])) * scale
        candidates = thetas[rows, None] + np.array([1.0, 0.5, 0.25])[:, None] * step
        compiled = softmax_trpo.SoftmaxBatches.of(thetas, *data)
        got = softmax_trpo._surrogate_and_kl(compiled, rows, candidates)
        with monkeypatch.context() as m:
            _numpy_only(m)
            numpy = softmax_trpo.SoftmaxBatches.of(thetas, *data)
            want = softmax_trpo._surrogate_and_kl(numpy, rows, candidates)
        assert _bits(compiled.dist_old) == _bits(numpy.dist_old)
        assert all(_bits(g) == _bits(w) for g, w in zip(got, want, strict=True))
        if scale == 1e308:
            assert not np.isfinite(want[1]).all() or not np.isfinite(numpy.dist_old).all()


@pytest.mark.parametrize("actions", [2, 3])
def test_wgppi_distances_have_the_numpy_bits(actions: int, monkeypatch: pytest.MonkeyPatch) -> None:
    """Each run's distances to its memory (slots reused, batches of every length), compiled
    and by numpy, at every weighting."""
    rng = np.random.default_rng(10 + actions)
    runs, dim = 3, 4
    memories = [GradientMemory(4) for _ in range(runs)]
    thetas = rng.normal(size=(runs, (dim + 1) * actions))
    for i in range(9):
        thetas = thetas + 0.3 * rng.normal(size=thetas.shape) * (i % 3 != 2)
        _, data = _of(rng, runs, dim, actions, 1.0)
        b = softmax_trpo.SoftmaxBatches.of(thetas, *data)
        softmax_trpo.wgppi_gradients(thetas, b, softmax_trpo.raw_gradients(b), memories, 50.0)
        for r, memory in enumerate(memories):
            ring = softmax_trpo._ring(memory)
            got = softmax_trpo._symmetric_kl(thetas[r], b, r, ring)
            with monkeypatch.context() as m:
                _numpy_only(m)
                want = softmax_trpo._symmetric_kl(thetas[r], b, r, ring)
            assert _bits(got) == _bits(want), (i, r)
            assert len(got) == min(i + 1, 4) and not math.isnan(got.sum())
