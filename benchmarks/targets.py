"""The project's speed targets, each measured side by side with its peer in this one run, in one
table: what we measured, the peer, the ratio, the target and whether it is met.

Rows (the other scripts in this folder break each one down):

- one run with the defaults (``python -m hrl_trpo algo=vanilla env=cartpole_v1
  algo.batch_steps=5000``: one env, ``--iterations`` 100) against sb3-contrib's TRPO
  (``bench_peer.py``; needs the optional ``bench`` extra), each a process of its own, in turn,
  the best of ``--reps`` each: in-run (steps over the training's wall time) and whole process
  (steps over the process's; the peer's on our steps is its start-up plus them at its pace,
  measured over ``--peer-iterations`` batches), and the whole process's bound: the peer's whole
  process against our start-up and exit alone (our training taking no time);
- the card's command as typed, ``python -m hrl_trpo algo=wgppi env=cartpole -m
  'seed=range(50)'``, against ``python -c "import torch, gymnasium"``, in turn ``--card-runs``
  times each (the median of each: the import's own time varies widely from run to run on a
  shared machine, so a pair or two cannot place the ratio), and its floor: that import, then its
  seed groups' training alone (their wall time, run side by side);
- Swimmer-v5 sampling (Fig. 2.3's batch, 10 sub-envs, the policy in the loop) against MuJoCo's
  ``mj_step`` of the same steps (the same states and actions) in a bare loop, the ceiling of
  any backend with its exact dynamics on one core (``bench_sampling.py`` breaks sampling down);
- a Fig. 2.3 run against stepping its env alone for as many steps (random actions), in turn;
- the KNN baseline on a 5000-step batch against the same baseline as :data:`REFERENCE` has it
  (its ``hrl_trpo/core/baselines.py``, read from git), in turn ("no slower than today");
- the start-up of a one-iteration run;
- our PPO against Stable-Baselines3's on rl-baselines3-zoo's CartPole-v1 settings
  (``anchor_ppo.py``; the ``bench`` extra), ``--ppo-iterations`` rollouts, in-run, in turn,
  and the floor of that work (its update's matrix products alone) against the same peer;
- the peak memory of a 50-seed WGPPI group (``bench_groups.py``; no target).

The project's modules are byte-compiled first, as pip compiles an installed package's: where
``PYTHONDONTWRITEBYTECODE`` is set, each process would otherwise compile them afresh while
torch's and the other dependencies' come compiled.

Usage: python benchmarks/targets.py [--iterations 100] [--peer-iterations 3] [--reps 3]
       [--ppo-iterations 40] [--knn-rounds 25]
"""

from __future__ import annotations

import argparse
import compileall
import importlib.util
import itertools
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import ModuleType

import gymnasium as gym
import mujoco
import numpy as np
import torch
from hydra import compose, initialize_config_dir

sys.path.insert(0, str(Path(__file__).resolve().parent))
import anchor_ppo
import bench_groups
import bench_iteration
import bench_knn
import bench_sampling

from hrl_trpo.app.run import run_group
from hrl_trpo.config import CONF_DIR, EnvConfig, KNNConfig
from hrl_trpo.core.baselines import knn_baseline
from hrl_trpo.core.policies import GaussianMLP
from hrl_trpo.envs.sampler import Sampler
from hrl_trpo.envs.vector import SwimmerVector, make_vector_env

Row = tuple[str, str, str, str, str, str]
SKIPPED = "skipped: pip install '.[bench]'"
HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
DEFAULT_RUN = ["-m", "hrl_trpo", "algo=vanilla", "env=cartpole_v1", "algo.batch_steps=5000"]
CARD = ["-m", "hrl_trpo", "algo=wgppi", "env=cartpole", "-m", "seed=range(50)"]
REFERENCE = "bdb56597288a0a2914f22108488a671ef8d2891c"
"""The commit the targets' "no slower than today" is measured against (the KNN row), the one
``reproduction_ab.py --reference`` is given in the recorded A/B."""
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


