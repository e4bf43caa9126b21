"""``run(cfg, out_dir)``: one seeded run of one algorithm, logged to ``out_dir/metrics.mcap``;
``run_group``: several seeds of it trained together in one process."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from gymnasium.spaces import Box, Space
from omegaconf import DictConfig, OmegaConf

from hrl_trpo.config import ConfigError, validate
from hrl_trpo.envs.make import make_env
from hrl_trpo.envs.vector import VectorEnv, make_vector_env
from hrl_trpo.learners import LEARNERS
from hrl_trpo.learners.base import Learner
from hrl_trpo.logs import METRICS_FILE
from hrl_trpo.logs.mcaplog import RunLog
from hrl_trpo.logs.provenance import git_commit, package_versions
from hrl_trpo.logs.recorder import Recorder, RunSummary
from hrl_trpo.loop import RunFault, train_group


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


def run(
    cfg: DictConfig,
    out_dir: str | Path,
    progress: bool = True,
    overrides: Sequence[str] | None = None,
) -> RunSummary:
    """Validate ``cfg``, seed everything from ``cfg.seed``, train, and log every iteration.

    Seeds: one ``SeedSequence(seed)`` spawns the env's, the action sampler's and torch's streams,
    so a seed reproduces a run bit for bit and paired seeds pair across algorithms. ``progress``
    prints a line every ``cfg.progress_interval_s`` seconds (sweeps turn it off). ``overrides``
    (the command line's) are attached to the log with the resolved config, so the log alone
    says what produced it.
    """
    (result,) = run_group([cfg], [out_dir], progress, [overrides])
    if isinstance(result, BaseException):
        raise result
    return result


def run_group(
    cfgs: Sequence[DictConfig],
    out_dirs: Sequence[str | Path],
    progress: bool = False,
    overrides: Sequence[Sequence[str] | None] | None = None,
) -> list[RunSummary | BaseException]:
    """Runs that differ only in ``seed``, trained together in one process: their sub-envs step
    as one vector env and each run logs to its own ``out_dir/metrics.mcap`` exactly what it
    logs alone (:func:`run`). A run that cannot start (an invalid value, a directory that holds
    a log) or fails (:class:`hrl_trpo.loop.RunFault`) gets its error and the others go on.
    ``overrides``: each run's command line, attached to its log (``None``: nothing attached)."""
    if len(cfgs) != len(out_dirs) or not cfgs:
        raise ValueError(f"{len(cfgs)} configs for {len(out_dirs)} output directories")
    shared = {_without_seed(cfg) for cfg in cfgs}
    if len(shared) != 1:
        raise ValueError("runs trained together may differ only in seed")
    results: list[RunSummary | BaseException | None] = [None] * len(cfgs)
    members: list[int] = []
    for r, cfg in enumerate(cfgs):
        try:
            validate(cfg)
            members.append(r)
        except ConfigError as e:
            results[r] = e
    if members:
        given = overrides or [None] * len(cfgs)
        _train_members(cfgs, [Path(d) for d in out_dirs], given, members, results, progress)
    return [r for r in results if r is not None]  # every run has one by now


def preflight(cfg: DictConfig) -> None:
    """Every check a run makes before it writes anything: the values (:func:`validate`), an env
    that can be made, and a WGPPI distance its action space has. Raises :class:`ConfigError`."""
    validate(cfg)
    env = make_env(cfg.env)
    try:
        _check_distance(cfg, env.action_space)
    finally:
        env.close()


def _check_distance(cfg: DictConfig, action_space: Space) -> None:
    if cfg.algo.get("distance") == "wasserstein2" and not isinstance(action_space, Box):
        raise ConfigError(
            f"algo.distance='wasserstein2' needs continuous actions; {cfg.env.id} has "
            f"{action_space}"
        )


def _without_seed(cfg: DictConfig) -> str:
    plain = OmegaConf.to_container(cfg, resolve=True)
    assert isinstance(plain, dict)
    plain.pop("seed", None)
    return OmegaConf.to_yaml(plain)


def env_seeds(env_ss: np.random.SeedSequence, n: int) -> list[int]:
    """One seed per sub-env: the first is the one a single env always had, the others come from
    ``env_ss``'s children, so adding sub-envs never changes the first one's stream."""
    first = int(env_ss.generate_state(1)[0])
    return [first] + [int(child.generate_state(1)[0]) for child in env_ss.spawn(n - 1)]


def _train_members(
    cfgs: Sequence[DictConfig],
    out_dirs: Sequence[Path],
    overrides: Sequence[Sequence[str] | None],
    members: list[int],
    results: list[RunSummary | BaseException | None],
    progress: bool,
) -> None:
    cfg0, per_run = cfgs[members[0]], cfgs[members[0]].env.num_envs
    streams = {r: np.random.SeedSequence(cfgs[r].seed).spawn(3) for r in members}

    def vector_env(runs: list[int]) -> VectorEnv:
        return make_vector_env(
            cfg0.env, [s for r in runs for s in env_seeds(streams[r][0], per_run)]
        )

    venv = vector_env(members)
    started: list[int] = []
    learners: list[Learner] = []
    recorders: list[Recorder] = []
    stopped = True  # until training returns: an interrupted run's log is left as killed
    try:
        for r in members:
            try:
                learner, runlog = _start(cfgs[r], venv, out_dirs[r], overrides[r], *streams[r][1:])
            except ConfigError as e:
                results[r] = e
                continue
            started.append(r)
            learners.append(learner)
            interval = cfgs[r].progress_interval_s if progress else None
            recorders.append(Recorder(runlog, cfgs[r].iterations, interval))
        if started and len(started) < len(members):  # only the runs that started play
            venv.close()
            venv = vector_env(started)
        failed: dict[int, RunFault] = {}
        if started:
            owner = np.repeat(np.arange(len(started)), per_run)
            failed = train_group(
                learners, recorders, venv, owner, cfg0.iterations, cfg0.env.on_fault
            )
        stopped = False
    finally:
        venv.close()
        for recorder in recorders:
            (recorder.runlog.abandon if stopped else recorder.runlog.close)()
    for k, (r, recorder) in enumerate(zip(started, recorders, strict=True)):
        results[r] = failed[k] if k in failed else recorder.summary(cfg0.iterations)


def _start(
    cfg: DictConfig,
    env: VectorEnv,
    out_dir: Path,
    overrides: Sequence[str] | None,
    act_ss: np.random.SeedSequence,
    torch_ss: np.random.SeedSequence,
) -> tuple[Learner, RunLog]:
    """The run's learner and open log (the learner first: one that cannot be built leaves no
    empty log behind)."""
    _check_distance(cfg, env.action_space)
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
    config = OmegaConf.to_yaml(cfg, resolve=True)
    listed = None if overrides is None else list(overrides)
    return learner, RunLog(path, metadata, config, overrides=listed)
