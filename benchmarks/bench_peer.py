"""Training speed against a peer, side by side in one run: sb3-contrib's TRPO and our vanilla
TRPO on CartPole-v1 at the thesis's batch of 5000 steps, both with a linear policy, one torch
thread, in env steps per second of training (start-up excluded).

sb3-contrib's TRPO always trains a critic as well; here it is linear too (``net_arch`` empty),
updated once per batch (``n_critic_updates=1``), so the peer does as little beyond the policy
step as it allows. Our rows: one run playing one env in turn, one run on 16 sub-envs, and a
group of 25 seeds in one process (all its seeds' steps counted).

Needs the optional ``bench`` extra: ``pip install -e '.[bench]'``.

Usage: python benchmarks/bench_peer.py [--iterations 6] [--peer-iterations 3]
"""

from __future__ import annotations

import argparse
import importlib.util
import tempfile
import time
from pathlib import Path

BATCH = 5000


def peer(iterations: int) -> float:
    """Env steps per second of sb3-contrib's TRPO learning ``iterations`` batches."""
    from sb3_contrib import TRPO

    model = TRPO(
        "MlpPolicy",
        "CartPole-v1",
        n_steps=BATCH,
        batch_size=BATCH,
        target_kl=0.01,
        cg_max_steps=10,
        n_critic_updates=1,
        policy_kwargs={"net_arch": {"pi": [], "vf": []}},
        seed=0,
        device="cpu",
    )
    start = time.perf_counter()
    model.learn(total_timesteps=iterations * BATCH)
    return iterations * BATCH / (time.perf_counter() - start)


def ours(iterations: int, seeds: int, num_envs: int) -> float:
    """Env steps per second of our vanilla TRPO: ``seeds`` runs in one process."""
    from hydra import compose, initialize_config_dir

    from hrl_trpo.app.run import run_group
    from hrl_trpo.config import CONF_DIR

    overrides = [
        "env=cartpole_v1",
        "algo.batch_steps=5000",
        f"iterations={iterations}",
        f"env.num_envs={num_envs}",
    ]
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfgs = [compose("config", overrides=[*overrides, f"seed={s}"]) for s in range(seeds)]
    with tempfile.TemporaryDirectory() as tmp:
        summaries = run_group(cfgs, [Path(tmp) / str(s) for s in range(seeds)])
    steps = sum(s.env_steps for s in summaries)
    return steps / max(s.wall_time for s in summaries)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=6)
    parser.add_argument("--peer-iterations", type=int, default=3)
    args = parser.parse_args()
    import torch  # the peer's module imports only what sb3-contrib's run needs

    torch.set_num_threads(1)
    base = peer(args.peer_iterations) if importlib.util.find_spec("sb3_contrib") else None
    rows = [("hrl_trpo vanilla TRPO, one env", ours(args.iterations, 1, 1))]
    rows.append(("hrl_trpo vanilla TRPO, env.num_envs=16", ours(args.iterations, 1, 16)))
    rows.append(("hrl_trpo vanilla TRPO, 25 seeds in one group", ours(args.iterations, 25, 1)))
    print(f"CartPole-v1, batch {BATCH}, one process, one torch thread; env steps/s of training")
    name = "sb3-contrib 2.9.2 TRPO, linear policy and critic"
    if base is None:
        print(f"{name:<50}  skipped: pip install '.[bench]'")
    else:
        print(f"{name:<50}{base:>12,.0f}{1:>9.1f}x")
    for name, speed in rows:
        ratio = "" if base is None else f"{speed / base:>9.1f}x"
        print(f"{name:<50}{speed:>12,.0f}{ratio}")


if __name__ == "__main__":
    main()
