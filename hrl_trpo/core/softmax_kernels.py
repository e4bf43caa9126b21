"""The closed-form maths of :mod:`hrl_trpo.core.softmax_trpo` compiled (numba), with the operations
of the numpy code in the same order, so the same bits (tests/test_softmax_kernels.py holds them
to the numpy code): every run's conjugate gradient ``(F + damping I)^-1 g`` in one call, and
the logits and in-order KL means of the batches' log-probabilities, the line search's candidates
and WGPPI's distances (eq. 3.8), around numpy's exponentials and logarithms.

The numpy code's Fisher-vector product is ``mean_s s~ (p * dz - p (p . dz))`` with ``dz`` added
feature by feature, the action sums plane by plane and the state means in state order; its CG
is :func:`hrl_trpo.core.step.conjugate_gradient`. Only products, sums, differences, comparisons,
quotients and square roots enter: exp and log, whose numpy and compiled versions differ, stay
numpy's (a distance's normaliser is taken between its two kernels). numba fuses no multiply into
an add, so each operation rounds as numpy's does. For 4 runs or more numpy's state sums run
over the padding too (``_outer_mean``'s blocks), adding its zero products to numpy's reduce, which
starts from 0.0 rather than a cumsum's first term: ``padded`` does as well (so a sum whose terms
are all -0.0 comes out 0.0 there, -0.0 in a cumsum, as numpy's).

Imported only where numba is loaded already (the array backends load it): a short run of one
gymnasium env never pays numba's import.
"""

from __future__ import annotations

import numpy as np

from hrl_trpo.jit import compiled

Array = np.ndarray

_compiled = compiled(error_model="numpy")  # numpy's float errors: inf and NaN, no raise
_inlined = compiled(error_model="numpy", inline="always")  # a helper, inlined where called


@_inlined
def _fvp(
    feats: Array, prob: Array, r: int, n: int, padded: bool, v: Array, damping: float,
    out: Array, z: Array, u: Array, acc: Array,
) -> None:  # fmt: skip
    """Run ``r``'s ``(F + damping I) v`` into ``out`` (P,): its ``n`` states, summed as numpy
    sums them (``padded``: over every padded state, padding's features taken as 0)."""
    dims, actions = feats.shape[0], prob.shape[0]
    states = feats.shape[2] if padded else n
    for s in range(states):
        for a in range(actions):
            dz = feats[0, r, s] * v[a]
            for d in range(1, dims):
                dz += feats[d, r, s] * v[d * actions + a]
            z[a] = prob[a, r, s] * dz
        total = z[0] + 0.0  # softmax.plane_sum: from 0
        for a in range(1, actions):
            total += z[a]
        for a in range(actions):
            u[a] = z[a] - prob[a, r, s] * total
        for d in range(dims):
            f = feats[d, r, s] if s < n else 0.0
            for a in range(actions):
                if s > 0:
                    acc[d, a] += f * u[a]
                elif padded:  # numpy's reduce starts from its identity, 0.0
                    acc[d, a] = 0.0 + f * u[a]
                else:  # a cumsum starts from its first term (which may be -0.0)
                    acc[d, a] = f * u[a]
    for d in range(dims):
        for a in range(actions):
            k = d * actions + a
            out[k] = acc[d, a] / n + damping * v[k]


@_inlined
def _dot(a: Array, b: Array) -> float:
    """``a . b`` added in order (:func:`hrl_trpo.core.step.ordered_sum` of ``a * b``)."""
    total = a[0] * b[0]
    for i in range(1, len(a)):
        total += a[i] * b[i]
    return total


@_compiled
def fisher_vector_products(
    feats: Array, prob: Array, lengths: Array, v: Array, damping: float, padded: bool
) -> Array:
    """:func:`hrl_trpo.core.softmax_trpo.fisher_vector_products` of every run, ``v (R, P)``."""
    runs, params = v.shape
    dims, actions = feats.shape[0], prob.shape[0]
    out = np.empty((runs, params))
    z, u, acc = np.empty(actions), np.empty(actions), np.empty((dims, actions))
    for r in range(runs):
        _fvp(feats, prob, r, lengths[r], padded, v[r], damping, out[r], z, u, acc)
    return out


