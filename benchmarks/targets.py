"""The project's speed targets, each measured side by side with its peer in this one run, in one
table: what we measured, the peer, the ratio, the target and whether it is met.

Rows (the other scripts in this folder break each one down):

- one run with the defaults (``python -m hrl_trpo algo=vanilla env=cartpole_v1
  algo.batch_steps=5000``, one env, ``--iterations`` iterations) against sb3-contrib's TRPO on
  the same work (``bench_peer.py``; needs the optional ``bench`` extra), each a whole process,
  in turn, the best of ``--reps`` each: in-run (steps over the training's wall time) and whole
  process (steps over the process's);
- the card's command as typed, ``python -m hrl_trpo algo=wgppi env=cartpole -m
  'seed=range(50)'``, against ``python -c "import torch, gymnasium"``, in turn;
- Swimmer-v5 sampling (Fig. 2.3's batch, 10 sub-envs, the policy in the loop) against MuJoCo's
  ``mj_step`` of the same steps in a bare loop, the ceiling of any backend with its exact
  dynamics on one core (``bench_sampling.py``);
- a Fig. 2.3 run against stepping its env alone for as many steps (random actions);
- the KNN baseline's time on a 5000-step batch, and the start-up of a one-iteration run;
- the peak memory of a 50-seed WGPPI group (``bench_groups.py``; no target).

Usage: python benchmarks/targets.py [--iterations 10] [--reps 3]
"""

from __future__ import annotations

import argparse
import json
import os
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
import bench_sampling

from hrl_trpo.app.run import run_group
from hrl_trpo.config import CONF_DIR, KNNConfig
from hrl_trpo.core.baselines import knn_baseline

Row = tuple[str, str, str, str, str, str]
SKIPPED = "skipped: pip install '.[bench]'"
HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
DEFAULT_RUN = ["-m", "hrl_trpo", "algo=vanilla", "env=cartpole_v1", "algo.batch_steps=5000"]
CARD = ["-m", "hrl_trpo", "algo=wgppi", "env=cartpole", "-m", "seed=range(50)"]
PEER = """\
import sys, time
start = time.perf_counter()
sys.path.insert(0, {here!r})
import torch
torch.set_num_threads(1)
import bench_peer
print(bench_peer.peer({iterations}), time.perf_counter() - start)
"""


def compared(name: str, ours: float, peer: float, target: float, unit: str, rate: bool) -> Row:
    """A row against a target ratio: for a ``rate`` ours should be at least ``target`` times the
    peer's, for a time at most ``target`` times."""
    ratio = ours / peer
    value = "{:,.0f} {}" if rate else "{:.2f} {}"
    met = ratio >= target if rate else ratio <= target
    return (
        name,
        value.format(ours, unit),
        value.format(peer, unit),
        f"{ratio:.1f}x" if ratio >= 10 else f"{ratio:.2f}x",
        f"{'>=' if rate else '<='} {target:g}x",
        "yes" if met else "no",
    )


def has_sb3() -> bool:
    """Whether sb3-contrib (the optional ``bench`` extra) can be imported."""
    try:
        import sb3_contrib  # noqa: F401
    except ImportError:
        return False
    return True


def default_run(iterations: int, out: Path) -> tuple[float, float]:
    """In-run and whole-process steps/s of one run with the defaults (:data:`DEFAULT_RUN`), a
    process of its own; in-run is its steps over its training's wall time (``done.json``)."""
    start = time.perf_counter()
    cmd = [sys.executable, *DEFAULT_RUN, f"iterations={iterations}", f"hydra.run.dir={out}"]
    subprocess.run(cmd, cwd=bench_sampling.ROOT, check=True, capture_output=True)
    whole = time.perf_counter() - start
    summary = json.loads((out / "done.json").read_text())["summary"]
    return summary["env_steps"] / summary["wall_time"], summary["env_steps"] / whole


def peer_run(iterations: int) -> tuple[float, float]:
    """In-run and whole-process steps/s of sb3-contrib's TRPO on the same work, a process of
    its own that imports only what the peer needs (``bench_peer.peer``)."""
    start = time.perf_counter()
    code = PEER.format(here=str(HERE), iterations=iterations)
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True)
    whole = time.perf_counter() - start
    rate, _ = (float(x) for x in out.stdout.split())
    return rate, iterations * 5000 / whole


