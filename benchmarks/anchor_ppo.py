"""The external anchor of our PPO: ``algo=ppo_rollout`` and Stable-Baselines3's PPO at
rl-baselines3-zoo's tuned hyperparameters (``hyperparams/ppo.yml``), the same seeds, settings
and steps, compared paired by seed on AUC and final return with an equivalence margin of +-5%
of sb3's mean; and each side's in-run speed (env steps over the training's wall and CPU time).

Each seed's curve is the mean return of the episodes that ended in each of ``--bins`` equal
stretches of env steps (a stretch where none ended carries the last value on); its AUC is the
mean over the stretches and its final return the mean return of the episodes that ended in the
last 10% of the steps. Both sides play ``iterations x envs x n_steps`` steps, so their linear
schedules run to 0 over the same steps. The differences (ours - sb3's) get the report's paired
statistics (:mod:`hrl_trpo.report.stats`): the Hodges-Lehmann shift, the signed-rank CI at
90% and the Wilcoxon p; *equivalent* when the CI lies inside the margin (TOST at 5%).

Needs the optional ``bench`` extra for sb3 (``pip install -e '.[bench]'``); without it only our
side runs.

With ``--jobs N`` the seeds run in N processes, each seed's two sides in turn in one of them
(each side's speed is its own process's). With ``--keep DIR`` each seed's two sides are kept in
``DIR`` as they end, and a seed kept there for the same env and iterations is read back rather
than run again: a measurement stopped part way goes on from its last whole seed (its line says
which seeds were read back; their speeds are from the sitting that ran them).

Usage: python benchmarks/anchor_ppo.py [--env CartPole-v1|Acrobot-v1] [--seeds 10] [--bins 100]
       [--iterations N] [--jobs 1] [--keep DIR]
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from hrl_trpo.config import EnvConfig, PPORolloutConfig
from hrl_trpo.learners.rollout import run_seed
from hrl_trpo.report.stats import hodges_lehmann, signed_rank_ci, wilcoxon_p

SKIPPED = "skipped: pip install '.[bench]'"
MARGIN = 0.05  # of sb3's mean
CONFIDENCE = 0.90  # two one-sided tests at 5% each
FINAL_FRACTION = 0.1


@dataclass(frozen=True)
class Zoo:
    """One env's tuned PPO in rl-baselines3-zoo (its other keys at sb3's defaults)."""

    envs: int
    iterations: int  # ceil(n_timesteps / (envs * n_steps)): the rollouts sb3's learn runs
    algo: PPORolloutConfig


ZOO = {
    "CartPole-v1": Zoo(8, 391, PPORolloutConfig(  # n_timesteps 1e5
        n_steps=32, minibatch_size=256, gae_lambda=0.8, gamma=0.98, epochs=20, ent_coef=0.0,
        lr=1e-3, lr_schedule="linear", clip=0.2, clip_schedule="linear",
    )),
    "Acrobot-v1": Zoo(16, 245, PPORolloutConfig(  # n_timesteps 1e6
        normalize_obs=True, normalize_reward=True, n_steps=256, gae_lambda=0.94, gamma=0.99,
        epochs=4, ent_coef=0.0,
    )),
}  # fmt: skip


@dataclass(frozen=True)
class Side:
    """One run's episodes (env steps when each ended, its return) and training time."""

    ended: np.ndarray
    returns: np.ndarray
    wall: float
    cpu: float


def ours(env_id: str, zoo: Zoo, seed: int) -> Side:
    run = run_seed(zoo.algo, EnvConfig(id=env_id), zoo.envs, seed, zoo.iterations)
    eps = run.episodes
    return Side(np.array(eps.env_steps), np.array(eps.returns), run.wall_time, run.cpu_time)


def schedule(kind: str, value: float) -> float | object:
    """sb3's form of a schedule: a float, or the zoo's linear one."""
    return value if kind == "constant" else (lambda progress: progress * value)


