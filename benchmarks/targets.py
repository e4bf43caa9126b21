"""The project's speed targets, each measured side by side with its peer in this one run, in one
table: what we measured, the peer, the ratio, the target and whether it is met.

Rows (the other scripts in this folder break each one down):

- training steps/s of vanilla TRPO, CartPole-v1, batch 5000, linear policy, against sb3-contrib's
  TRPO (``bench_peer.py``; needs the optional ``bench`` extra), ours as a group of 25 seeds, each
  side the best of ``--reps`` runs taken in turn (the peer's pace moves most from run to run);
- Fig. 3.2's sweep, ``2 x --sweep-seeds`` jobs, through the seed-group launcher against Hydra's
  joblib launcher (``bench_sweep.py``);
- Acrobot-v1 and Swimmer-v5 sampling with the policy in the loop, our sub-envs against
  gymnasium's env played in turn (``bench_sampling.py``), and Swimmer's MuJoCo ``mj_step`` in a
  bare loop: the ceiling of any backend with its exact dynamics on one core;
- a Fig. 2.3 run against stepping its env alone for as many steps (random actions);
- the KNN baseline's time on a 5000-step batch, and the start-up of a one-iteration run;
- the peak memory of a 50-seed WGPPI group (``bench_groups.py``; no target).

Usage: python benchmarks/targets.py [--sweep-seeds 50] [--reps 3]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from hydra import compose, initialize_config_dir

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_groups
import bench_iteration
import bench_knn
import bench_peer
import bench_sampling
import bench_sweep

from hrl_trpo.app.run import run_group
from hrl_trpo.config import CONF_DIR, KNNConfig
from hrl_trpo.core.baselines import knn_baseline

Row = tuple[str, str, str, str, str, bool | None]  # met: None without a target


def compared(name: str, ours: float, peer: float, target: float, unit: str, rate: bool) -> Row:
    """A row against a target ratio: for a ``rate`` ours should be at least ``target`` times the
    peer's, for a time at most ``target`` times."""
    ratio = ours / peer
    value = "{:,.0f} {}" if rate else "{:.2f} {}"
    return (
        name,
        value.format(ours, unit),
        value.format(peer, unit),
        f"{ratio:.1f}x" if rate else f"{ratio:.2f}x",
        f"{'>=' if rate else '<='} {target:g}x",
        ratio >= target if rate else ratio <= target,
    )


def fig2_3_against_env(iterations: int) -> tuple[float, float]:
    """Seconds of a Fig. 2.3 run (``iterations`` batches of 10000 steps) and of stepping its env
    alone with random actions for as many steps."""
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose("config", overrides=["experiment=fig2_3", f"iterations={iterations}"])
    with tempfile.TemporaryDirectory() as tmp:
        (summary,) = run_group([cfg], [Path(tmp) / "run"])
    env = gym.make("Swimmer-v5", disable_env_checker=True)
    env.reset(seed=0)
    env.action_space.seed(0)
    start = time.perf_counter()
    for _ in range(summary.env_steps):
        if env.step(env.action_space.sample())[3]:
            env.reset()
    return summary.wall_time, time.perf_counter() - start


def knn_ms(reps: int) -> float:
    """Milliseconds of the KNN baseline (the schema's k and alpha) on a 5000-step CartPole-v1
    batch of the zero-initialised policy (``bench_knn.batch_states``)."""
    obs = bench_knn.batch_states("CartPole-v1", 5000)
    q = np.ones(len(obs))
    k, alpha, leave_one_out = KNNConfig.k, KNNConfig.alpha, KNNConfig.leave_one_out
    return 1e3 * bench_iteration.best_of(
        lambda: knn_baseline(obs, q, k, alpha, leave_one_out), reps
    )


