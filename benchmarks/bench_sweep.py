"""Whole sweeps side by side in one run: a thesis figure's sweep through the seed-group launcher
(the default of ``-m``) against Hydra's joblib launcher (one job at a time per core), each a
whole ``python -m hrl_trpo -m ...`` process, wall seconds.

Usage: python benchmarks/bench_sweep.py [--figure fig3_2] [--seeds 10] [--iterations 100]
       python benchmarks/bench_sweep.py --figure fig3_1 --seeds 50 --iterations 100   # full
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
LAUNCHERS = ("groups", "joblib")


def sweep(launcher: str, args: argparse.Namespace, out: Path) -> float:
    cmd = [
        sys.executable, "-m", "hrl_trpo", "-m", f"experiment={args.figure}",
        f"seed=range({args.seeds})", f"iterations={args.iterations}",
        f"hydra/launcher={launcher}", f"hydra.sweep.dir={out / launcher}",
    ]  # fmt: skip
    start = time.perf_counter()
    subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--figure", default="fig3_2")
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--iterations", type=int, default=100)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        seconds = {launcher: sweep(launcher, args, Path(tmp)) for launcher in LAUNCHERS}
    print(f"{args.figure}, {args.seeds} seeds per configuration, {args.iterations} iterations")
    for launcher, s in seconds.items():
        print(f"{'hydra/launcher=' + launcher:<28}{s:>8.1f} s  {seconds['joblib'] / s:>5.2f}x")


if __name__ == "__main__":
    main()
