"""Where an iteration's time goes, side by side with its peers in the same run.

Prints steps/s of gymnasium alone (random actions, the ceiling), of our sampler with the policy
in the loop, and the per-iteration cost of each TRPO phase for every baseline, on the thesis's
batch of 5000 steps: the closed-form step runs take, beside the autograd step it replaced.

Usage: python benchmarks/bench_iteration.py [--env CartPole-v1] [--reps 5]
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
import torch

from hrl_trpo.config import KNNConfig
from hrl_trpo.core.baselines import KNNBaseline, make_baseline
from hrl_trpo.core.policies import make_policy
from hrl_trpo.core.returns import discounted_returns
from hrl_trpo.core.trust_region import trpo_step
from hrl_trpo.core.update import policy_batch, policy_update
from hrl_trpo.envs.sampler import sample_episodes
from hrl_trpo.learners.base import default_trust_region as region


def best_of(fn, reps: int) -> float:
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def raw_env_steps(env: gym.Env, n: int) -> None:
    env.reset(seed=0)
    for _ in range(n):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="CartPole-v1")
    parser.add_argument("--batch", type=int, default=5000)
    parser.add_argument("--reps", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(1)
    env = gym.make(args.env, disable_env_checker=True)
    env.reset(seed=0)
    policy = make_policy(env.observation_space, env.action_space)
    theta = policy.init_params(torch.Generator().manual_seed(0))
    rng = np.random.default_rng(0)

    raw = best_of(lambda: raw_env_steps(env, args.batch), args.reps)
    batch = sample_episodes(env, policy.actor(theta, rng), args.batch)
    sample = best_of(lambda: sample_episodes(env, policy.actor(theta, rng), args.batch), args.reps)
    q = discounted_returns(batch.rewards, batch.lengths, 0.99)
    tr = region(0.01)

    def update(adv: np.ndarray) -> None:
        policy_update(policy, theta, batch.obs, batch.actions, adv, tr)

    def autograd_update(adv: np.ndarray) -> None:
        trpo_step(policy, theta, policy_batch(policy, theta, batch.obs, batch.actions, adv), tr)

    print(
        f"{args.env}, batch {batch.steps} steps ({len(batch.lengths)} episodes), best of "
        f"{args.reps}, 1 torch thread"
    )
    print(f"{'gymnasium alone (random actions)':<38}{args.batch / raw:>12,.0f} steps/s")
    print(f"{'sample_episodes (policy in the loop)':<38}{batch.steps / sample:>12,.0f} steps/s")
    print(
        f"\n{'baseline':<10}{'baseline ms':>14}{'TRPO step ms':>14}{'autograd ms':>13}"
        f"{'iteration ms':>14}{'steps/s':>12}"
    )
    generator = torch.Generator().manual_seed(0)
    knn = KNNBaseline(KNNConfig.k, KNNConfig.alpha, KNNConfig.leave_one_out)  # the schema's
    for name in ("none", "knn", "linear", "mlp"):
        base = make_baseline(name, batch.obs.shape[1], knn=knn, generator=generator)
        fit = 0.0
        adv = q
        if base is not None:
            base(batch.obs, batch.timesteps, q)  # warm up (the MLP's first fit loads torch code)
            fit = best_of(lambda b=base: b(batch.obs, batch.timesteps, q), args.reps)
            adv = q - base(batch.obs, batch.timesteps, q)
        step = best_of(lambda a=adv: update(a), args.reps)
        autograd = best_of(lambda a=adv: autograd_update(a), args.reps)
        total = sample + fit + step
        print(
            f"{name:<10}{fit * 1e3:>14.1f}{step * 1e3:>14.1f}{autograd * 1e3:>13.1f}"
            f"{total * 1e3:>14.1f}{batch.steps / total:>12,.0f}"
        )


if __name__ == "__main__":
    main()