def has_sb3(module: str = "sb3_contrib") -> bool:
    """Whether ``module`` of the optional ``bench`` extra (sb3-contrib, stable-baselines3) can
    be imported."""
    try:
        __import__(module)
    except ImportError:
        return False
    return True


def default_run(iterations: int, out: Path) -> tuple[float, float, float]:
    """In-run and whole-process steps/s, and the steps, of one run with the defaults
    (:data:`DEFAULT_RUN`), a process of its own; in-run is its steps over its training's wall
    time (``done.json``)."""
    start = time.perf_counter()
    cmd = [sys.executable, *DEFAULT_RUN, f"iterations={iterations}", f"hydra.run.dir={out}"]
    subprocess.run(cmd, cwd=bench_sampling.ROOT, check=True, capture_output=True)
    whole = time.perf_counter() - start
    summary = json.loads((out / "done.json").read_text())["summary"]
    steps = summary["env_steps"]
    return steps / summary["wall_time"], steps / whole, steps


def peer_run(iterations: int) -> tuple[float, float]:
    """sb3-contrib's TRPO learning ``iterations`` batches in a process of its own that imports
    only what the peer needs (``bench_peer.peer``): its in-run steps/s and the seconds of the
    process beyond its training (start-up and exit)."""
    start = time.perf_counter()
    code = PEER.format(here=str(HERE), iterations=iterations)
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True)
    whole = time.perf_counter() - start
    rate = float(out.stdout.split()[0])
    return rate, whole - iterations * 5000 / rate


def against_sb3(iterations: int, peer_iterations: int, reps: int) -> list[Row]:
    """The default run's two rows against sb3-contrib's TRPO, each side the best of ``reps``
    processes taken in turn. Ours runs ``iterations``; the peer ``peer_iterations`` (its pace
    is steady), its whole process on our steps being its start-up plus those steps at its
    pace. Without sb3-contrib: ours alone, the peer's cells skipped."""
    peer, ours = has_sb3(), []
    peers: list[tuple[float, float]] = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(reps):
            peers += [peer_run(peer_iterations)] if peer else []
            ours.append(default_run(iterations, Path(tmp) / str(k)))
    (in_run, whole, steps) = (max(o[k] for o in ours) for k in range(3))
    names = ("default run vs sb3-contrib TRPO, in-run", "  the same, whole process")
    if not peer:
        return [
            (name, f"{rate:,.0f} /s", "-", "-", f">= {target}x", SKIPPED)
            for name, rate, target in zip(names, (in_run, whole), (100, 30), strict=True)
        ]
    pace, start = max(p[0] for p in peers), min(p[1] for p in peers)
    peer_whole = steps / (start + steps / pace)
    ours_start = min(o[2] / o[1] - o[2] / o[0] for o in ours)  # a process less its training
    bound = "  its bound: our start-up and exit alone, no training"
    return [
        compared(names[0], in_run, pace, 100, "/s", rate=True),
        compared(names[1], whole, peer_whole, 30, "/s", rate=True),
        compared(bound, steps / ours_start, peer_whole, 30, "/s", rate=True),
    ]


