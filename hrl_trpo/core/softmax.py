"""A softmax policy's log-probabilities and KL in arrays, written once for every numpy path: the
closed-form TRPO step, the closed-form PPO step and the rollout learner's acting.

Both take *planes*, the actions on the leading axis ``(A, ...)``: a reduction over the actions
is then ``A - 1`` elementwise operations on whole planes instead of numpy's reduction along a
short last axis, several times slower. A row-major ``(n, A)`` array is passed as its transpose
``z.T``. The planes are summed in order from 0, which is what numpy's ``sum(axis=-1)`` gives a
row of fewer than 8 actions, bit for bit (``tests/test_softmax.py``)."""

from __future__ import annotations

import numpy as np


def log_softmax(z: np.ndarray) -> np.ndarray:
    """Normalised log-probabilities ``z - max - log sum exp(z - max)`` of logit planes
    ``z (A, ...)``, computed over ``z`` (which it returns)."""
    top = z[0].copy()
    for plane in z[1:]:
        np.maximum(top, plane, out=top)
    z -= top
    z -= log_normaliser(z)
    return z


def log_normaliser(z: np.ndarray) -> np.ndarray:
    """``log sum_a exp(z_a)`` of logit planes ``z (A, ...)`` already shifted by their maximum,
    a fresh plane.

    With two actions the larger shifted plane is 0 wherever the logits are finite, and
    ``exp(0) = 1`` exactly, so the sum of exponentials is ``1 + exp(smaller)``: the same bits
    from one exponential a state instead of two (an infinite or NaN logit makes the smaller
    plane NaN, and the sum NaN, as the two exponentials do)."""
    if len(z) == 2:
        total = np.exp(np.minimum(z[0], z[1]))
        total += 1.0
    else:
        total = np.exp(z[0])
        for plane in z[1:]:
            total += np.exp(plane)
    return np.log(total, out=total)


def plane_sum(planes: np.ndarray) -> np.ndarray:
    """The sum over the leading axis (actions), added plane by plane in order from 0 (so an
    all-``-0.0`` sum is ``+0.0``, as numpy's)."""
    total = planes[0] + 0.0
    for plane in planes[1:]:
        total += plane
    return total


def kl(p: np.ndarray, q: np.ndarray, p_prob: np.ndarray) -> np.ndarray:
    """``KL(p || q) = sum_a p_a (log p_a - log q_a)`` of log-probability planes ``(A, ...)``,
    ``p_prob = exp(p)`` (eq. 2.11's divergence, per state)."""
    total = p_prob[0] * (p[0] - q[0]) + 0.0  # summed from 0, as plane_sum
    for a in range(1, len(q)):
        total += p_prob[a] * (p[a] - q[a])
    return total
