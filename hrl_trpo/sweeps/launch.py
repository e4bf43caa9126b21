"""What the seed-group launchers (``hydra/launcher=groups``, ``groups_slurm``, ...) run: a sweep's
jobs split into groups of jobs that differ only in ``seed`` and ``algo``, and a group trained in
one process (:func:`hrl_trpo.app.run.run_group`). The launcher classes themselves are in
``hydra_plugins/hrl_trpo_launcher``; they hand the groups to joblib or submitit.
"""

from __future__ import annotations

import copy
import itertools
import logging
import math
import os
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hydra.core.config_loader import ConfigLoader
from hydra.core.hydra_config import HydraConfig
from hydra.core.singleton import Singleton
from hydra.core.utils import (
    JobReturn,
    JobRuntime,
    JobStatus,
    configure_log,
    env_override,
    setup_globals,
)
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, OmegaConf, open_dict, read_write

from hrl_trpo.config import ConfigError
from hrl_trpo.logs import ERROR_FILE

if TYPE_CHECKING:
    from hrl_trpo.logs.recorder import RunSummary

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
    these step one vector env (:func:`hrl_trpo.app.run.run_group`)."""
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


def _seed_and_family(overrides: Sequence[str]) -> tuple[list[str], tuple[str, ...]]:
    """A job's plain ``seed=...`` overrides and the rest (its family)."""
    return [o for o in overrides if o.split("=", 1)[0] == "seed"], _without_seed(overrides)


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
        self._scratch: dict[tuple[str, ...], DictConfig] = {}

    def __call__(self, overrides: Sequence[str]) -> DictConfig:
        overrides = list(overrides)
        seeds, family = _seed_and_family(overrides)
        if len(seeds) != 1 or family not in self._first:
            cfg = self.loader.load_sweep_config(self.master, overrides)
            if len(seeds) == 1:  # a copy: the caller may set flags on cfg (start_job does)
                self._first[family] = (copy.deepcopy(cfg), seeds[0])
            return cfg
        first, first_seed = self._first[family]
        return self._with_seed(first, first_seed, seeds[0])

    def check(self, overrides: Sequence[str]) -> None:
        """Raises what composing the job raises (a bad value, an unknown key), without making
        its config: a family's other seeds are applied to one scratch copy of its first."""
        seeds, family = _seed_and_family(overrides)
        if len(seeds) != 1 or family not in self._first:
            self(overrides)
            return
        from hydra._internal.config_loader_impl import ConfigLoaderImpl
        from hydra.core.override_parser.overrides_parser import OverridesParser

        if family not in self._scratch:
            self._scratch[family] = copy.deepcopy(self._first[family][0])
        seed = OverridesParser.create().parse_overrides(seeds)
        ConfigLoaderImpl._apply_overrides_to_config(seed, self._scratch[family])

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


def task_config(sweep_config: DictConfig) -> DictConfig:
    """A job's config without its hydra node, as ``run_job`` makes it: a copy with the schema's
    root type and struct flag (which a masked copy would lose)."""
    task = copy.deepcopy(sweep_config)
    with read_write(task), open_dict(task):
        del task["hydra"]
    return task


def start_job(
    hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig, task: DictConfig
) -> JobReturn:
    """What Hydra's ``run_job`` does for a sweep's job before its task function returns: the
    job's directory, its ``.hydra/`` files, its :class:`JobReturn` (completed; its value is set
    when the group has trained) and the ``on_job_start`` callbacks; ``task`` is ``config`` without
    its hydra node. The job's hydra node is copied once, where ``run_job`` makes four copies of the
    config or its hydra node (~20 ms a job). tests/test_launch.py compares every file and field
    with ``run_job``'s."""
    holder = HydraConfig.instance()
    before, before_dir = holder.cfg, os.getcwd()
    OmegaConf.set_readonly(config.hydra, True)
    holder.cfg = config  # type: ignore[assignment]  # ${hydra:...} in the job's directory resolve
    try:
        out_dir = str(OmegaConf.select(config, "hydra.sweep.dir"))
        out_dir = os.path.abspath(
            os.path.join(out_dir, str(OmegaConf.select(config, "hydra.sweep.subdir")))
        )
        with read_write(config.hydra.runtime), open_dict(config.hydra.runtime):
            config.hydra.runtime.output_dir = out_dir
        holder.set_config(config)
        hydra_cfg = holder.cfg
        assert isinstance(hydra_cfg, DictConfig)
        overrides = OmegaConf.to_container(config.hydra.overrides.task)
        assert isinstance(overrides, list)
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        chdir = bool(config.hydra.job.chdir)  # None is False under version_base 1.3
        working_dir = out_dir if chdir else before_dir
        ret = JobReturn(overrides=overrides, cfg=task, hydra_cfg=hydra_cfg, working_dir=working_dir)
        if config.hydra.output_subdir is not None:
            files = Path(out_dir) / str(config.hydra.output_subdir)
            files.mkdir(parents=True, exist_ok=True)
            for name, cfg in (
                ("config.yaml", task),
                ("hydra.yaml", hydra_cfg),
                ("overrides.yaml", config.hydra.overrides.task),
            ):
                (files / name).write_text(OmegaConf.to_yaml(cfg), encoding="utf-8")
        os.chdir(working_dir)  # where run_job calls the callbacks
        try:
            with env_override(hydra_cfg.hydra.job.env_set):
                hydra_context.callbacks.on_job_start(config=config, task_function=task_function)
        finally:
            os.chdir(before_dir)
        ret.status, ret.task_name = JobStatus.COMPLETED, JobRuntime.instance().get("name")
        return ret
    finally:
        holder.cfg = before