def ppo_against_sb3(iterations: int, reps: int) -> list[Row]:
    """Our PPO on fixed-length rollouts against Stable-Baselines3's PPO on the same work:
    rl-baselines3-zoo's CartPole-v1 settings (``anchor_ppo.py``) for ``iterations`` rollouts of
    seed 0, in-run steps/s (over the training's wall time), each the best of ``reps``, in turn;
    and the same work's floor (:func:`ppo_products_seconds`) against the peer: the most any PPO
    doing its matrix products could reach. Without stable-baselines3: ours and the floor alone,
    the peer's cells skipped."""
    env, base = "CartPole-v1", anchor_ppo.ZOO["CartPole-v1"]
    zoo = anchor_ppo.Zoo(base.envs, iterations, base.algo)
    steps = zoo.envs * zoo.algo.n_steps * iterations
    peer, ours, theirs = has_sb3("stable_baselines3"), [], []
    for _ in range(reps):
        ours.append(steps / anchor_ppo.ours(env, zoo, 0).wall)
        theirs += [steps / anchor_ppo.sb3(env, zoo, 0).wall] if peer else []
    floor = steps / ppo_products_seconds(zoo, 4, reps)
    names = ("PPO (the zoo's CartPole-v1) vs sb3's PPO, in-run",
             "  its floor: the update's matrix products alone")  # fmt: skip
    if not peer:
        return [(name, f"{rate:,.0f} /s", "-", "-", ">= 20x", SKIPPED)
                for name, rate in zip(names, (max(ours), floor), strict=True)]  # fmt: skip
    return [compared(name, rate, max(theirs), 20, "/s", rate=True)
            for name, rate in zip(names, (max(ours), floor), strict=True)]  # fmt: skip


def ppo_products(zoo: anchor_ppo.Zoo, obs_dim: int, actions: int) -> list[tuple[int, int, int]]:
    """The matrix products ``(m, k, n)`` (an ``(m, k) @ (k, n)``) of one rollout of ``zoo``'s PPO
    and its update. Per minibatch step each of the two MLPs (actor, critic: ``net_arch`` and a
    head of ``actions`` or 1) takes a product per layer forward, and backward one per layer's
    weight gradient and one per hidden input's gradient; acting, a product per layer for each
    env step's states."""
    a = zoo.algo
    rollout = zoo.envs * a.n_steps
    rows = [min(a.minibatch_size, rollout - k) for k in range(0, rollout, a.minibatch_size)]
    shapes = []
    for head in (actions, 1):
        layers = list(itertools.pairwise([obs_dim, *a.net_arch, head]))
        for m in rows * a.epochs:
            shapes += [(m, k, n) for k, n in layers]  # forward
            shapes += [(k, m, n) for k, n in layers]  # each weight's gradient
            shapes += [(m, n, k) for k, n in layers[1:]]  # each hidden input's gradient
        shapes += [(zoo.envs, k, n) for k, n in layers] * a.n_steps  # acting
    return shapes


def ppo_products_seconds(zoo: anchor_ppo.Zoo, obs_dim: int, reps: int) -> float:
    """Seconds of :func:`ppo_products` alone for ``zoo.iterations`` rollouts of CartPole-v1
    (float32, one thread, into preallocated outputs; the best of ``reps``): a floor under any
    PPO that computes the same update."""
    products = [(torch.randn(m, k), torch.randn(k, n), torch.empty(m, n))
                for m, k, n in ppo_products(zoo, obs_dim, 2)]  # fmt: skip

    def rollout_products() -> None:
        for x, w, out in products:
            torch.mm(x, w, out=out)

    return zoo.iterations * bench_iteration.best_of(rollout_products, reps)


def fig2_3_against_env(iterations: int, rounds: int) -> tuple[float, float]:
    """Median seconds of a Fig. 2.3 run (``iterations`` batches of 10000 steps) and of stepping
    its env alone with random actions for as many steps, the two in turn over ``rounds``
    rounds, so a drift of the machine's speed hits both alike."""
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose("config", overrides=["experiment=fig2_3", f"iterations={iterations}"])
    env = gym.make("Swimmer-v5", disable_env_checker=True)
    env.reset(seed=0)
    env.action_space.seed(0)
    runs, envs = [], []
    for r in range(rounds):
        with tempfile.TemporaryDirectory() as tmp:
            (summary,) = run_group([cfg], [Path(tmp) / str(r)])
        runs.append(summary.wall_time)
        start = time.perf_counter()
        for _ in range(summary.env_steps):
            if env.step(env.action_space.sample())[3]:
                env.reset()
        envs.append(time.perf_counter() - start)
    return statistics.median(runs), statistics.median(envs)


