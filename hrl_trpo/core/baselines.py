"""State-value baselines ``b(s)`` for the advantage ``A = Q - b`` (thesis 3.2, SPEC 3).

Every baseline sees one batch (states, time index within the episode, Monte Carlo Q) and returns
``b`` for the same samples: the non-parametric KNN estimate of eq. 3.6, and the two parametric
baselines of the "fairer comparison" the thesis asks for (rllab's linear feature regression and a
small value network).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from types import ModuleType
from typing import Protocol

import numpy as np

from hrl_trpo.lazy import SeededGenerator, extension, generator_of, lazy_torch

torch = lazy_torch()

LEAF_SIZE = 32
"""Points per leaf of the KNN baseline's k-d tree: the fastest of 8-64 on 5000-step CartPole and
Acrobot batches (a choice of speed only: the neighbours found do not depend on it)."""


class Baseline(Protocol):
    """``b`` per sample of the current batch; the caller forms ``A = Q - b``."""

    def __call__(self, obs: np.ndarray, timesteps: np.ndarray, q: np.ndarray) -> np.ndarray: ...


def knn_neighbours(
    obs: np.ndarray, k: int, leave_one_out: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Distances and indices, each ``(n, m)`` sorted by distance, of every sample's nearest
    neighbours in the batch by Euclidean distance in raw state space, with a k-d tree.

    ``m = min(k, n)``, or ``min(k, n - 1)`` without the sample itself (``leave_one_out``). Ties
    are broken as scipy's ``cKDTree`` breaks them (the choice every record so far was made with),
    but most rows have none: nanoflann's faster tree, which sums the squared differences in the
    same order and so finds the same distances bit for bit, answers every row whose distances
    up to the next neighbour are all distinct, and scipy's tree only the rest (puddle world's
    wall-clipped states repeat; CartPole's and Acrobot's almost never). With duplicate states,
    leave-one-out drops the sample's own index; if the tree returned only copies of it, one copy
    at distance 0 is dropped instead.
    """
    obs = np.ascontiguousarray(obs, dtype=np.float64)
    n = obs.shape[0]
    m = max(min(k, n - 1 if leave_one_out else n), 0)
    if m == 0:
        return np.zeros((n, 0)), np.zeros((n, 0), dtype=np.int64)
    queried = m + 1 if leave_one_out else m
    dist, idx = _nanoflann(obs, min(queried + 1, n))  # one more: a tie at the m-th shows
    tied = np.flatnonzero((dist[:, 1:] == dist[:, :-1]).any(axis=1))
    dist, idx = dist[:, :queried], idx[:, :queried]  # views: the tree's arrays are ours
    if len(tied):
        from scipy.spatial import cKDTree  # 0.2 s to import: only batches with ties pay it

        found = cKDTree(obs).query(obs[tied], k=queried)
        dist[tied], idx[tied] = (a.reshape(len(tied), queried) for a in found)
    if not leave_one_out:
        return dist, idx
    drop = idx == np.arange(n)[:, None]
    drop[~drop.any(axis=1), -1] = True
    keep = ~drop
    return dist[keep].reshape(n, m), idx[keep].reshape(n, m)


