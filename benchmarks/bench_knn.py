"""The KNN baseline's neighbour search against the exact alternatives, side by side in one run.

For a 5000-step batch of the zero-initialised policy on CartPole-v1 (4-d states) and Acrobot-v1
(6-d), prints the milliseconds of every exact way to find each state's 50 nearest neighbours in
the batch that the project's dependencies offer: nanoflann's k-d tree as the baseline builds it
(``hrl_trpo.core.baselines.knn_neighbours``), scipy's k-d tree (the baseline's until nanoflann)
with several build settings, scikit-learn's trees, pykdtree's tree (the optional ``bench``
extra; its OpenMP queries held to one thread, as a seed group's core has one), and brute force
by torch and numpy. Each is checked to find the baseline's distances before it is timed (to
1e-9; to :data:`GRAM` for the Gram-matrix searches, which cancel digits), so only searches that
find the same neighbours are compared.

Usage: python benchmarks/bench_knn.py [--k 50] [--batch 5000] [--reps 5]
"""

from __future__ import annotations

import argparse
import importlib.util
from collections.abc import Callable

import gymnasium as gym
import numpy as np
import torch
from bench_iteration import best_of
from scipy.spatial import cKDTree
from sklearn.neighbors import BallTree, KDTree

from hrl_trpo.core.baselines import knn_neighbours
from hrl_trpo.core.policies import make_policy
from hrl_trpo.envs.sampler import sample_episodes

Search = Callable[[np.ndarray, int], np.ndarray]  # states, k -> sorted distances (n, k)
GRAM = 1e-6
"""How far a search that squares distances through a Gram matrix (``|x|^2 + |y|^2 - 2 x.y``)
may be from the tree's distances: the subtraction cancels digits, so it is only nearly exact."""


def _torch_topk(x: np.ndarray, k: int, mode: str) -> np.ndarray:
    t = torch.from_numpy(x)
    d = torch.cdist(t, t, compute_mode=mode)
    return torch.topk(d, k, largest=False, sorted=True).values.numpy()


def _pykdtree(x: np.ndarray, k: int, leafsize: int) -> np.ndarray:
    from pykdtree.kdtree import KDTree as PyKDTree
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        return PyKDTree(x, leafsize=leafsize).query(x, k=k)[0]


def _numpy_partition(x: np.ndarray, k: int) -> np.ndarray:
    sq = (x * x).sum(axis=1)
    d2 = np.maximum(sq[:, None] + sq[None, :] - 2.0 * x @ x.T, 0.0)
    part = np.partition(d2, k - 1, axis=1)[:, :k]
    return np.sqrt(np.sort(part, axis=1))


SEARCHES: dict[str, tuple[Search, float]] = {  # name -> (search, tolerance on distances)
    "pynanoflann KDTree (the baseline's)": (lambda x, k: knn_neighbours(x, k)[0], 1e-9),
    "scipy cKDTree": (lambda x, k: cKDTree(x).query(x, k=k)[0], 1e-9),
    "scipy cKDTree, leafsize 32": (lambda x, k: cKDTree(x, leafsize=32).query(x, k=k)[0], 1e-9),
    "scipy cKDTree, leafsize 64": (lambda x, k: cKDTree(x, leafsize=64).query(x, k=k)[0], 1e-9),
    "scipy cKDTree, unbalanced": (
        lambda x, k: cKDTree(x, balanced_tree=False).query(x, k=k)[0],
        1e-9,
    ),
    "scikit-learn KDTree": (lambda x, k: KDTree(x).query(x, k=k)[0], 1e-9),
    "scikit-learn KDTree, breadth first": (
        lambda x, k: KDTree(x).query(x, k=k, breadth_first=True)[0],
        1e-9,
    ),
    "scikit-learn KDTree, dual tree": (
        lambda x, k: KDTree(x).query(x, k=k, dualtree=True)[0],
        1e-9,
    ),
    "scikit-learn BallTree": (lambda x, k: BallTree(x).query(x, k=k)[0], 1e-9),
    "torch cdist (differences) + topk": (
        lambda x, k: _torch_topk(x, k, "donot_use_mm_for_euclid_dist"),
        1e-9,
    ),
    "torch cdist (Gram matrix) + topk": (
        lambda x, k: _torch_topk(x, k, "use_mm_for_euclid_dist"),
        GRAM,
    ),
    "numpy Gram matrix + partition": (_numpy_partition, GRAM),
}
if importlib.util.find_spec("pykdtree") is not None:  # the optional bench extra
    for leafsize in (16, 32):
        SEARCHES[f"pykdtree KDTree, leafsize {leafsize}"] = (
            lambda x, k, leafsize=leafsize: _pykdtree(x, k, leafsize),
            1e-9,
        )


def batch_states(env_id: str, steps: int) -> np.ndarray:
    """The states of one batch of whole episodes of the zero-initialised linear policy."""
    env = gym.make(env_id, disable_env_checker=True)
    env.reset(seed=0)
    policy = make_policy(env.observation_space, env.action_space)
    theta = policy.init_params(torch.Generator().manual_seed(0))
    return sample_episodes(env, policy.actor(theta, np.random.default_rng(0)), steps).obs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--k", type=int, default=50)
    parser.add_argument("--batch", type=int, default=5000)
    parser.add_argument("--reps", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(1)
    envs = ("CartPole-v1", "Acrobot-v1")
    states = {env_id: batch_states(env_id, args.batch) for env_id in envs}
    print(f"ms to find each state's {args.k} nearest neighbours in its batch, best of {args.reps}")
    print(f"{'search':38s}" + "".join(f"{e:>14s}" for e in envs) + "   vs the baseline's")
    base: dict[str, float] = {}
    for name, (search, tolerance) in SEARCHES.items():
        cells, ratios = [], []
        for env_id, x in states.items():
            reference = knn_neighbours(x, args.k)[0]
            found = search(x, args.k)
            if not np.allclose(found, reference, rtol=0.0, atol=tolerance):
                raise SystemExit(f"bench_knn: {name} finds other neighbours on {env_id}")
            ms = 1e3 * best_of(lambda search=search, x=x: search(x, args.k), args.reps)
            base.setdefault(env_id, ms)
            cells.append(f"{ms:14.1f}")
            ratios.append(f"{ms / base[env_id]:.2f}x")
        print(f"{name:38s}" + "".join(cells) + "   " + " ".join(ratios))


if __name__ == "__main__":
    main()