def card_training_seconds(cwd: Path) -> float:
    """The median over the card's sweeps under ``cwd`` of their training's wall time: the
    longest seed group's (each seed's ``done.json`` gives its group's)."""
    sweeps = sorted({p.parent.parent for p in cwd.glob("runs/multirun/*/*/*/done.json")})
    return statistics.median(
        max(json.loads(p.read_text())["summary"]["wall_time"] for p in d.glob("*/done.json"))
        for d in sweeps
    )


def reference_baselines() -> ModuleType | None:
    """:data:`REFERENCE`'s ``hrl_trpo.core.baselines``, read from git and loaded as a module of
    its own, or None where this clone does not have that commit (a shallow clone, a copy
    without git)."""
    try:
        shown = subprocess.run(
            ["git", "-C", str(ROOT), "show", f"{REFERENCE}:hrl_trpo/core/baselines.py"],
            capture_output=True,
            text=True,
        )
    except OSError:  # no git on this machine
        return None
    if shown.returncode != 0:
        return None
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "reference_baselines.py"
        path.write_text(shown.stdout)
        spec = importlib.util.spec_from_file_location("reference_baselines", path)
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = module  # its dataclasses look their module up
        spec.loader.exec_module(module)
    return module


KNN_SAME_SPEED = 1.02
"""The KNN row's target: ours at most this times the reference's time."""


def knn_against_reference(rounds: int) -> Row:
    """The KNN baseline (the schema's k and alpha) on a 5000-step CartPole-v1 batch of the
    zero-initialised policy (``bench_knn.batch_states``) against :func:`reference_baselines`'
    on the same batch, each called once a round in turn over ``rounds`` rounds: the median of
    each side's milliseconds. Both must find the same baseline, bit for bit. The two make the
    same nanoflann query, the rest of either call a few array operations, so "no slower" is
    within :data:`KNN_SAME_SPEED` of the reference's time, about twice the spread of the
    reference timed against itself in the same way."""
    name = "KNN baseline, 5000-step batch, vs the reference's"
    reference = reference_baselines()
    obs = bench_knn.batch_states("CartPole-v1", 5000)
    q = np.linspace(0.0, 1.0, len(obs))
    k, alpha, leave_one_out = KNNConfig.k, KNNConfig.alpha, KNNConfig.leave_one_out
    sides = [lambda: knn_baseline(obs, q, k, alpha, leave_one_out)]
    if reference is not None:
        sides.append(lambda: reference.knn_baseline(obs, q, k, alpha, leave_one_out))
        if not np.array_equal(sides[0](), sides[1]()):
            raise SystemExit("targets: the KNN baseline differs from the reference's")
    times: list[list[float]] = [[] for _ in sides]
    for _ in range(rounds):
        for side, fn in zip(times, sides, strict=True):
            start = time.perf_counter()
            fn()
            side.append(1e3 * (time.perf_counter() - start))
    ours, *peer = (statistics.median(t) for t in times)
    if not peer:
        skipped = "skipped: the reference is not in git here"
        return (name, f"{ours:.1f} ms", "-", "-", f"<= {KNN_SAME_SPEED:g}x", skipped)
    return compared(name, ours, peer[0], KNN_SAME_SPEED, "ms", rate=False)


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
    """Steps/s of Swimmer-v5 sampling (Fig. 2.3's batch: 10000 steps on 10 sub-envs, its
    Gaussian MLP at the seed-0 initialisation) and of the same steps' ``mj_step`` calls alone:
    the episodes' actions replayed on sub-envs reset as the sampler's were (the same states,
    so the same physics), in a bare loop. Each the best of ``reps``, in turn."""
    policy = GaussianMLP(8, 2)
    theta = policy.init_params(torch.Generator().manual_seed(0))
    cfg, seeds = EnvConfig(id="Swimmer-v5"), list(range(10))
    ours, ceiling = [], []
    for _ in range(reps):
        venv = make_vector_env(cfg, seeds)
        act = policy.batch_actor(theta, np.random.default_rng(0))
        start = time.perf_counter()
        episodes = [e for _, e in Sampler(venv, [act], 10_000)]
        ours.append(sum(e.steps for e in episodes) / (time.perf_counter() - start))
        ceiling.append(bare_mj_steps(make_vector_env(cfg, seeds), [e.actions for e in episodes]))
    return max(ours), max(ceiling)