def _nanoflann(obs: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Each row's ``k`` nearest rows of ``obs`` and their distances, sorted, by nanoflann: what
    pynanoflann's ``KDTree.kneighbors`` returns, with the square root taken in place and the
    indices (``uint64``, all below ``n``) viewed as ``int64``, so no (n, k) array is copied."""
    tree = nanoflann_module().KDTree64(k, LEAF_SIZE, "l2", 1.0)  # radius 1: unused by kneighbors
    tree.fit(obs, "")
    squared, idx = tree.kneighbors(obs, k)
    dist = np.sqrt(squared, out=squared)
    return dist.reshape(len(obs), k), idx.reshape(len(obs), k).view(np.int64)


def nanoflann_module() -> ModuleType:
    """pynanoflann's compiled k-d tree, loaded without the package's scikit-learn interface,
    whose imports are most of a KNN run's start and which the search does not use
    (:func:`hrl_trpo.lazy.extension`)."""
    return extension("pynanoflann", "nanoflann_ext")


def knn_baseline(
    obs: np.ndarray,
    q: np.ndarray,
    k: int,
    alpha: float,
    leave_one_out: bool,
) -> np.ndarray:
    """``b(s_t) = sum_i softmax_i(-alpha d_i) Q_i`` over the k nearest neighbours (eq. 3.6).

    The softmax is shifted by each row's smallest distance, so far-apart leave-one-out neighbours
    do not underflow. A sample with no neighbour (a one-sample batch with ``leave_one_out``) gets
    ``b = 0``, i.e. ``A = Q`` as without a baseline, rather than its own Q, which would zero its
    advantage.
    """
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    q = np.asarray(q, dtype=np.float64)
    dist, idx = knn_neighbours(obs, k, leave_one_out)
    if dist.shape[1] == 0:
        return np.zeros_like(q)
    w = np.exp(-alpha * (dist - dist[:, :1]))
    return (w * q[idx]).sum(axis=1) / w.sum(axis=1)


@dataclass(frozen=True)
class KNNBaseline:
    """Eq. 3.6 on the current batch; the time index is not used. Settings (no defaults here):
    ``hrl_trpo.config.KNNKeys``."""

    k: int
    alpha: float
    leave_one_out: bool

    def __call__(self, obs: np.ndarray, timesteps: np.ndarray, q: np.ndarray) -> np.ndarray:
        return knn_baseline(obs, q, self.k, self.alpha, self.leave_one_out)


def linear_features(obs: np.ndarray, timesteps: np.ndarray) -> np.ndarray:
    """rllab's LinearFeatureBaseline features ``[s, s^2, t, t^2, t^3, 1]``, ``s`` clipped to
    [-10, 10] and ``t`` the time index within the episode divided by 100."""
    s = np.clip(np.asarray(obs, dtype=np.float64), -10.0, 10.0)
    t = np.asarray(timesteps, dtype=np.float64).reshape(-1, 1) / 100.0
    return np.concatenate([s, s**2, t, t**2, t**3, np.ones_like(t)], axis=1)


def fit_ridge(
    features: np.ndarray, targets: np.ndarray, reg_coeff: float = 1e-5, attempts: int = 5
) -> np.ndarray:
    """Coefficients solving ``(X^T X + reg I) c = X^T y`` as rllab does, with ``reg`` raised
    tenfold (at most ``attempts`` solves) while the solution is not finite."""
    xtx = features.T @ features
    xty = features.T @ targets
    eye = np.eye(features.shape[1])
    for _ in range(attempts):
        coeffs = np.linalg.lstsq(xtx + reg_coeff * eye, xty, rcond=None)[0]
        if np.isfinite(coeffs).all():
            break
        reg_coeff *= 10.0
    return coeffs


@dataclass(frozen=True)
class LinearFeatureBaseline:
    """rllab's time-and-state regression, fitted by ridge least squares on the batch and
    predicted on the same batch (the "fairer comparison" of README, TRPO with a baseline).
    Unlike rllab, which predicts with the previous batch's fit, the fit sees the current Q."""

    reg_coeff: float = 1e-5

    def __call__(self, obs: np.ndarray, timesteps: np.ndarray, q: np.ndarray) -> np.ndarray:
        x = linear_features(obs, timesteps)
        return x @ fit_ridge(x, np.asarray(q, dtype=np.float64), self.reg_coeff)


def _standardise(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return x.mean(axis=0), x.std(axis=0) + 1e-8


class MLPBaseline:
    """A float32 tanh value network ``V(s)`` fitted to the batch's (state, Q) by full-batch L-BFGS
    (``iterations`` steps per call, strong-Wolfe line search).

    Inputs and targets are standardised with the batch's statistics. The network is kept between
    calls (warm start), so this baseline has state; it is deterministic given the generator that
    initialises it. A fit that yields non-finite parameters is undone.
    """

    def __init__(
        self,
        obs_dim: int,
        generator: torch.Generator | SeededGenerator,
        hidden: Sequence[int] = (32, 32),
        iterations: int = 25,
    ) -> None:
        self.iterations = iterations
        sizes = [obs_dim, *hidden, 1]
        layers: list[torch.nn.Module] = []
        for fan_in, fan_out in itertools.pairwise(sizes):
            linear = torch.nn.Linear(fan_in, fan_out)
            bound = math.sqrt(6.0 / (fan_in + fan_out))
            with torch.no_grad():
                linear.weight.uniform_(-bound, bound, generator=generator_of(generator))
                linear.bias.zero_()
            layers += [linear, torch.nn.Tanh()]
        self.net = torch.nn.Sequential(*layers[:-1])

    def __call__(self, obs: np.ndarray, timesteps: np.ndarray, q: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float64)
        q = np.asarray(q, dtype=np.float64)
        x_mean, x_std = _standardise(obs)
        y_mean, y_std = _standardise(q)
        x = torch.as_tensor((obs - x_mean) / x_std, dtype=torch.float32)
        y = torch.as_tensor((q - y_mean) / y_std, dtype=torch.float32)
        self.fit(x, y)
        with torch.no_grad():
            return self.net(x).squeeze(-1).double().numpy() * y_std + y_mean

    def fit(self, x: torch.Tensor, y: torch.Tensor) -> None:
        """Minimise the mean squared error from the current parameters."""
        saved = {name: p.detach().clone() for name, p in self.net.state_dict().items()}
        opt = torch.optim.LBFGS(
            self.net.parameters(),
            lr=1.0,
            max_iter=self.iterations,
            history_size=20,
            line_search_fn="strong_wolfe",
        )

        def closure() -> torch.Tensor:
            opt.zero_grad()
            loss = ((self.net(x).squeeze(-1) - y) ** 2).mean()
            loss.backward()
            return loss

        with torch.enable_grad():
            opt.step(closure)
        if not all(torch.isfinite(p).all() for p in self.net.parameters()):
            self.net.load_state_dict(saved)


def make_baseline(
    name: str,
    obs_dim: int,
    *,
    knn: KNNBaseline | None = None,
    generator: torch.Generator | SeededGenerator | None = None,
) -> Baseline | None:
    """The baseline named by ``algo.baseline`` (none|knn|linear|mlp); ``none`` gives ``None``.
    ``knn`` is the configured KNN baseline (``name="knn"`` needs it)."""
    if name == "none":
        return None
    if name == "knn":
        if knn is None:
            raise ValueError("baseline='knn' needs its settings: knn=KNNBaseline(k, alpha, ...)")
        return knn
    if name == "linear":
        return LinearFeatureBaseline()
    if name == "mlp":
        if generator is None:
            raise ValueError("baseline='mlp' needs a torch.Generator to initialise its network")
        return MLPBaseline(obs_dim, generator)
    raise ValueError(f"baseline={name!r} is unknown: must be one of none, knn, linear, mlp")


def explained_variance(pred: np.ndarray, target: np.ndarray) -> float:
    """``1 - Var[target - pred] / Var[target]``; NaN when the target is constant."""
    var = float(np.var(target))
    if var == 0.0:
        return math.nan
    return 1.0 - float(np.var(np.asarray(target) - np.asarray(pred))) / var
