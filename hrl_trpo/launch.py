"""What the seed-group launchers (``hydra/launcher=groups``, ``groups_slurm``, ...) run: a sweep's
jobs split into groups of jobs that differ only in ``seed`` and ``algo``, and a group trained in
one process (:func:`hrl_trpo.run.run_group`). The launcher classes themselves are in
``hydra_plugins/hrl_trpo_launcher``; they hand the groups to joblib or submitit.
"""

from __future__ import annotations

import copy
import itertools
import logging
import math
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hydra.core.config_loader import ConfigLoader
from hydra.core.hydra_config import HydraConfig
from hydra.core.singleton import Singleton
from hydra.core.utils import JobReturn, JobStatus, configure_log, run_job, setup_globals
from hydra.types import HydraContext
from omegaconf import DictConfig, OmegaConf, open_dict

from hrl_trpo.config import ConfigError
from hrl_trpo.logs import ERROR_FILE

log = logging.getLogger("hrl_trpo")

Job = tuple[int, list[str]]
"""A sweep job: its number and its overrides."""


def _without_seed(overrides: Sequence[str]) -> tuple[str, ...]:
    return tuple(o for o in overrides if o.split("=", 1)[0].lstrip("+~") != "seed")


def check_group_size(group_size: int | None) -> None:
    """``hydra.launcher.group_size`` is None (the default) or at least 1."""
    if group_size is not None and group_size < 1:
        raise ConfigError(f"hydra.launcher.group_size={group_size} is invalid: must be >= 1")


def _playing_together(overrides: Sequence[str]) -> tuple[str, ...]:
    """The overrides but ``seed`` and ``algo`` (its choice and its keys): jobs that agree on
    these step one vector env (:func:`hrl_trpo.run.run_group`)."""
    return tuple(o for o in _without_seed(overrides) if _key(o) != "algo")


def _key(override: str) -> str:
    return override.split("=", 1)[0].lstrip("+~").split(".", 1)[0]


def seed_groups(
    job_overrides: Sequence[Sequence[str]], first: int, workers: int, group_size: int | None
) -> list[list[Job]]:
    """The jobs as groups of jobs whose overrides differ only in ``seed`` and ``algo``: a
    family, whose runs step one vector env, wider and so faster per step than one algorithm's.

    Each family is cut into groups of at most ``group_size`` jobs, as evenly as its size allows,
    each group holding a run of consecutive seeds of each of the family's configurations (the
    jobs that differ only in ``seed``). By default a family is cut into one group per worker, so
    each family runs on every worker at once and ends on all of them at about the same time: no
    family or configuration, however much slower than the others, is left to run on one worker
    while the rest stand idle.
    """
    check_group_size(group_size)
    families: dict[tuple[str, ...], dict[tuple[str, ...], list[Job]]] = {}
    for i, overrides in enumerate(job_overrides):
        family = families.setdefault(_playing_together(overrides), {})
        family.setdefault(_without_seed(overrides), []).append((first + i, list(overrides)))
    groups = []
    for configurations in families.values():
        # the configurations' k-th seeds side by side, then cut into runs of consecutive jobs
        ranked = sorted(
            (k, c, job)
            for c, seeds in enumerate(configurations.values())
            for k, job in enumerate(seeds)
        )
        jobs = [job for _, _, job in ranked]
        size = group_size or math.ceil(len(jobs) / max(workers, 1))
        n = math.ceil(len(jobs) / size)
        cuts = [round(k * len(jobs) / n) for k in range(n + 1)]
        groups += [sorted(jobs[a:b]) for a, b in itertools.pairwise(cuts)]
    return groups


class SweepComposer:
    """Each job's config as Hydra's ``load_sweep_config`` composes it (~70 ms a job), but
    composed once per family of jobs that differ only in ``seed``: another seed's config is the
    family's first with its ``seed=...`` applied the way Hydra applies an override, and its
    ``hydra.overrides.task`` and ``hydra.job.override_dirname`` made as Hydra makes them
    (tests/test_launch.py compares every key). A job without exactly one plain ``seed=``
    override is composed in full."""

    def __init__(self, loader: ConfigLoader, master: DictConfig) -> None:
        self.loader, self.master = loader, master
        self._first: dict[tuple[str, ...], tuple[DictConfig, str]] = {}

    def __call__(self, overrides: Sequence[str]) -> DictConfig:
        overrides = list(overrides)
        seeds = [o for o in overrides if o.split("=", 1)[0] == "seed"]
        family = _without_seed(overrides)
        if len(seeds) != 1 or family not in self._first:
            cfg = self.loader.load_sweep_config(self.master, overrides)
            if len(seeds) == 1:  # a copy: the caller may set flags on cfg (run_job does)
                self._first[family] = (copy.deepcopy(cfg), seeds[0])
            return cfg
        first, first_seed = self._first[family]
        return self._with_seed(first, first_seed, seeds[0])

    def _with_seed(self, first: DictConfig, first_seed: str, seed: str) -> DictConfig:
        from hydra._internal.config_loader_impl import ConfigLoaderImpl, get_overrides_dirname
        from hydra.core.override_parser.overrides_parser import OverridesParser

        parser = OverridesParser.create()
        cfg = copy.deepcopy(first)
        ConfigLoaderImpl._apply_overrides_to_config(parser.parse_overrides([seed]), cfg)
        task = [seed if line == first_seed else line for line in cfg.hydra.overrides.task]
        cfg.hydra.overrides.task = task
        dirname = cfg.hydra.job.config.override_dirname
        cfg.hydra.job.override_dirname = get_overrides_dirname(
            overrides=parser.parse_overrides(task),
            kv_sep=dirname.kv_sep,
            item_sep=dirname.item_sep,
            exclude_keys=dirname.exclude_keys,
        )
        return cfg  # the copy keeps the resolver cache Hydra copied from the master


