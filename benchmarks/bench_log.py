"""Reading a run log, side by side in one run: ``read_run`` on a finished 1000-iteration log
(checksums verified, tables from the Parquet attachments) against the same log read record by
record (what a killed or damaged log gets) and against parsing every message with the mcap
library alone; and the cost of writing it.

Usage: python benchmarks/bench_log.py [--iterations 1000] [--episodes 10] [--reps 5]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
import warnings
from pathlib import Path

from mcap.reader import make_reader

from hrl_trpo.logs.mcaplog import EPISODE, ITERATION, RunLog, read_run


def write(path: Path, iterations: int, episodes: int) -> None:
    with RunLog(path, {"algo": "vanilla", "seed": 0}, "seed: 0\n") as log:
        for i in range(iterations):
            for e in range(episodes):
                log.write(EPISODE, {"iteration": i, "return": 20.0 + e, "length": 20 + e})
            log.write(ITERATION, {"iteration": i, "return_mean": 24.5, "kl": 0.001, "ok": True})
            log.flush()


def best_of(fn, reps: int) -> float:
    times = []
    for _ in range(reps):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def library_parse(path: Path) -> None:
    with path.open("rb") as f:
        for _, _, message in make_reader(f).iter_messages(log_time_order=False):
            json.loads(message.data)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=1000)
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--reps", type=int, default=5)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "metrics.mcap"
        start = time.perf_counter()
        write(path, args.iterations, args.episodes)
        written = time.perf_counter() - start
        killed = Path(tmp) / "killed.mcap"
        data = path.read_bytes()
        killed.write_bytes(data[: data.rindex(b"PAR1") // 2])  # cut inside the tables: no footer

        def salvage() -> None:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                read_run(killed)

        rows = [
            ("read_run, finished (checksums, Parquet)", best_of(lambda: read_run(path), args.reps)),
            ("read_run, killed (record by record)", best_of(salvage, args.reps)),
            ("mcap library, every message parsed", best_of(lambda: library_parse(path), args.reps)),
        ]
        size = path.stat().st_size
    print(
        f"{args.iterations} iterations x {args.episodes} episodes, {size / 1e6:.2f} MB; "
        f"written with a flush per iteration in {written:.2f} s; best of {args.reps}"
    )
    for name, seconds in rows:
        print(f"{name:<44}{seconds * 1e3:>10.1f} ms")


if __name__ == "__main__":
    main()
