"""Sampling speed side by side in one run: gymnasium's env played in turn (the peer) against our
sub-envs stepped together, and the start-up of a one-iteration run against importing torch and
gymnasium alone.

Every sampler plays whole episodes with the same policy at 1 torch thread: for CartPole and Acrobot
a linear softmax (a fixed parameter vector that balances CartPole for a while and swings Acrobot
up), for Swimmer Fig. 2.3's Gaussian MLP at its seed-0 initialisation. ``--steps`` is the quota
(Swimmer's is a tenth of it: its steps cost ~5x more); at the thesis's batches (5000, Swimmer's
10000) the sub-envs also start episodes the batch turns out not to need (see the README), which
that row counts as lost time.

Usage: python benchmarks/bench_sampling.py [--steps 100000] [--reps 3] [--startup-runs 5]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from hrl_trpo.config import EnvConfig
from hrl_trpo.core.policies import GaussianMLP, LinearSoftmax
from hrl_trpo.envs.sampler import Sampler
from hrl_trpo.envs.vector import make_vector_env

ROOT = Path(__file__).resolve().parent.parent
THETAS = {  # (obs_dim x actions weights, then biases): a usable policy, not the zero init
    "CartPole-v1": [0, 0, 0, 0, -4, 4, -4, 4, 0, 0],
    "Acrobot-v1": [0] * 15 + [-3, 0, 3] + [0, 0, 0],
}
SUB_ENVS = (1, 4, 16, 64)


def best_of(fn: Callable[[], int], reps: int) -> float:
    """Best steps/s of ``reps`` calls of ``fn`` (it returns the steps it played)."""
    rates = []
    for _ in range(reps):
        t = time.perf_counter()
        steps = fn()
        rates.append(steps / (time.perf_counter() - t))
    return max(rates)


def sampler(env_id: str, n: int, steps: int) -> Callable[[], int]:
    if env_id == "Swimmer-v5":
        policy = GaussianMLP(8, 2)
        theta = policy.init_params(torch.Generator().manual_seed(0))
    else:
        policy = LinearSoftmax(*((4, 2) if env_id.startswith("CartPole") else (6, 3)))
        theta = torch.tensor(THETAS[env_id], dtype=torch.float64)
    venv = make_vector_env(EnvConfig(id=env_id), list(range(n)))
    rng = np.random.default_rng(0)
    return lambda: sum(e.steps for _, e in Sampler(venv, [policy.batch_actor(theta, rng)], steps))


def mujoco_rate(steps: int = 20_000) -> float:
    """Steps/s of Swimmer-v5's ``mj_step`` (4 substeps) in a bare loop: the ceiling of any
    backend with its exact dynamics on one core."""
    import gymnasium as gym
    import mujoco

    env = gym.make("Swimmer-v5").unwrapped
    env.reset(seed=0)
    t = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(env.model, env.data, 4)
    return steps / (time.perf_counter() - t)


def startup(cmd: list[str], runs: int) -> float:
    """Median wall seconds of ``cmd`` as a whole process, after one warm-up."""
    times = []
    for _ in range(runs + 1):
        t = time.perf_counter()
        subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True)
        times.append(time.perf_counter() - t)
    return statistics.median(times[1:])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--reps", type=int, default=3)
    parser.add_argument("--startup-runs", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"whole episodes, best of {args.reps}; steps/s (x: against gymnasium's env in turn)")
    header = "".join(f"{f'{n} sub-envs':>16}" for n in SUB_ENVS)
    print(f"{'env':<14}{'quota':>8}{header}")
    for env_id in (*THETAS, "Swimmer-v5"):
        swimmer = env_id == "Swimmer-v5"
        for quota in (args.steps // 10, 10_000) if swimmer else (args.steps, 5000):
            rates = [best_of(sampler(env_id, n, quota), args.reps) for n in SUB_ENVS]
            cells = "".join(f"{r:>10,.0f} {r / rates[0]:>4.1f}x" for r in rates)
            print(f"{env_id:<14}{quota:>8}{cells}")
    physics = mujoco_rate()
    print(f"Swimmer-v5's physics alone (mj_step, no Python around it): {physics:,.0f} steps/s")
    with tempfile.TemporaryDirectory() as tmp:
        run = [sys.executable, "-m", "hrl_trpo", "iterations=1", f"hydra.run.dir={tmp}/${{now:%f}}"]
        ours = startup(run, args.startup_runs)
    peer = startup([sys.executable, "-c", "import torch, gymnasium"], args.startup_runs)
    print(f"\nstart-up (median of {args.startup_runs} processes, wall seconds)")
    for name, seconds in [
        ("python -m hrl_trpo iterations=1", ours),
        ('python -c "import torch, gymnasium"', peer),
    ]:
        print(f"{name:<40}{seconds:>8.2f}  {seconds / peer:.2f}x")


if __name__ == "__main__":
    main()