def _record_failure(out_dir: Path, error: BaseException) -> None:
    try:
        text = "".join(traceback.format_exception(error))
        (out_dir / ERROR_FILE).write_text(text, encoding="utf-8")
    except OSError:  # the directory itself is the problem: the sweep's summary still names it
        pass


def failure_summary(returns: Sequence[JobReturn]) -> list[str]:
    """One line per failed job (its overrides and error), after a line counting them; empty
    when every job finished."""
    failed = [r for r in returns if r.status == JobStatus.FAILED]
    if not failed:
        return []
    lines = [f"{len(failed)} of {len(returns)} jobs failed:"]
    for r in failed:
        error = r._return_value
        reason = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        lines.append(f"  {','.join(r.overrides or [])}: {reason}")
    return lines


def run_jobs_together(
    hydra_context: HydraContext,
    config: DictConfig,
    jobs: Sequence[Job],
    singleton_state: dict[Any, Any],
    job_id: str | None = None,
) -> list[JobReturn]:
    """Each job's directory, ``.hydra/`` files and :class:`JobReturn` as Hydra's ``run_job``
    makes them, then the jobs trained together; a job that fails carries its error. A job with
    an invalid value fails before anything of it is written (:func:`hrl_trpo.run.preflight`)."""
    from hrl_trpo.checkpoint import check_resume
    from hrl_trpo.run import preflight, run_group

    setup_globals()
    Singleton.set_state(singleton_state)
    prepared: list[tuple[JobReturn, DictConfig, Path]] = []
    logging_of: list[DictConfig] = []  # each job's logging config, for its "done" line
    refused: dict[int, JobReturn] = {}  # position in jobs -> the failed return of an invalid job
    compose = SweepComposer(hydra_context.config_loader, config)
    for position, (num, overrides) in enumerate(jobs):
        sweep_config = compose(overrides)
        with open_dict(sweep_config):
            sweep_config.hydra.job.id = job_id or f"{sweep_config.hydra.job.name}_{num}"
            sweep_config.hydra.job.num = num
        task = OmegaConf.masked_copy(sweep_config, [k for k in sweep_config if k != "hydra"])
        try:
            preflight(task)
            if task.resume:  # before run_job rewrites the job's .hydra/ files
                hydra = sweep_config.hydra
                check_resume(task, Path(hydra.sweep.dir) / str(hydra.sweep.subdir))
        except ConfigError as e:
            refused[position] = JobReturn(
                overrides=list(overrides), cfg=task, status=JobStatus.FAILED, _return_value=e
            )
            log.error("failed %s: %s", ",".join(overrides), e)
            continue
        seen: dict[str, Any] = {}

        def collect(cfg: DictConfig, seen: dict[str, Any] = seen) -> None:
            seen["cfg"], seen["dir"] = cfg, Path(HydraConfig.get().runtime.output_dir)

        ret = run_job(
            hydra_context=hydra_context,
            task_function=collect,
            config=sweep_config,
            job_dir_key="hydra.sweep.dir",
            job_subdir_key="hydra.sweep.subdir",
            configure_logging=False,
        )
        prepared.append((ret, seen["cfg"], seen["dir"]))
        logging_of.append(sweep_config.hydra)
    if not prepared:
        return [refused[i] for i in range(len(jobs))]
    try:
        cfgs, dirs = [c for _, c, _ in prepared], [d for _, _, d in prepared]
        results = run_group(cfgs, dirs, overrides=[list(r.overrides or []) for r, _, _ in prepared])
    except Exception as e:  # the group's training failed: every job of it did
        results = [e] * len(prepared)
    for (ret, cfg, out_dir), hydra, result in zip(prepared, logging_of, results, strict=True):
        HydraConfig.instance().set_config(OmegaConf.create({"hydra": hydra}))
        configure_log(hydra.job_logging, hydra.verbose)  # console and the job's own .log file
        label = hydra.job.override_dirname or f"{cfg.algo.name} {cfg.env.id} seed={cfg.seed}"
        if isinstance(result, BaseException):
            ret.status, ret.return_value = JobStatus.FAILED, result
            log.error("failed %s: %s", label, result)
            _record_failure(out_dir, result)
            continue
        ret.return_value = result.objective
        log.info(
            "done %s: %d iterations, %d steps, final return %.2f, %.1fs -> %s",
            label,
            result.iterations,
            result.env_steps,
            result.final_return_mean,
            result.wall_time,
            out_dir,
        )
    done = iter(ret for ret, _, _ in prepared)
    return [refused[i] if i in refused else next(done) for i in range(len(jobs))]