@_compiled
def conjugate_gradients(
    feats: Array, prob: Array, lengths: Array, g: Array, iters: int, damping: float,
    active: Array, tol: float, padded: bool,
) -> Array:  # fmt: skip
    """:func:`hrl_trpo.core.step.conjugate_gradient` of every run with the closed-form product:
    each run stops on its own (residual at most ``tol``, or a curvature that is not positive and
    finite); runs not ``active`` stay 0."""
    runs, params = g.shape
    dims, actions = feats.shape[0], prob.shape[0]
    x = np.zeros((runs, params))
    z, u, acc = np.empty(actions), np.empty(actions), np.empty((dims, actions))
    q = np.empty(params)
    for r in range(runs):
        if not active[r]:
            continue
        res, p = g[r].copy(), g[r].copy()
        rdotr = _dot(res, res)
        for _ in range(iters):
            if rdotr <= tol:
                break
            _fvp(feats, prob, r, lengths[r], padded, p, damping, q, z, u, acc)
            pz = _dot(p, q)
            if not (np.isfinite(pz) and pz > 0):
                break
            alpha = rdotr / pz
            for k in range(params):
                x[r, k] = x[r, k] + alpha * p[k]
                res[k] = res[k] - alpha * q[k]
            new_rdotr = _dot(res, res)
            ratio = new_rdotr / rdotr
            for k in range(params):
                p[k] = res[k] + ratio * p[k]
            rdotr = new_rdotr
    return x


@_inlined
def _larger(a: float, b: float) -> float:
    """``np.maximum(a, b)`` of two floats: ``a`` on a tie, NaN if either is."""
    return a if a >= b or a != a else b


@_compiled
def shifted_logits(w: Array, wi: Array, feats: Array, fi: Array, width: int) -> Array:
    """Logit planes ``(A, G, width)``: row ``g`` is weights ``w[wi[g]] (D+1, A)`` on the feature
    planes ``feats[:, fi[g], :width]``, added feature by feature (``softmax_trpo._logits``),
    then shifted by each state's largest (the first half of ``softmax.log_softmax``)."""
    dims, actions = w.shape[1], w.shape[2]
    z = np.empty((actions, len(wi), width))
    for g in range(len(wi)):
        k, f = wi[g], fi[g]
        for a in range(actions):  # states innermost, where the loop vectorises
            c = w[k, 0, a]
            for s in range(width):
                z[a, g, s] = feats[0, f, s] * c
            for d in range(1, dims):
                c = w[k, d, a]
                for s in range(width):
                    z[a, g, s] += feats[d, f, s] * c
        for s in range(width):
            top = z[0, g, s]
            for a in range(1, actions):
                top = _larger(top, z[a, g, s])
            for a in range(actions):
                z[a, g, s] -= top
    return z


@_compiled
def kl_means(dist: Array, prob: Array, fi: Array, q: Array, lengths: Array) -> Array:
    """Per row ``g`` of log-probability planes ``q (A, G, N)``, the mean over its first
    ``lengths[g]`` states of ``KL(p || q)``, ``p`` the planes ``dist[:, fi[g]]`` (``prob =
    exp(dist)``): ``softmax.kl``, then its in-order sum (``softmax_trpo._prefix_mean``)."""
    actions = q.shape[0]
    out = np.empty(len(fi))
    for g in range(len(fi)):
        f, acc = fi[g], 0.0
        for s in range(lengths[g]):
            t = prob[0, f, s] * (dist[0, f, s] - q[0, g, s]) + 0.0
            for a in range(1, actions):
                t += prob[a, f, s] * (dist[a, f, s] - q[a, g, s])
            acc = t if s == 0 else acc + t
        out[g] = acc / lengths[g]
    return out
