"""``run(cfg, out_dir)``: one seeded run of one algorithm, logged to ``out_dir/metrics.mcap``."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch
from gymnasium.spaces import Box
from omegaconf import DictConfig, OmegaConf

from hrl_trpo.config import ConfigError, validate
from hrl_trpo.envs.vector import VectorEnv, make_vector_env
from hrl_trpo.learners import LEARNERS
from hrl_trpo.logs.mcaplog import RunLog
from hrl_trpo.logs.provenance import git_commit, package_versions
from hrl_trpo.logs.recorder import Recorder, RunSummary
from hrl_trpo.loop import train

METRICS_FILE = "metrics.mcap"


def _prepare_out_dir(out_dir: Path) -> Path:
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(
            f"output directory {str(out_dir)!r} cannot be created: {e.strerror}"
        ) from None
    path = out_dir / METRICS_FILE
    if path.exists():
        raise ConfigError(
            f"{str(path)!r} already exists: pick a new hydra.run.dir, nothing was overwritten"
        )
    if not os.access(out_dir, os.W_OK):
        raise ConfigError(f"output directory {str(out_dir)!r} is not writable")
    return path


def run(cfg: DictConfig, out_dir: str | Path, progress: bool = True) -> RunSummary:
    """Validate ``cfg``, seed everything from ``cfg.seed``, train, and log every iteration.

    Seeds: one ``SeedSequence(seed)`` spawns the env's, the action sampler's and torch's streams,
    so a seed reproduces a run bit for bit and paired seeds pair across algorithms. ``progress``
    prints a line every ``cfg.progress_interval_s`` seconds (sweeps turn it off).
    """
    validate(cfg)
    env_ss, act_ss, torch_ss = np.random.SeedSequence(cfg.seed).spawn(3)
    env = make_vector_env(cfg.env, env_seeds(env_ss, cfg.env.num_envs))
    try:
        return _run(cfg, env, Path(out_dir), progress, act_ss, torch_ss)
    finally:
        env.close()


def env_seeds(env_ss: np.random.SeedSequence, n: int) -> list[int]:
    """One seed per sub-env: the first is the one a single env always had, the others come from
    ``env_ss``'s children, so adding sub-envs never changes the first one's stream."""
    first = int(env_ss.generate_state(1)[0])
    return [first] + [int(child.generate_state(1)[0]) for child in env_ss.spawn(n - 1)]


def _run(
    cfg: DictConfig,
    env: VectorEnv,
    out_dir: Path,
    progress: bool,
    act_ss: np.random.SeedSequence,
    torch_ss: np.random.SeedSequence,
) -> RunSummary:
    if cfg.algo.get("distance") == "wasserstein2" and not isinstance(env.action_space, Box):
        raise ConfigError(
            f"algo.distance='wasserstein2' needs continuous actions; {cfg.env.id} has "
            f"{env.action_space}"
        )
    path = _prepare_out_dir(out_dir)
    torch.set_num_threads(cfg.torch_threads)
    rng = np.random.default_rng(act_ss)
    generator = torch.Generator().manual_seed(int(torch_ss.generate_state(1)[0]))
    learner = LEARNERS[cfg.algo.name](cfg, env, rng, generator)
    metadata = {
        "algo": cfg.algo.name,
        "env": cfg.env.id,
        "seed": cfg.seed,
        "git_commit": git_commit(),
        **{f"version.{k}": v for k, v in package_versions().items()},
    }
    with RunLog(path, metadata, OmegaConf.to_yaml(cfg, resolve=True)) as runlog:
        recorder = Recorder(runlog, cfg.iterations, cfg.progress_interval_s if progress else None)
        train(learner, env, cfg.iterations, recorder)
        return recorder.summary(cfg.iterations)