def sb3(env_id: str, zoo: Zoo, seed: int) -> Side:
    """Stable-Baselines3's PPO as the zoo builds it: ``make_vec_env`` (Monitor, DummyVecEnv),
    ``VecNormalize(gamma=gamma)`` where the zoo normalises, the zoo's hyperparameters."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    a = zoo.algo
    env = make_vec_env(env_id, n_envs=zoo.envs, seed=seed)
    if a.normalize_obs or a.normalize_reward:
        env = VecNormalize(env, norm_obs=a.normalize_obs, norm_reward=a.normalize_reward,
                           gamma=a.gamma)  # fmt: skip
    ended: list[tuple[int, float]] = []

    class Episodes(BaseCallback):
        def _on_step(self) -> bool:
            for info in self.locals["infos"]:
                if "episode" in info:
                    ended.append((self.num_timesteps, float(info["episode"]["r"])))
            return True

    model = PPO(
        "MlpPolicy", env, n_steps=a.n_steps, batch_size=a.minibatch_size, n_epochs=a.epochs,
        gamma=a.gamma, gae_lambda=a.gae_lambda, ent_coef=a.ent_coef, vf_coef=a.vf_coef,
        max_grad_norm=a.max_grad_norm, learning_rate=schedule(a.lr_schedule, a.lr),
        clip_range=schedule(a.clip_schedule, a.clip), seed=seed, device="cpu",
    )  # fmt: skip
    wall, cpu = time.perf_counter(), time.process_time()
    model.learn(total_timesteps=zoo.iterations * zoo.envs * a.n_steps, callback=Episodes())
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    env.close()
    steps, returns = zip(*ended, strict=True)
    return Side(np.array(steps), np.array(returns), wall, cpu)


def curve_metrics(side: Side, total: int, bins: int) -> tuple[float, float]:
    """The run's AUC over ``bins`` equal stretches of ``total`` steps, and its final return."""
    which = np.minimum((side.ended - 1) * bins // total, bins - 1)
    sums = np.bincount(which, side.returns, minlength=bins)
    counts = np.bincount(which, minlength=bins)
    curve = np.full(bins, np.nan)
    curve[counts > 0] = sums[counts > 0] / counts[counts > 0]
    for k in range(1, bins):  # carry the last value on over stretches where none ended
        curve[k] = curve[k - 1] if math.isnan(curve[k]) else curve[k]
    curve[np.isnan(curve)] = curve[np.isfinite(curve)][0]  # before the first end: the first
    last = side.ended > total * (1 - FINAL_FRACTION)
    final = side.returns[last].mean() if last.any() else side.returns[-1]
    return float(curve.mean()), float(final)


def equivalence(d: np.ndarray, reference_mean: float) -> str:
    """The paired comparison's line for differences ``d`` against +-MARGIN of the reference."""
    margin = MARGIN * abs(reference_mean)
    low, high = signed_rank_ci(d, CONFIDENCE)
    inside = -margin < low and high < margin
    return (
        f"shift {hodges_lehmann(d):+.2f}, mean {d.mean():+.2f}, {CONFIDENCE:.0%} CI "
        f"[{low:+.2f}, {high:+.2f}], margin +-{margin:.2f}, Wilcoxon p {wilcoxon_p(d):.3f}: "
        f"{'equivalent' if inside else 'not shown equivalent'}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", choices=sorted(ZOO), default="CartPole-v1")
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--bins", type=int, default=100)
    parser.add_argument("--iterations", type=int, help="fewer than the zoo's: a quick check")
    parser.add_argument("--jobs", type=int, default=1, help="processes the seeds run in")
    parser.add_argument("--keep", type=Path, help="a folder keeping each seed's sides")
    args = parser.parse_args()
    if args.jobs < 1 or args.seeds < 2:
        parser.error(f"--jobs {args.jobs} --seeds {args.seeds}: give at least 1 job and 2 seeds")
    if args.keep is not None:
        try:  # here, not when the first seed ends
            args.keep.mkdir(parents=True, exist_ok=True)
            (args.keep / ".writable").touch()
            (args.keep / ".writable").unlink()
        except OSError as e:
            parser.error(f"--keep {args.keep}: not a folder this can write in ({e.strerror})")
    torch.set_num_threads(1)
    zoo = ZOO[args.env]
    if args.iterations:
        zoo = Zoo(zoo.envs, args.iterations, zoo.algo)
    total = zoo.iterations * zoo.envs * zoo.algo.n_steps
    have_sb3 = importlib.util.find_spec("stable_baselines3") is not None
    shape = f"{zoo.envs} envs x {zoo.algo.n_steps} steps x {zoo.iterations} iterations"
    print(f"{args.env}: rl-baselines3-zoo's PPO, {shape} = {total:,} steps a run, "
          f"seeds 0..{args.seeds - 1}")  # fmt: skip
    rows: dict[str, list[tuple[float, ...]]] = {"ours": [], "sb3": []}
    jobs = [(args.env, zoo, seed, have_sb3, args.keep) for seed in range(args.seeds)]
    with ProcessPoolExecutor(args.jobs) as pool:
        for seed, (sides, read) in enumerate(pool.map(both_sides, *zip(*jobs, strict=True))):
            for name, side in sides.items():
                auc, final = curve_metrics(side, total, args.bins)
                rows[name].append((auc, final, side.wall, side.cpu))
            print(f"seed {seed}{' (read back)' if read else ''}: " + "; ".join(
                f"{n} AUC {r[-1][0]:.1f} final {r[-1][1]:.1f} ({total / r[-1][3]:,.0f} steps/CPU s)"
                for n, r in rows.items() if r), flush=True)  # fmt: skip
    report(rows, total, have_sb3)


def both_sides(
    env_id: str, zoo: Zoo, seed: int, have_sb3: bool, keep: Path | None = None
) -> tuple[dict[str, Side], bool]:
    """One seed's run of ours and then of sb3's, in turn, so load falls on both alike, and
    whether it was read back from ``keep`` (which holds this seed's sides: kept once run)."""
    wanted = ["ours", "sb3"] if have_sb3 else ["ours"]
    kept = None if keep is None else keep / f"{env_id}_{zoo.iterations}_seed{seed}.npz"
    if kept is not None and kept.exists():
        with np.load(kept) as f:
            if [str(n) for n in f["sides"]] == wanted:
                return {n: Side(f[f"{n}_ended"], f[f"{n}_returns"], *f[f"{n}_times"])
                        for n in wanted}, True  # fmt: skip
    torch.set_num_threads(1)
    sides = {"ours": ours(env_id, zoo, seed)}
    if have_sb3:
        sides["sb3"] = sb3(env_id, zoo, seed)
    if kept is not None:
        kept.parent.mkdir(parents=True, exist_ok=True)
        arrays = {}
        for n, side in sides.items():
            arrays |= {f"{n}_ended": side.ended, f"{n}_returns": side.returns,
                       f"{n}_times": np.array([side.wall, side.cpu])}  # fmt: skip
        partial = kept.with_name(kept.stem + ".partial.npz")
        np.savez(partial, sides=np.array(wanted), **arrays)
        partial.replace(kept)  # whole or absent: a kill while writing keeps no half seed
    return sides, False


def report(rows: dict[str, list[tuple[float, ...]]], total: int, have_sb3: bool) -> None:
    """Each side's means and speed; the paired comparison when sb3 ran."""
    print("side   AUC mean  final mean  in-run steps/s (wall)  steps/s (CPU)")
    for name, r in rows.items():
        if not r:
            print(f"{name:5}  {SKIPPED}")
            continue
        x = np.array(r)
        wall, cpu = total * len(x) / x[:, 2].sum(), total * len(x) / x[:, 3].sum()
        print(f"{name:5}  {x[:, 0].mean():8.1f}  {x[:, 1].mean():10.1f}  {wall:21,.0f}  "
              f"{cpu:13,.0f}")  # fmt: skip
    if not have_sb3:
        return
    a, b = np.array(rows["ours"]), np.array(rows["sb3"])
    for k, metric in enumerate(("AUC", "final return")):
        line = equivalence(a[:, k] - b[:, k], b[:, k].mean())
        print(f"{metric} (ours - sb3, {len(a)} pairs): {line}")
    print(f"speed: ours / sb3 = {b[:, 2].sum() / a[:, 2].sum():.2f}x (wall), "
          f"{b[:, 3].sum() / a[:, 3].sum():.2f}x (CPU); target >= 20x")  # fmt: skip


if __name__ == "__main__":
    main()
