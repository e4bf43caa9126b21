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
def _state_terms(feats: Array, prob: Array, r: int, v: Array, states: int, u: Array) -> None:
    """Run ``r``'s ``p * dz - p (p . dz)`` of each of its first ``states`` states into ``u[:A]``
    (``u[A]`` holds ``p . dz``): each state's operations in the numpy code's order, states
    innermost, where the loops vectorise."""
    dims, actions = feats.shape[0], prob.shape[0]
    for a in range(actions):
        c = v[a]
        for s in range(states):
            u[a, s] = feats[0, r, s] * c
        for d in range(1, dims):
            c = v[d * actions + a]
            for s in range(states):
                u[a, s] += feats[d, r, s] * c
        for s in range(states):
            u[a, s] = prob[a, r, s] * u[a, s]
    total = u[actions]
    for s in range(states):
        total[s] = u[0, s] + 0.0  # softmax.plane_sum: from 0
    for a in range(1, actions):
        for s in range(states):
            total[s] += u[a, s]
    for a in range(actions):
        for s in range(states):
            u[a, s] = u[a, s] - prob[a, r, s] * total[s]


@_inlined
def _state_sums(
    feats: Array, r: int, n: int, states: int, padded: bool, u: Array, acc: Array
) -> None:
    """``acc[d, a]``: the sum of ``s~_d u_a`` over run ``r``'s first ``states`` states in state
    order, the features of states from ``n`` on taken as 0; from 0.0 when ``padded`` (numpy's
    reduce starts from its identity), else from the first term (a cumsum's, which may be -0.0).
    Two sums at a time, each held in a register."""
    if states == 0:
        return
    dims, actions, real = feats.shape[0], acc.shape[1], min(n, states)
    for d in range(dims):
        f = feats[d, r, 0] if n > 0 else 0.0
        for a in range(actions):
            acc[d, a] = 0.0 + f * u[a, 0] if padded else f * u[a, 0]
        for a in range(0, actions - 1, 2):
            t0, t1 = acc[d, a], acc[d, a + 1]
            for s in range(1, real):
                f = feats[d, r, s]
                t0 += f * u[a, s]
                t1 += f * u[a + 1, s]
            acc[d, a], acc[d, a + 1] = t0, t1
        if actions % 2:
            t0 = acc[d, actions - 1]
            for s in range(1, real):
                t0 += feats[d, r, s] * u[actions - 1, s]
            acc[d, actions - 1] = t0
        for s in range(max(n, 1), states):  # the padding
            for a in range(actions):
                acc[d, a] += 0.0 * u[a, s]


@_inlined
def _fvp(
    feats: Array, prob: Array, r: int, n: int, padded: bool, v: Array, damping: float,
    out: Array, u: Array, acc: Array,
) -> None:  # fmt: skip
    """Run ``r``'s ``(F + damping I) v`` into ``out`` (P,): its ``n`` states, summed as numpy
    sums them (``padded``: over every padded state, padding's features taken as 0); ``u``
    ``(A + 1, width)`` and ``acc`` ``(features, A)`` are scratch."""
    dims, actions = feats.shape[0], prob.shape[0]
    states = feats.shape[2] if padded else n
    _state_terms(feats, prob, r, v, states, u)
    _state_sums(feats, r, n, states, padded, u, acc)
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
    u, acc = np.empty((actions + 1, feats.shape[2])), np.empty((dims, actions))
    for r in range(runs):
        _fvp(feats, prob, r, lengths[r], padded, v[r], damping, out[r], u, acc)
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
    u, acc = np.empty((actions + 1, feats.shape[2])), np.empty((dims, actions))
    q = np.empty(params)
    for r in range(runs):
        if not active[r]:
            continue
        res, p = g[r].copy(), g[r].copy()
        rdotr = _dot(res, res)
        for _ in range(iters):
            if rdotr <= tol:
                break
            _fvp(feats, prob, r, lengths[r], padded, p, damping, q, u, acc)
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
    z, top = np.empty((actions, len(wi), width)), np.empty(width)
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
        top[:] = z[0, g]
        for a in range(1, actions):
            for s in range(width):
                top[s] = _larger(top[s], z[a, g, s])
        for a in range(actions):
            for s in range(width):
                z[a, g, s] -= top[s]
    return z


@_compiled
def kl_means(dist: Array, prob: Array, fi: Array, q: Array, lengths: Array) -> Array:
    """Per row ``g`` of log-probability planes ``q (A, G, N)``, the mean over its first
    ``lengths[g]`` states of ``KL(p || q)``, ``p`` the planes ``dist[:, fi[g]]`` (``prob =
    exp(dist)``): ``softmax.kl``, then its in-order sum (``softmax_trpo._prefix_mean``)."""
    actions = q.shape[0]
    out = np.empty(len(fi))
    t = np.empty(q.shape[2])
    for g in range(len(fi)):
        f, n = fi[g], lengths[g]
        for s in range(n):  # each state's KL, states innermost (where the loops vectorise)
            t[s] = prob[0, f, s] * (dist[0, f, s] - q[0, g, s]) + 0.0
        for a in range(1, actions):
            for s in range(n):
                t[s] += prob[a, f, s] * (dist[a, f, s] - q[a, g, s])
        acc = t[0] if n > 0 else 0.0
        for s in range(1, n):
            acc += t[s]
        out[g] = acc / n
    return out