def against_sb3(iterations: int, reps: int) -> list[Row]:
    """The default run's two rows against sb3-contrib's TRPO, each side the best of ``reps``
    processes taken in turn; without sb3-contrib, ours alone and the peer's cells skipped."""
    peer, ours = has_sb3(), []
    peers: list[tuple[float, float]] = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(reps):
            peers += [peer_run(iterations)] if peer else []
            ours.append(default_run(iterations, Path(tmp) / str(k)))
    rows = []
    names = ("default run vs sb3-contrib TRPO, in-run", "  the same, whole process")
    for k, (name, target) in enumerate(zip(names, (100, 30), strict=True)):
        best = max(o[k] for o in ours)
        if peer:
            rows.append(compared(name, best, max(p[k] for p in peers), target, "/s", rate=True))
        else:
            rows.append((name, f"{best:,.0f} /s", "-", "-", f">= {target}x", SKIPPED))
    return rows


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


def paired(
    ours: list[str], peer: list[str], runs: int, cwd: Path, warm: bool
) -> tuple[float, float]:
    """Median wall seconds of each command as a whole process run in ``cwd``, in turn (ours,
    peer, ours, ...), after one warm-up each if ``warm``, so a drift of the machine's speed hits
    both alike. The repository is on their path: its ``hydra_plugins`` are found from any
    ``cwd``, whichever editable mode installed the project."""
    times: dict[int, list[float]] = {0: [], 1: []}
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
    }
    for _ in range(runs + warm):
        for k, cmd in enumerate((ours, peer)):
            start = time.perf_counter()
            subprocess.run(cmd, cwd=cwd, env=env, check=True, capture_output=True)
            times[k].append(time.perf_counter() - start)
    return statistics.median(times[0][warm:]), statistics.median(times[1][warm:])


def swimmer_against_ceiling(reps: int) -> tuple[float, float]:
    """Steps/s of Swimmer-v5 sampling (Fig. 2.3's batch: 10000 steps on 10 sub-envs) and of its
    ``mj_step`` in a bare loop, each the best of ``reps``, in turn."""
    ours, ceiling = [], []
    for _ in range(reps):
        ours.append(bench_sampling.best_of(bench_sampling.sampler("Swimmer-v5", 10, 10_000), 1))
        ceiling.append(bench_sampling.mujoco_rate())
    return max(ours), max(ceiling)


def table(rows: list[Row]) -> str:
    """The rows under a header, each column padded to its widest cell (two spaces between)."""
    header = ("measure", "ours", "peer", "ratio", "target", "met")
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(5)]
    lines = [header, *rows]
    return "\n".join(
        "  ".join(c.ljust(w) for c, w in zip(line[:5], widths, strict=True)) + "  " + line[5]
        for line in lines
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=10)
    parser.add_argument("--reps", type=int, default=3)
    parser.add_argument("--card-runs", type=int, default=2)
    parser.add_argument("--startup-runs", type=int, default=7)
    args = parser.parse_args()
    torch.set_num_threads(1)
    rows = against_sb3(args.iterations, args.reps)

    with tempfile.TemporaryDirectory() as tmp:  # the card's sweep writes runs/ where it runs
        card_s, imports_s = paired([sys.executable, *CARD],
                                   [sys.executable, "-c", "import torch, gymnasium"],
                                   args.card_runs, Path(tmp), warm=False)  # fmt: skip
    rows.append(compared("card's command, 50 seeds, vs importing torch", card_s, imports_s, 3, "s",
                         rate=False))  # fmt: skip

    ours, ceiling = swimmer_against_ceiling(args.reps)
    name = "Swimmer-v5 sampling vs bare mj_step"
    rows.append(compared(name, ours, ceiling, 0.9, "/s", rate=True))

    run_s, env_s = fig2_3_against_env(3)
    rows.append(compared("Fig. 2.3 run vs its env alone", run_s, env_s, 1.1, "s", rate=False))

    knn = knn_ms(args.reps)
    rows.append(("KNN baseline, 5000-step batch", f"{knn:.1f} ms", "-", "-", "<= 25 ms",
                 "yes" if knn <= 25 else "no"))  # fmt: skip

    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "hrl_trpo", "iterations=1", f"hydra.run.dir={tmp}/${{now:%f}}"]
        imports = [sys.executable, "-c", "import torch, gymnasium"]
        ours_s, peer_s = paired(cmd, imports, args.startup_runs, bench_sampling.ROOT, warm=True)
    rows.append(compared("start-up vs importing torch", ours_s, peer_s, 1.5, "s", rate=False))

    memory = bench_groups.measure("fig3_2", "wgppi", 50, 20)["peak_mb"]
    rows.append(("peak memory, 50-seed WGPPI group", f"{memory:,.0f} MB", "-", "-", "-", "-"))
    print(table(rows))


if __name__ == "__main__":
    main()
