"""The part of the reproduction's time its records pin: Fig. 3.1's exact KNN search, timed in
the figure's own seed groups at full scale.

Trains one seed group of each of Fig. 3.1's families in this process, as ``./reproduce.sh full
fig3_1`` runs them on two cores (a group per core: seeds 0-24 of ``vanilla`` and ``knn`` on one
env, by default), with every call of the baseline's nanoflann query timed, and prints each
group's seconds, its search's seconds and their share. The search is the reference's own call
(``targets.py``'s KNN row) and finds the exact neighbours the records need; no exact search this
project's dependencies offer is faster (``bench_knn.py``). So the search's seconds are a floor
under the figure's time that no change keeping the records goes below: the sum over the
families is what one core spends searching while the figure runs. Two groups running at once
(``reproduce.sh``'s two cores) share the machine's caches, so the figure takes longer there than
its groups do here, one at a time.

Usage: python benchmarks/reproduction_floor.py [--seeds 25] [--iterations 100]
       [--envs cartpole cartpole_v1 acrobot]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from hydra import compose, initialize_config_dir
from hydra.errors import HydraException
from omegaconf.errors import OmegaConfBaseException
from profile_group import positive

import hrl_trpo.core.baselines as baselines
from hrl_trpo.app.errors import one_line
from hrl_trpo.app.run import run_group
from hrl_trpo.config import CONF_DIR

FIGURE, ALGOS = "fig3_1", ("vanilla", "knn")
ENVS = ("cartpole", "cartpole_v1", "acrobot")


class TimedSearch:
    """``baselines._nanoflann`` with its calls counted and their wall seconds summed."""

    def __init__(self, search: Callable[[np.ndarray, int], tuple[np.ndarray, np.ndarray]]) -> None:
        self.search, self.calls, self.seconds = search, 0, 0.0

    def __call__(self, obs: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        start = time.perf_counter()
        found = self.search(obs, k)
        self.seconds += time.perf_counter() - start
        self.calls += 1
        return found


def group(env: str, seeds: int, iterations: int) -> tuple[float, TimedSearch]:
    """Wall seconds of one group of ``seeds`` runs of each of :data:`ALGOS` on ``env`` under
    Fig. 3.1, and its search's timer."""
    overrides = [f"experiment={FIGURE}", f"env={env}", f"iterations={iterations}"]
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        try:
            cfgs = [
                compose("config", overrides=[*overrides, f"algo={a}", f"seed={s}"])
                for s in range(seeds)
                for a in ALGOS
            ]
        except (HydraException, OmegaConfBaseException) as e:  # a bad env name
            raise SystemExit(f"reproduction_floor: {one_line(e)}") from None
    timer = TimedSearch(baselines._nanoflann)
    baselines._nanoflann = timer  # knn_neighbours looks it up in its module at each call
    try:
        with tempfile.TemporaryDirectory() as tmp:
            start = time.perf_counter()
            results = run_group(cfgs, [Path(tmp) / str(r) for r in range(len(cfgs))])
            seconds = time.perf_counter() - start
    finally:
        baselines._nanoflann = timer.search
    failed = [r for r in results if isinstance(r, BaseException)]
    if failed:
        raise SystemExit(f"reproduction_floor: a run failed: {one_line(failed[0])}")
    return seconds, timer


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=positive, default=25)
    parser.add_argument("--iterations", type=positive, default=100)
    parser.add_argument("--envs", nargs="+", default=list(ENVS))
    args = parser.parse_args()
    print(f"{FIGURE}: one group per env, {args.seeds} seeds x {' + '.join(ALGOS)}, "
          f"{args.iterations} iterations, one at a time")  # fmt: skip
    print(f"{'env':<14}{'group':>9}{'search':>9}{'share':>8}{'calls':>7}{'per call':>10}")
    total = searched = 0.0
    for env in args.envs:
        seconds, timer = group(env, args.seeds, args.iterations)
        total, searched = total + seconds, searched + timer.seconds
        per_call = 1e3 * timer.seconds / max(timer.calls, 1)
        print(f"{env:<14}{seconds:8.1f}s{timer.seconds:8.1f}s{100 * timer.seconds / seconds:7.1f}%"
              f"{timer.calls:7d}{per_call:8.1f}ms")  # fmt: skip
    print(f"{'all':<14}{total:8.1f}s{searched:8.1f}s{100 * searched / total:7.1f}%")
    print(f"the floor: {searched:.1f} s of one core's time in the figure is the exact search")


if __name__ == "__main__":
    main()
