"""The Gaussian MLP actor's two affine layers as compiled loops (numba), for
:class:`hrl_trpo.core.policies.GaussianActor`.

Each output is ``sum_d x[i, d] w[d, m]`` added feature by feature in order from zero, then its
bias: what numpy's einsum computes for ``nd,dm->nm`` when ``m >= 2`` (with one output column it
adds with several accumulators instead, so the actor keeps einsum there;
tests/test_policies.py holds the two to the same bits). The hidden layer's ``tanh`` stays
numpy's between the two calls: numpy's own vectorised ``tanh`` and the C library's differ in
the last bit. Imported only where numba is loaded already or an actor's first call has several
rows (:meth:`hrl_trpo.core.policies.GaussianActor._layers`).
"""

from __future__ import annotations

import numpy as np

from hrl_trpo.jit import compiled


@compiled
def affine(x: np.ndarray, w: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """``out = x w + b`` for ``x (n, d)``, ``w (d, m)``, ``b (m,)``, each product added in
    feature order."""
    for i in range(x.shape[0]):
        for m in range(w.shape[1]):
            acc = 0.0
            for d in range(x.shape[1]):
                acc = acc + x[i, d] * w[d, m]
            out[i, m] = acc + b[m]


@compiled
def affine_plus_noise(
    x: np.ndarray, w: np.ndarray, b: np.ndarray, std: np.ndarray, noise: np.ndarray
) -> None:
    """``noise = (x w + b) + std * noise`` in place (:func:`affine`, then the scaled noise
    added): the actions from the last hidden layer and standard normal draws."""
    for i in range(x.shape[0]):
        for m in range(w.shape[1]):
            acc = 0.0
            for d in range(x.shape[1]):
                acc = acc + x[i, d] * w[d, m]
            noise[i, m] = (acc + b[m]) + std[m] * noise[i, m]