def paired_startup(ours: list[str], peer: list[str], runs: int) -> tuple[float, float]:
    """Median wall seconds of each command as a whole process, run in turn (ours, peer, ours,
    ...) after one warm-up each, so a drift of the machine's speed hits both alike."""
    times: dict[int, list[float]] = {0: [], 1: []}
    for _ in range(runs + 1):
        for k, cmd in enumerate((ours, peer)):
            start = time.perf_counter()
            subprocess.run(cmd, cwd=bench_sampling.ROOT, check=True, capture_output=True)
            times[k].append(time.perf_counter() - start)
    return statistics.median(times[0][1:]), statistics.median(times[1][1:])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sweep-seeds", type=int, default=50)
    parser.add_argument("--sweep-iterations", type=int, default=100)
    parser.add_argument("--reps", type=int, default=3)
    parser.add_argument("--startup-runs", type=int, default=7)
    args = parser.parse_args()
    torch.set_num_threads(1)
    rows: list[Row] = []

    turns = [(bench_peer.peer(3), bench_peer.ours(6, 25, 1)) for _ in range(args.reps)]
    sb3, group = max(p for p, _ in turns), max(o for _, o in turns)  # each side's best, in turn
    rows.append(
        compared(
            "CartPole-v1 training: 25-seed group vs sb3-contrib", group, sb3, 100, "/s", rate=True
        )
    )

    sweep = argparse.Namespace(
        figure="fig3_2", seeds=args.sweep_seeds, iterations=args.sweep_iterations
    )
    with tempfile.TemporaryDirectory() as tmp:
        groups, joblib = (bench_sweep.sweep(k, sweep, Path(tmp)) for k in ("groups", "joblib"))
    name = f"Fig. 3.2 sweep, {2 * args.sweep_seeds} jobs: groups vs joblib launcher"
    speedup = joblib / groups
    row = (name, f"{groups:.1f} s", f"{joblib:.1f} s", f"{speedup:.1f}x", ">= 20x", speedup >= 20)
    rows.append(row)

    for env_id, quota, sub_envs, target in (
        ("Acrobot-v1", 100_000, 64, 10),
        ("Swimmer-v5", 10_000, 10, 2),  # Fig. 2.3's batch: 10 episodes, one per sub-env
    ):
        peer = bench_sampling.best_of(bench_sampling.sampler(env_id, 1, quota), args.reps)
        ours = bench_sampling.best_of(bench_sampling.sampler(env_id, sub_envs, quota), args.reps)
        name = f"{env_id} sampling: {sub_envs} sub-envs vs gymnasium's env"
        rows.append(compared(name, ours, peer, target, "/s", rate=True))

    physics = bench_sampling.mujoco_rate()
    rows.append(
        compared(
            "  Swimmer-v5's physics alone (the ceiling) vs gymnasium",
            physics,
            peer,
            2,
            "/s",
            rate=True,
        )
    )

    run_s, env_s = fig2_3_against_env(3)
    rows.append(
        compared(
            "Fig. 2.3 run (3 x 10000 steps) vs its env alone", run_s, env_s, 1.3, "s", rate=False
        )
    )

    knn = knn_ms(args.reps)
    rows.append(
        ("KNN baseline on a 5000-step batch", f"{knn:.1f} ms", "-", "-", "<= 25 ms", knn <= 25)
    )

    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "hrl_trpo", "iterations=1", f"hydra.run.dir={tmp}/${{now:%f}}"]
        ours_s, peer_s = paired_startup(
            cmd, [sys.executable, "-c", "import torch, gymnasium"], args.startup_runs
        )
    rows.append(
        compared(
            "start-up: iterations=1 vs import torch, gymnasium",
            ours_s,
            peer_s,
            1.5,
            "s",
            rate=False,
        )
    )

    memory = bench_groups.measure("fig3_2", "wgppi", 50, 20)["peak_mb"]
    rows.append(
        ("peak memory, a 50-seed WGPPI group (Fig. 3.2)", f"{memory:,.0f} MB", "-", "-", "-", None)
    )

    widths = [max(len(str(r[i])) for r in rows) for i in range(5)]
    header = ("measure", "ours", "peer", "ratio", "target")
    widths = [max(w, len(h)) for w, h in zip(widths, header, strict=True)]
    print("  ".join(h.ljust(w) for h, w in zip(header, widths, strict=True)) + "  met")
    for row in rows:
        cells = "  ".join(str(c).ljust(w) for c, w in zip(row[:5], widths, strict=True))
        print(f"{cells}  {'-' if row[5] is None else 'yes' if row[5] else 'no'}")


if __name__ == "__main__":
    main()
