"""Seed groups side by side in one run: a thesis figure's runs trained one at a time (group of
1, what Hydra's joblib launcher does in each worker) against groups of 5, 25 and 50 seeds in one
process, each in a fresh subprocess on one core: milliseconds per seed-iteration, the speed-up
over one at a time, and the process's peak memory.

Usage: python benchmarks/bench_groups.py [--figure fig3_2] [--iterations 100] [--sizes 1 5 25 50]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

CHILD = """
import json, sys, tempfile, time
from pathlib import Path
from hydra import compose, initialize_config_dir
from hrl_trpo.app.run import run_group
conf, figure, algo, size, iterations = sys.argv[1:6]
with initialize_config_dir(config_dir=conf, version_base="1.3"):
    cfgs = [
        compose("config", overrides=[f"experiment={figure}", f"algo={algo}", f"seed={s}",
                                     f"iterations={iterations}"])
        for s in range(int(size))
    ]
with tempfile.TemporaryDirectory() as tmp:
    start = time.perf_counter()
    run_group(cfgs, [Path(tmp) / str(s) for s in range(int(size))])
    seconds = time.perf_counter() - start
# VmHWM, not ru_maxrss: Linux carries ru_maxrss over exec, so a child of a large parent (as
# under benchmarks/targets.py) would report the parent's size
status = Path("/proc/self/status").read_text().splitlines()
peak_mb = int(next(ln.split()[1] for ln in status if ln.startswith("VmHWM:"))) / 1024
print(json.dumps({"seconds": seconds, "peak_mb": peak_mb}))
"""


def measure(figure: str, algo: str, size: int, iterations: int) -> dict[str, float]:
    conf = str(ROOT / "conf")
    cmd = [sys.executable, "-c", CHILD, conf, figure, algo, str(size), str(iterations)]
    out = subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--figure", default="fig3_2")
    parser.add_argument("--algos", nargs="+", default=["vanilla", "wgppi"])
    parser.add_argument("--iterations", type=int, default=100)
    parser.add_argument("--sizes", type=int, nargs="+", default=[1, 5, 25, 50])
    args = parser.parse_args()
    print(f"{args.figure}, {args.iterations} iterations, one process on one core per row")
    print(f"{'algo':<9}{'seeds':>6}{'ms/seed-it':>12}{'vs 1':>7}{'peak MB':>9}")
    for algo in args.algos:
        alone = None
        for size in args.sizes:
            m = measure(args.figure, algo, size, args.iterations)
            per = 1000 * m["seconds"] / (size * args.iterations)
            alone = per if alone is None else alone
            print(f"{algo:<9}{size:>6}{per:>12.2f}{alone / per:>6.1f}x{m['peak_mb']:>9.0f}")


if __name__ == "__main__":
    main()
