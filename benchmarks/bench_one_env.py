"""One env both ways: gymnasium's env in Python against the array backend, and what loading
the compiled play costs, the numbers ``hrl_trpo.envs.vector.one_env_is_compiled``'s rule rests
on.

Each env is played with one sub-env for ``--steps`` steps (whole episodes) by a linear-softmax
(Gumbel) actor, as the flat learners' is, on gymnasium's env and on the array backend (for
CartPole and Acrobot its compiled play, one call per stretch of steps); then by another actor
(the same draws, but not one the compiled loop plays: the hierarchical learners' case) on the
array backend's Python steps; the puddle world and Swimmer (Fig. 2.3's Gaussian MLP) on either
backend. Times are CPU seconds, the best of ``--reps``. The load is the CPU time a fresh
process (numpy, torch and gymnasium imported) takes to import numba and the kernels and build
a one-env CartPole backend (the kernels' first calls, from numba's on-disk cache), the median
of ``--loads`` processes; the break-even is the load over the per-step saving.

Usage: python benchmarks/bench_one_env.py [--steps 20000] [--reps 5] [--loads 5]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from hrl_trpo.config import EnvConfig
from hrl_trpo.core.policies import GaussianMLP, LinearSoftmax
from hrl_trpo.envs import puddle
from hrl_trpo.envs.sampler import Sampler
from hrl_trpo.envs.vector import COMPILED_MIN_STEPS, make_vector_env

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_sampling import THETAS

LOAD = """\
import time
import gymnasium, numpy, torch
from hrl_trpo.config import EnvConfig
from hrl_trpo.envs.vector import make_vector_env
start = time.process_time()
make_vector_env(EnvConfig(id="CartPole-v1"), [0], one_env="array")
print(time.process_time() - start)
"""


def load_seconds(runs: int) -> float:
    """Median CPU seconds a fresh process takes to load numba and build a compiled one env."""
    out = [
        float(subprocess.run([sys.executable, "-c", LOAD], capture_output=True, text=True,
                             check=True).stdout)
        for _ in range(runs)
    ]  # fmt: skip
    return statistics.median(out)


def policy_of(env_id: str) -> tuple[LinearSoftmax | GaussianMLP, torch.Tensor]:
    """The benchmark's policy of ``env_id`` and its parameters."""
    if env_id == "Swimmer-v5":
        policy = GaussianMLP(8, 2)
        return policy, policy.init_params(torch.Generator().manual_seed(0))
    if env_id == puddle.ENV_ID:
        return LinearSoftmax(2, 4), torch.zeros(12, dtype=torch.float64)
    policy = LinearSoftmax(*((4, 2) if env_id.startswith("CartPole") else (6, 3)))
    return policy, torch.tensor(THETAS[env_id], dtype=torch.float64)


def per_step(env_id: str, one_env: str, steps: int, reps: int, wrapped: bool = False) -> float:
    """Best CPU microseconds per step of one env of ``env_id`` made as ``one_env`` says;
    ``wrapped``: the actor hidden behind a lambda (not one the compiled loop plays)."""
    policy, theta = policy_of(env_id)
    best = float("inf")
    for _ in range(reps):
        venv = make_vector_env(EnvConfig(id=env_id), [0], one_env=one_env)
        act: Callable = policy.batch_actor(theta, np.random.default_rng(0))
        if wrapped:
            act = (lambda inner: lambda obs: inner(obs))(act)
        start = time.process_time()
        played = sum(e.steps for _, e in Sampler(venv, [act], steps))
        best = min(best, (time.process_time() - start) / played)
    return 1e6 * best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--reps", type=int, default=5)
    parser.add_argument("--loads", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(1)
    load = load_seconds(args.loads)
    print(f"load of numba and a compiled one env: {load:.2f} s CPU (median of {args.loads})")
    print("CPU microseconds per step of one env (best of reps), and the steps that repay the load")
    print(f"{'env':<16}{'actor':<8}{'gymnasium':>10}{'array':>10}{'break-even':>16}")
    for env_id in ("CartPole-v1", "Acrobot-v1", puddle.ENV_ID, "Swimmer-v5"):
        steps = args.steps // 10 if env_id == "Swimmer-v5" else args.steps
        gym_us = per_step(env_id, "gym", steps, args.reps)
        kinds = [("gumbel", False), ("other", True)] if env_id in THETAS else [("own", False)]
        for name, wrapped in kinds:
            array_us = per_step(env_id, "array", steps, args.reps, wrapped)
            saving = gym_us - array_us
            even = f"{load / saving * 1e6:,.0f} steps" if saving > 0 else "never"
            print(f"{env_id:<16}{name:<8}{gym_us:>10.1f}{array_us:>10.1f}{even:>16}")
    print(f"rule: one CartPole or Acrobot env with a Gumbel actor is compiled from "
          f"{COMPILED_MIN_STEPS:,} steps")  # fmt: skip


if __name__ == "__main__":
    main()