def bare_mj_steps(venv: SwimmerVector, actions: list[np.ndarray]) -> float:
    """Steps/s of replaying ``actions[i]`` (an episode each, in lockstep) on sub-env ``i`` of
    ``venv`` from its next reset: the ``mj_step`` calls alone, each after its control is set."""
    for i in range(len(actions)):
        venv.reset(i)
    step, model, skip = mujoco.mj_step, venv.model, venv.frame_skip
    datas = venv.datas[: len(actions)]
    steps = sum(len(a) for a in actions)
    start = time.perf_counter()
    for t in range(max(len(a) for a in actions)):
        for data, played in zip(datas, actions, strict=True):
            if t < len(played):
                data.ctrl[:] = played[t]
                step(model, data, skip)
    return steps / (time.perf_counter() - start)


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
    parser.add_argument("--iterations", type=int, default=100, help="the default run's")
    parser.add_argument("--peer-iterations", type=int, default=3)
    parser.add_argument("--reps", type=int, default=3)
    parser.add_argument("--card-runs", type=int, default=7)
    parser.add_argument("--startup-runs", type=int, default=7)
    parser.add_argument("--knn-rounds", type=int, default=25)
    parser.add_argument("--ppo-iterations", type=int, default=40, help="the PPO row's rollouts")
    args = parser.parse_args()
    for key, value in vars(args).items():  # every option is a count
        if value < 1:
            parser.error(f"--{key.replace('_', '-')} {value}: give at least 1")
    for package in ("hrl_trpo", "hydra_plugins"):  # only the stale files
        compileall.compile_dir(ROOT / package, quiet=1)
    torch.set_num_threads(1)
    rows = against_sb3(args.iterations, args.peer_iterations, args.reps)

    with tempfile.TemporaryDirectory() as tmp:  # the card's sweep writes runs/ where it runs
        card_s, imports_s = paired([sys.executable, *CARD],
                                   [sys.executable, "-c", "import torch, gymnasium"],
                                   args.card_runs, Path(tmp), warm=False)  # fmt: skip
        floor_s = imports_s + card_training_seconds(Path(tmp))
    rows.append(compared("card's command, 50 seeds, vs importing torch", card_s, imports_s, 3, "s",
                         rate=False))  # fmt: skip
    rows.append(compared("  its floor: the import, then its groups' training alone", floor_s,
                         imports_s, 3, "s", rate=False))  # fmt: skip

    ours, ceiling = swimmer_against_ceiling(args.reps)
    name = "Swimmer-v5 sampling vs its mj_steps alone"
    rows.append(compared(name, ours, ceiling, 0.9, "/s", rate=True))

    run_s, env_s = fig2_3_against_env(3, args.reps)
    rows.append(compared("Fig. 2.3 run vs its env alone", run_s, env_s, 1.1, "s", rate=False))

    rows.append(knn_against_reference(args.knn_rounds))

    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "hrl_trpo", "iterations=1", f"hydra.run.dir={tmp}/${{now:%f}}"]
        imports = [sys.executable, "-c", "import torch, gymnasium"]
        ours_s, peer_s = paired(cmd, imports, args.startup_runs, bench_sampling.ROOT, warm=True)
    rows.append(compared("start-up vs importing torch", ours_s, peer_s, 1.5, "s", rate=False))

    rows += ppo_against_sb3(args.ppo_iterations, args.reps)

    memory = bench_groups.measure("fig3_2", "wgppi", 50, 20)["peak_mb"]
    rows.append(("peak memory, 50-seed WGPPI group", f"{memory:,.0f} MB", "-", "-", "-", "-"))
    print(table(rows))


if __name__ == "__main__":
    main()
