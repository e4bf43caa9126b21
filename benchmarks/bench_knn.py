"""The KNN baseline's neighbour search against the exact alternatives, side by side in one run.

For a 5000-step batch of the zero-initialised policy on CartPole-v1 (4-d states) and Acrobot-v1
(6-d), prints the CPU milliseconds of every exact way to find each state's 50 nearest neighbours
in the batch that the project's dependencies offer: nanoflann's k-d tree as the baseline builds
it (``hrl_trpo.core.baselines.knn_neighbours``: one neighbour more, to see ties, and scipy's
tree for rows with ties), scipy's k-d tree with its default build (whose tie-breaking the
records follow) and others, scikit-learn's trees, pykdtree's tree (the optional ``bench``
extra; its OpenMP queries held to one thread, as a seed group's core has one), and brute force
by torch and numpy; then the whole baseline of eq. 3.6 with the schema's settings (search and
softmax weights). Each search is checked to find the baseline's distances before it is timed
(to 1e-9; to :data:`GRAM` for the Gram-matrix searches, which cancel digits), so only searches
that find the same neighbours are compared. Each figure is the median of ``--reps`` rounds that
run every search in turn, so a drift of the machine's speed hits all alike.

Usage: python benchmarks/bench_knn.py [--k 50] [--batch 5000] [--reps 5]
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import time
from collections.abc import Callable

import gymnasium as gym
import numpy as np
import torch
from scipy.spatial import cKDTree
from sklearn.neighbors import BallTree, KDTree
from threadpoolctl import threadpool_limits

from hrl_trpo.config import KNNConfig
from hrl_trpo.core.baselines import knn_baseline, knn_neighbours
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

    return PyKDTree(x, leafsize=leafsize).query(x, k=k)[0]


def _numpy_partition(x: np.ndarray, k: int) -> np.ndarray:
    sq = (x * x).sum(axis=1)
    d2 = np.maximum(sq[:, None] + sq[None, :] - 2.0 * x @ x.T, 0.0)
    part = np.partition(d2, k - 1, axis=1)[:, :k]
    return np.sqrt(np.sort(part, axis=1))


def _ckdtree(**build: object) -> Search:
    return lambda x, k: cKDTree(x, **build).query(x, k=k)[0]


SEARCHES: dict[str, tuple[Search, float]] = {  # name -> (search, tolerance on distances)
    "nanoflann KDTree (the baseline's)": (lambda x, k: knn_neighbours(x, k)[0], 1e-9),
    "scipy cKDTree": (_ckdtree(), 1e-9),
    "scipy cKDTree, leafsize 8": (_ckdtree(leafsize=8), 1e-9),
    "scipy cKDTree, leafsize 32": (_ckdtree(leafsize=32), 1e-9),
    "scipy cKDTree, leafsize 64": (_ckdtree(leafsize=64), 1e-9),
    "scipy cKDTree, unbalanced": (_ckdtree(balanced_tree=False), 1e-9),
    "scipy cKDTree, not compact": (_ckdtree(compact_nodes=False), 1e-9),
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
BASELINE = "the baseline, eq. 3.6 (search + weights)"
"""The row of :func:`hrl_trpo.core.baselines.knn_baseline` itself, the schema's alpha and
leave-one-out: what a KNN run pays per batch."""


def batch_states(env_id: str, steps: int) -> np.ndarray:
    """The states of one batch of whole episodes of the zero-initialised linear policy."""
    env = gym.make(env_id, disable_env_checker=True)
    env.reset(seed=0)
    policy = make_policy(env.observation_space, env.action_space)
    theta = policy.init_params(torch.Generator().manual_seed(0))
    return sample_episodes(env, policy.actor(theta, np.random.default_rng(0)), steps).obs


def cpu_ms(fn: Callable[[], object]) -> float:
    """CPU milliseconds of one call (every search here runs on one thread)."""
    start = time.process_time()
    fn()
    return 1e3 * (time.process_time() - start)


def timed_calls(states: dict[str, np.ndarray], k: int) -> dict[str, dict[str, Callable]]:
    """Per row, per env: a call of the search, each checked first to find the baseline's
    distances."""
    calls: dict[str, dict[str, Callable]] = {}
    for name, (search, tolerance) in SEARCHES.items():
        calls[name] = {}
        for env_id, x in states.items():
            if not np.allclose(search(x, k), knn_neighbours(x, k)[0], rtol=0.0, atol=tolerance):
                raise SystemExit(f"bench_knn: {name} finds other neighbours on {env_id}")
            calls[name][env_id] = lambda search=search, x=x: search(x, k)
    alpha, leave_one_out = KNNConfig.alpha, KNNConfig.leave_one_out
    calls[BASELINE] = {
        env_id: lambda x=x: knn_baseline(x, np.ones(len(x)), k, alpha, leave_one_out)
        for env_id, x in states.items()
    }
    return calls


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--k", type=int, default=50)
    parser.add_argument("--batch", type=int, default=5000)
    parser.add_argument("--reps", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(1)
    envs = ("CartPole-v1", "Acrobot-v1")
    calls = timed_calls({env_id: batch_states(env_id, args.batch) for env_id in envs}, args.k)
    times: dict[str, dict[str, list[float]]] = {n: {e: [] for e in envs} for n in calls}
    with threadpool_limits(1):  # BLAS and OpenMP too: CPU time is then one thread's
        for _ in range(args.reps):  # in turn: every row sees the same drift of the machine
            for name, per_env in calls.items():
                for env_id, call in per_env.items():
                    times[name][env_id].append(cpu_ms(call))
    ms = {n: {e: statistics.median(t) for e, t in per_env.items()} for n, per_env in times.items()}
    base = ms[next(iter(SEARCHES))]
    print(
        f"CPU ms to find each state's {args.k} nearest neighbours in its batch, "
        f"median of {args.reps} rounds"
    )
    print(f"{'search':42s}" + "".join(f"{e:>14s}" for e in envs) + "   vs the baseline's")
    for name, row in ms.items():
        ratios = " ".join(f"{row[e] / base[e]:.2f}x" for e in envs)
        print(f"{name:42s}" + "".join(f"{row[e]:14.1f}" for e in envs) + "   " + ratios)


if __name__ == "__main__":
    main()
