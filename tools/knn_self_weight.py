"""How much of the KNN baseline (eq. 3.6) is the sample's own Q, with and without it.

On a batch of the zero-initialised linear policy (the thesis's batch of 5000 steps, gamma
0.99), prints per env: the mean weight the softmax gives the sample itself among its k nearest
neighbours, and the explained variance ``1 - Var(Q - b) / Var(Q)`` of the baseline on Q with
the sample included (the thesis's reading) and left out (``algo.leave_one_out=true``).

Usage: python tools/knn_self_weight.py [--k 50] [--alpha 10] [--batch 5000] [--seed 0]
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np
import torch

from hrl_trpo.core.baselines import knn_baseline, knn_neighbours
from hrl_trpo.core.policies import make_policy
from hrl_trpo.core.returns import discounted_returns
from hrl_trpo.envs.sampler import sample_episodes


def explained_variance(b: np.ndarray, q: np.ndarray) -> float:
    """``1 - Var(Q - b) / Var(Q)``: 1 for a perfect baseline, 0 for a constant one."""
    return float(1.0 - np.var(q - b) / np.var(q))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--k", type=int, default=50)
    parser.add_argument("--alpha", type=float, default=10.0)
    parser.add_argument("--batch", type=int, default=5000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    print(f"k {args.k}, alpha {args.alpha:g}, a {args.batch}-step batch of the zero-init policy")
    print(f"{'env':12s} {'own weight':>11s} {'EV with it':>11s} {'EV without':>11s}")
    for env_id in ("CartPole-v1", "Acrobot-v1"):
        env = gym.make(env_id, disable_env_checker=True)
        env.reset(seed=args.seed)
        policy = make_policy(env.observation_space, env.action_space)
        theta = policy.init_params(torch.Generator().manual_seed(args.seed))
        rng = np.random.default_rng(args.seed)
        batch = sample_episodes(env, policy.actor(theta, rng), args.batch)
        q = discounted_returns(batch.rewards, batch.lengths, 0.99)
        dist, idx = knn_neighbours(batch.obs, args.k)
        w = np.exp(-args.alpha * (dist - dist[:, :1]))
        w /= w.sum(axis=1, keepdims=True)
        own = (w * (idx == np.arange(len(q))[:, None])).sum(axis=1).mean()
        with_it = knn_baseline(batch.obs, q, args.k, args.alpha, leave_one_out=False)
        without = knn_baseline(batch.obs, q, args.k, args.alpha, leave_one_out=True)
        ev_with, ev_without = explained_variance(with_it, q), explained_variance(without, q)
        print(f"{env_id:12s} {own:11.3f} {ev_with:11.2f} {ev_without:11.2f}")


if __name__ == "__main__":
    main()