def skipped_line(label: str, summary: RunSummary, out_dir: Path | str) -> str:
    """What a job or run that ``resume=true`` found finished says in place of its ``done``
    line: that it was not re-run (a ``done`` line would read as if it had trained again), and
    what its log holds."""
    return (
        f"skipped {label}: finished already, not re-run ({summary.iterations} iterations, "
        f"{summary.env_steps} steps, final return {summary.final_return_mean:.2f} on record) "
        f"-> {out_dir}"
    )


def run_jobs_together(
    hydra_context: HydraContext,
    task_function: TaskFunction,
    config: DictConfig,
    jobs: Sequence[Job],
    singleton_state: dict[Any, Any],
    job_id: str | None = None,
) -> list[JobReturn]:
    """Each job's directory, ``.hydra/`` files and :class:`JobReturn` as Hydra's ``run_job``
    makes them (:func:`start_job`), then the jobs trained together and each job's
    ``on_job_end`` callbacks; a job that fails carries its error. A job with an invalid value
    fails before anything of it is written (:func:`hrl_trpo.app.run.preflight`)."""
    from hrl_trpo.app.run import preflight, run_group
    from hrl_trpo.logs.checkpoint import check_resume

    setup_globals()
    Singleton.set_state(singleton_state)
    # each job's return and sweep config, and whether resume=true found it finished already
    prepared: list[tuple[JobReturn, DictConfig, bool]] = []
    refused: dict[int, JobReturn] = {}  # position in jobs -> the failed return of an invalid job
    compose = SweepComposer(hydra_context.config_loader, config)
    for position, (num, overrides) in enumerate(jobs):
        sweep_config = compose(overrides)
        with open_dict(sweep_config):
            sweep_config.hydra.job.id = job_id or f"{sweep_config.hydra.job.name}_{num}"
            sweep_config.hydra.job.num = num
        task = task_config(sweep_config)
        finished = False
        try:
            preflight(task)
            if task.resume:  # before start_job rewrites the job's .hydra/ files
                hydra = sweep_config.hydra
                state = check_resume(task, Path(hydra.sweep.dir) / str(hydra.sweep.subdir))
                finished = state is not None and state.kind == "finished"
        except ConfigError as e:
            refused[position] = JobReturn(
                overrides=list(overrides), cfg=task, status=JobStatus.FAILED, _return_value=e
            )
            log.error("failed %s: %s", ",".join(overrides), e)
            continue
        ret = start_job(hydra_context, task_function, sweep_config, task)
        prepared.append((ret, sweep_config, finished))
    if not prepared:
        return [refused[i] for i in range(len(jobs))]
    rets = [ret for ret, _, _ in prepared]
    dirs = [Path(ret.hydra_cfg.hydra.runtime.output_dir) for ret in rets]  # type: ignore[union-attr]
    try:
        results = run_group([r.cfg for r in rets], dirs, overrides=[r.overrides for r in rets])
    except Exception as e:  # the group's training failed: every job of it did
        results = [e] * len(prepared)
    for (ret, sweep_config, finished), out_dir, result in zip(prepared, dirs, results, strict=True):
        HydraConfig.instance().cfg = ret.hydra_cfg  # type: ignore[assignment]  # as run_job did
        hydra, cfg = sweep_config.hydra, ret.cfg
        assert cfg is not None
        configure_log(hydra.job_logging, hydra.verbose)  # console and the job's own .log file
        label = hydra.job.override_dirname or f"{cfg.algo.name} {cfg.env.id} seed={cfg.seed}"
        if isinstance(result, BaseException):
            ret.status, ret.return_value = JobStatus.FAILED, result
            log.error("failed %s: %s", label, result)
            _record_failure(out_dir, result)
        elif finished:  # run_group read its summary from its log: say so, not "done"
            ret.return_value = result.objective
            log.info("%s", skipped_line(label, result, out_dir))
        else:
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
        hydra_context.callbacks.on_job_end(config=sweep_config, job_return=ret)
    done = iter(rets)
    return [refused[i] if i in refused else next(done) for i in range(len(jobs))]
