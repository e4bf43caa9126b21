"""Whole sweeps side by side in one run: a thesis figure's sweep through the seed-group launcher
(the default of ``-m``) against Hydra's joblib launcher (one job at a time per core), each a
whole ``python -m hrl_trpo -m ...`` process, wall seconds. Then the per-job overhead of a
sweep against Hydra's own basic launcher: sweeps of ``--jobs`` and of 1 near-empty job (one
iteration of one env step) on one core through each launcher, the CPU seconds (user + system)
of the difference per further job, the median of ``--reps`` rounds taken in turn. Every job
writes its directory and files on both.

Usage: python benchmarks/bench_sweep.py [--figure fig3_2] [--seeds 10] [--iterations 100]
       [--jobs 41] [--reps 3]
       python benchmarks/bench_sweep.py --figure fig3_1 --seeds 50 --iterations 100   # full
"""

from __future__ import annotations

import argparse
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
LAUNCHERS = ("groups", "joblib")
EMPTY_JOB = ["algo=vanilla", "env=cartpole", "iterations=1", "algo.batch_steps=1"]
ONE_CORE = {"groups": ["hydra.launcher.n_jobs=1"], "basic": []}


def sweep(launcher: str, args: argparse.Namespace, out: Path) -> float:
    cmd = [
        sys.executable, "-m", "hrl_trpo", "-m", f"experiment={args.figure}",
        f"seed=range({args.seeds})", f"iterations={args.iterations}",
        f"hydra/launcher={launcher}", f"hydra.sweep.dir={out / launcher}",
    ]  # fmt: skip
    start = time.perf_counter()
    subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True)
    return time.perf_counter() - start


def sweep_cpu(launcher: str, jobs: int, out: Path) -> float:
    """CPU seconds (user + system) of a sweep of ``jobs`` near-empty jobs on one core."""
    cmd = [
        sys.executable, "-m", "hrl_trpo", "-m", *EMPTY_JOB, f"seed=range({jobs})",
        f"hydra/launcher={launcher}", *ONE_CORE[launcher], f"hydra.sweep.dir={out}",
    ]  # fmt: skip
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def per_job(jobs: int, reps: int, tmp: Path) -> dict[str, float]:
    """Each launcher's CPU seconds per job beyond the first: the median over ``reps`` rounds
    (every launcher in turn in each) of ``(cpu(jobs) - cpu(1)) / (jobs - 1)``."""
    found: dict[str, list[float]] = {launcher: [] for launcher in ONE_CORE}
    for rep in range(reps):
        for launcher in ONE_CORE:
            many = sweep_cpu(launcher, jobs, tmp / f"{launcher}{rep}_many")
            one = sweep_cpu(launcher, 1, tmp / f"{launcher}{rep}_one")
            found[launcher].append((many - one) / (jobs - 1))
    return {launcher: statistics.median(costs) for launcher, costs in found.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--figure", default="fig3_2")
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--iterations", type=int, default=100)
    parser.add_argument("--jobs", type=int, default=41)
    parser.add_argument("--reps", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        seconds = {launcher: sweep(launcher, args, Path(tmp)) for launcher in LAUNCHERS}
        costs = per_job(args.jobs, args.reps, Path(tmp))
    print(f"{args.figure}, {args.seeds} seeds per configuration, {args.iterations} iterations")
    for launcher, s in seconds.items():
        print(f"{'hydra/launcher=' + launcher:<28}{s:>8.1f} s  {seconds['joblib'] / s:>5.2f}x")
    print(f"\nper-job overhead, {args.jobs} near-empty jobs against 1, one core, CPU, median of "
          f"{args.reps}")  # fmt: skip
    for launcher, cost in costs.items():
        print(f"{'hydra/launcher=' + launcher:<28}{1e3 * cost:>8.1f} ms  "
              f"{cost / costs['basic']:>5.2f}x basic's")  # fmt: skip


if __name__ == "__main__":
    main()
