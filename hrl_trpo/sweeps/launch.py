"""What the seed-group launchers (``hydra/launcher=groups``, ``groups_slurm``, ...) run: a sweep's
jobs split into groups of jobs that differ only in ``seed`` and ``algo``, and a group trained in
one process (:func:`hrl_trpo.app.run.run_group`). The launcher classes themselves are in
``hydra_plugins/hrl_trpo_launcher``; they hand the groups to joblib or submitit.

A worker process stops within a second of its sweep's main process dying (:func:`follow_parent`):
killed with it, as by ``kill -9``, so the sweep resumes with ``resume=true`` and no worker goes
on writing in its directories meanwhile. A killed resource tracker of the pool is one warning
line (:func:`quiet_tracker_restart`).
"""

from __future__ import annotations

import copy
import dataclasses
import gc
import itertools
import logging
import math
import os
import shlex
import signal
import sys
import threading
import time
import traceback
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hydra.core.config_loader import ConfigLoader
from hydra.core.hydra_config import HydraConfig
from hydra.core.singleton import Singleton
from hydra.core.utils import JobReturn, JobStatus, configure_log, setup_globals
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, open_dict, read_write

from hrl_trpo.app.hydra_adapter import apply_overrides, overrides_dirname, start_job
from hrl_trpo.config import ConfigError
from hrl_trpo.logs import ERROR_FILE
from hrl_trpo.logs.files import write_atomic
from hrl_trpo.shared import UserError, plural

if TYPE_CHECKING:
    from hrl_trpo.app.run import Checked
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


def check_launcher(launcher: Any) -> None:
    """The seed-group launcher's settings (``hydra.launcher``): ``group_size``
    (:func:`check_group_size`) and, for joblib's, ``n_jobs`` -1 (one worker per core) or at
    least 1."""
    check_group_size(launcher.get("group_size"))
    n_jobs = launcher.get("n_jobs")
    if n_jobs is not None and (not isinstance(n_jobs, int) or n_jobs == 0 or n_jobs < -1):
        raise ConfigError(
            f"hydra.launcher.n_jobs={n_jobs} is invalid: must be >= 1, or -1 for one worker "
            "per core"
        )


PARENT_POLL_S = 0.2
"""How often a sweep's worker looks whether its main process is alive (:func:`follow_parent`)."""

_followed: list[int] = []  # the parent this process follows, once it does


def follow_parent(parent: int) -> None:
    """Kill this process (SIGKILL) as soon as its parent ``parent`` is gone (the sweep's main
    process killed, even by ``kill -9``, which leaves it no way to stop its workers): a thread
    looks every :data:`PARENT_POLL_S` seconds whether this process was handed to another parent.
    Its runs are then left as killed runs are, which ``resume=true`` continues; left running,
    they would write beside the resumed sweep. Started once a process; nothing in ``parent``
    itself (joblib runs one worker's tasks there)."""
    if _followed or os.getpid() == parent:
        return
    _followed.append(parent)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(PARENT_POLL_S)
        os.kill(os.getpid(), signal.SIGKILL)

    threading.Thread(target=watch, name="follow-parent", daemon=True).start()
    if os.getppid() != parent:  # gone before the thread started
        os.kill(os.getpid(), signal.SIGKILL)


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


Firsts = dict[tuple[str, ...], tuple[DictConfig, str]]
"""Families' first configs as composed, each with its ``seed=...`` override, by family."""

_kept: list[tuple[DictConfig, Firsts]] = []  # the last master checked, with its families


def keep_first(master: DictConfig, overrides: Sequence[str], sweep_config: DictConfig) -> None:
    """A job's config as the launching process composed it from ``master`` for its checks
    (:func:`hrl_trpo.app.cli.check_grid`), kept as its family's first (if it has one plain
    ``seed=``) for :func:`kept_firsts`; the caller leaves it unchanged."""
    seeds, family = _seed_and_family(overrides)
    if len(seeds) != 1:
        return
    if not _kept or _kept[0][0] is not master:  # a new sweep's checks: the last one's are done
        _kept[:] = [(master, {})]
    _kept[0][1].setdefault(family, (sweep_config, seeds[0]))


def kept_firsts(master: DictConfig, jobs: Sequence[Job]) -> Firsts:
    """The kept first configs of the families of ``jobs``, if composed from ``master`` (this
    very object): handed to the worker that starts them (:class:`SweepComposer`), so no worker
    composes again what the launching process composed, Hydra's slowest step of a job's start."""
    if not _kept or _kept[0][0] is not master:
        return {}
    families = {_seed_and_family(overrides)[1] for _, overrides in jobs}
    return {family: first for family, first in _kept[0][1].items() if family in families}


class SweepComposer:
    """Each job's config as Hydra's ``load_sweep_config`` composes it (the most a job's start
    costs), but composed once per family of jobs that differ only in ``seed``: another seed's
    config is the family's first with its ``seed=...`` applied the way Hydra applies an
    override, and its ``hydra.overrides.task`` and ``hydra.job.override_dirname`` made as Hydra
    makes them (tests/test_launch.py compares every key). A job without exactly one plain
    ``seed=`` override is composed in full. ``first`` holds families composed already
    (:func:`kept_firsts`), which are only copied."""

    def __init__(
        self, loader: ConfigLoader, master: DictConfig, first: Firsts | None = None
    ) -> None:
        self.loader, self.master = loader, master
        self._first: Firsts = dict(first or {})
        self._scratch: dict[tuple[str, ...], DictConfig] = {}
        self._tasks: dict[tuple[str, ...], DictConfig] = {}  # each family's first task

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

    def task(self, sweep_config: DictConfig, overrides: Sequence[str]) -> DictConfig:
        """:func:`task_config` of ``sweep_config``, this composer's config of ``overrides``: a
        family's other seeds copy its first seed's task and apply their ``seed=...``, rather than
        copying the whole sweep config (its hydra node is most of it) to drop the hydra node."""
        seeds, family = _seed_and_family(overrides)
        first = self._tasks.get(family) if len(seeds) == 1 else None
        if first is None:
            task = task_config(sweep_config)
            if len(seeds) == 1:  # a copy: the caller's task is its own
                self._tasks[family] = copy.deepcopy(task)
            return task
        task = copy.deepcopy(first)
        apply_overrides(task, seeds)
        return task

    def check(self, overrides: Sequence[str]) -> None:
        """Raises what composing the job raises (a bad value, an unknown key), without making
        its config: a family's other seeds are applied to one scratch copy of its first."""
        seeds, family = _seed_and_family(overrides)
        if len(seeds) != 1 or family not in self._first:
            self(overrides)
            return
        if family not in self._scratch:
            self._scratch[family] = copy.deepcopy(self._first[family][0])
        apply_overrides(self._scratch[family], seeds)

    def _with_seed(self, first: DictConfig, first_seed: str, seed: str) -> DictConfig:
        cfg = copy.deepcopy(first)
        apply_overrides(cfg, [seed])
        task = [seed if line == first_seed else line for line in cfg.hydra.overrides.task]
        cfg.hydra.overrides.task = task
        dirname = cfg.hydra.job.config.override_dirname
        cfg.hydra.job.override_dirname = overrides_dirname(task, dirname)
        return cfg  # the copy keeps the resolver cache Hydra copied from the master


def _record_failure(out_dir: Path, error: BaseException) -> None:
    """The job's traceback in its ``error.txt``, whole or not at all (a full disk)."""
    try:
        text = "".join(traceback.format_exception(error))
        write_atomic(out_dir / ERROR_FILE, text.encode("utf-8"))
    except (OSError, UserError):  # the directory is the problem: the sweep's summary names it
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


def closing_line(returns: Sequence[JobReturn], seconds: float, sweep_dir: str | Path) -> str:
    """The line a grid sweep ends on: how many jobs finished, in how long, where, and the
    command to run next (the report, or, with failures, the status that says how to resume)."""
    failed = sum(r.status == JobStatus.FAILED for r in returns)
    where = shlex.quote(str(sweep_dir))
    if not failed:
        return (
            f"sweep: {len(returns)} jobs finished in {seconds:.0f}s -> {sweep_dir}; "
            f"report them: hrl-trpo-report {where}"
        )
    return (
        f"sweep: {len(returns) - failed} of {len(returns)} jobs finished in {seconds:.0f}s, "
        f"{failed} failed -> {sweep_dir}; what to resume: hrl-trpo-status {where}"
    )


def task_config(sweep_config: DictConfig) -> DictConfig:
    """A job's config without its hydra node, as Hydra's ``run_job`` makes it: a copy with the
    schema's root type and struct flag (which a masked copy would lose)."""
    task = copy.deepcopy(sweep_config)
    with read_write(task), open_dict(task):
        del task["hydra"]
    return task


def skipped_line(label: str, summary: RunSummary, out_dir: Path | str) -> str:
    """What a job or run that ``resume=true`` found finished says in place of its ``done``
    line: that it was not re-run (a ``done`` line would read as if it had trained again), and
    what its log holds."""
    iterations = plural(summary.iterations, "iteration")
    return (
        f"skipped {label}: finished already, not re-run ({iterations}, "
        f"{summary.env_steps} steps, final return {summary.final_return_mean:.2f} on record) "
        f"-> {out_dir}"
    )


def reuse_job_dir(sweep_config: DictConfig) -> None:
    """A resumed job whose directory is not there takes the one directory of the sweep that
    ran its overrides under another job number (a sweep extended with more seeds numbers its
    jobs anew), so a finished job is kept rather than run again."""
    hydra = sweep_config.hydra
    sweep_dir, subdir = Path(hydra.sweep.dir), str(hydra.sweep.subdir)
    name = hydra.job.override_dirname
    if not name or (sweep_dir / subdir).exists() or not subdir.endswith(f"_{name}"):
        return
    same = [d for d in sweep_dir.iterdir() if d.is_dir() and _job_overrides(d.name) == name]
    if len(same) == 1:
        with open_dict(sweep_config):
            hydra.sweep.subdir = same[0].name


def _job_overrides(dirname: str) -> str | None:
    """The overrides part of a job directory's name ``<num>_<overrides>``, else None."""
    num, sep, overrides = dirname.partition("_")
    return overrides if sep and num.isdigit() else None


def run_jobs_together(
    hydra_context: HydraContext,
    task_function: TaskFunction,
    config: DictConfig,
    jobs: Sequence[Job],
    singleton_state: dict[Any, Any],
    job_id: str | None = None,
    label: str | None = None,
    first: Firsts | None = None,
) -> list[JobReturn]:
    """Each job's directory, ``.hydra/`` files and :class:`JobReturn` as Hydra's ``run_job``
    makes them (:func:`hrl_trpo.app.hydra_adapter.start_job`), then the jobs trained together
    and each job's ``on_job_end`` callbacks; a job that fails carries its error. A job with an
    invalid value, or a directory ``resume=true`` may not continue, fails before anything of it
    is written (:func:`hrl_trpo.app.run.preflight`, once a job: the group trusts its checks).
    ``label`` names the group in its progress lines; ``first``, its families' configs as the
    launching process composed them (:func:`kept_firsts`)."""
    from hrl_trpo.app.run import run_group

    setup_globals()
    Singleton.set_state(singleton_state)
    configure_log(config.hydra.hydra_logging, config.hydra.verbose)  # the group's progress lines
    logging.raiseExceptions = False  # a job's .log on a full disk: no traceback per line
    prepared, refused = _prepare_jobs(hydra_context, task_function, config, jobs, job_id, first)
    if prepared:
        rets = [job.ret for job in prepared]
        dirs = [job.out_dir for job in prepared]
        try:
            results = run_group([r.cfg for r in rets], dirs, overrides=[r.overrides for r in rets],
                                checked=[job.checked for job in prepared], label=label)  # fmt: skip
        except Exception as e:  # the group's training failed: every job of it did
            results = [e] * len(prepared)
        for job, result in zip(prepared, results, strict=True):
            _end_job(hydra_context, job, result)
    done = iter(job.ret for job in prepared)
    return [refused[i] if i in refused else next(done) for i in range(len(jobs))]


@dataclasses.dataclass
class _Prepared:
    """A job started as Hydra's ``run_job`` starts one: its return, its sweep config, its
    preflight checks (with what ``resume=true`` found in its directory) and its directory."""

    ret: JobReturn
    sweep_config: DictConfig
    checked: Checked
    out_dir: Path


def _prepare_jobs(
    hydra_context: HydraContext,
    task_function: TaskFunction,
    config: DictConfig,
    jobs: Sequence[Job],
    job_id: str | None,
    first: Firsts | None = None,
) -> tuple[list[_Prepared], dict[int, JobReturn]]:
    """Each job composed, checked (:func:`hrl_trpo.app.run.preflight`) and started, in order;
    a job refused by its checks is a failed return by its position, nothing of it written."""
    from hrl_trpo.app.run import preflight

    prepared: list[_Prepared] = []
    refused: dict[int, JobReturn] = {}
    compose = SweepComposer(hydra_context.config_loader, config, first)
    for position, (num, overrides) in enumerate(jobs):
        sweep_config = compose(overrides)
        with open_dict(sweep_config):
            sweep_config.hydra.job.id = job_id or f"{sweep_config.hydra.job.name}_{num}"
            sweep_config.hydra.job.num = num
        task = compose.task(sweep_config, overrides)
        if task.resume:
            reuse_job_dir(sweep_config)
        hydra = sweep_config.hydra  # its directory: read for resume=true only, as start_job does
        job_dir = Path(hydra.sweep.dir) / str(hydra.sweep.subdir) if task.resume else None
        try:  # before start_job rewrites the job's .hydra/ files
            checked = preflight(task, job_dir)
        except UserError as e:
            refused[position] = JobReturn(
                overrides=list(overrides), cfg=task, status=JobStatus.FAILED, _return_value=e
            )
            log.error("failed %s: %s", ",".join(overrides), e)
            continue
        ret = start_job(hydra_context, task_function, sweep_config, task)
        out_dir = Path(ret.hydra_cfg.hydra.runtime.output_dir)  # type: ignore[union-attr]
        prepared.append(_Prepared(ret, sweep_config, checked, out_dir))
    return prepared, refused


def _end_job(
    hydra_context: HydraContext, job: _Prepared, result: RunSummary | BaseException
) -> None:
    """A trained job's return, its line in its own log (failed, skipped as finished, or done)
    and its ``on_job_end`` callbacks, as Hydra's ``run_job`` ends one."""
    ret, hydra, cfg = job.ret, job.sweep_config.hydra, job.ret.cfg
    HydraConfig.instance().cfg = ret.hydra_cfg  # type: ignore[assignment]  # as run_job did
    assert cfg is not None
    configure_log(hydra.job_logging, hydra.verbose)  # console and the job's own .log file
    label = hydra.job.override_dirname or f"{cfg.algo.name} {cfg.env.id} seed={cfg.seed}"
    if isinstance(result, BaseException):
        ret.status, ret.return_value = JobStatus.FAILED, result
        log.error("failed %s: %s", label, result)
        _record_failure(job.out_dir, result)
    elif job.checked.finished:  # run_group read its summary from its log: say so, not "done"
        ret.return_value = result.objective
        log.info("%s", skipped_line(label, result, job.out_dir))
    else:
        ret.return_value = result.objective
        log.info(
            "done %s: %s, %d steps, final return %.2f, %.1fs -> %s",
            label,
            plural(result.iterations, "iteration"),
            result.env_steps,
            result.final_return_mean,
            result.wall_time,
            job.out_dir,
        )
    hydra_context.callbacks.on_job_end(config=job.sweep_config, job_return=ret)


def run_in_worker(parent: int, *args: Any, **kwargs: Any) -> list[JobReturn]:
    """:func:`run_jobs_together` in a worker process of the sweep's main process ``parent``,
    which it does not outlive (:func:`worker_start`), or in ``parent`` itself (one worker)."""
    worker_start(parent)
    returns = run_jobs_together(*args, **kwargs)
    return returns if os.getpid() == parent else [_for_main(ret) for ret in returns]


def worker_start(parent: int) -> None:
    """What a worker process of the sweep's main process ``parent`` runs as it starts (the
    pool's initializer) and before each group: it dies with ``parent`` (:func:`follow_parent`)
    and imports what a group trains with (:func:`load_training`). Nothing in ``parent``."""
    if os.getpid() == parent:
        return
    follow_parent(parent)
    quiet_tracker_restart()
    load_training()


def load_training() -> None:
    """Import what a group trains with (gymnasium, numba, the learners; torch on its first use,
    :mod:`hrl_trpo.lazy`, likewise) with the cyclic garbage collector paused, then move every
    object alive into its permanent generation (:func:`gc.freeze`): an import as large as
    torch's sets off several full collections, each walking every object loaded so far, and the
    training's full collections, and the one loky makes after a task, would walk those hundreds
    of thousands of module objects again. What a process imports lives as long as it does, so
    nothing collectable is kept. Once a process: a sweep's worker, or a single run's
    (:class:`hrl_trpo.app.callbacks.RunGuard`)."""
    if "hrl_trpo.app.run" in sys.modules:
        return
    gc.disable()
    try:
        import hrl_trpo.app.run  # noqa: F401
    finally:
        gc.freeze()
        gc.enable()


def _for_main(ret: JobReturn) -> JobReturn:
    """A job's return as the sweep's main process reads it (status, value, overrides: Hydra's
    sweeper, the search and the closing line read nothing else), without its task and hydra
    configs, which the worker would pickle and the main process unpickle for nothing."""
    return dataclasses.replace(ret, cfg=None, hydra_cfg=None)


WORKER_TIMEOUT_S = 300
"""How long a worker of the pool waits idle for another group before it exits (joblib's)."""

_pool: list[tuple[int, Any]] = []  # the pool this process started, and its size


def worker_env(workers: int) -> dict[str, str]:
    """The environment joblib's loky backend gives ``workers`` workers: each BLAS, OpenMP and
    numba thread count ``cpu_count() // workers`` unless this process sets it (one worker per
    core: one thread each), as Hydra's joblib launcher's workers have it."""
    from joblib._parallel_backends import LokyBackend

    return LokyBackend()._prepare_worker_env(n_jobs=workers)


def worker_pool(workers: int) -> Any:
    """The sweep's pool of ``workers`` loky worker processes (joblib's process pool), each of
    which runs :func:`worker_start` as it starts: the one :func:`start_worker_pool` started if
    it has as many workers, else a new one."""
    from joblib.externals.loky import get_reusable_executor

    if _pool and _pool[0][0] != workers:
        stop_worker_pool()
    pool = get_reusable_executor(
        max_workers=workers,
        timeout=WORKER_TIMEOUT_S,
        initializer=worker_start,
        initargs=(os.getpid(),),
        env=worker_env(workers),
        reuse="auto",  # the same settings: the same pool
    )
    _pool[:] = [(workers, pool)]
    return pool


def start_worker_pool(workers: int) -> None:
    """Start the pool's ``workers`` workers now, before the sweep is composed and checked: each
    imports what a group trains with (torch, gymnasium: most of its start) while this process
    composes, rather than after it has launched. :func:`stop_worker_pool` ends them if no
    launch uses them (a refused sweep, another launcher)."""
    from hrl_trpo.app.errors import quiet_worker_cleanup

    quiet_worker_cleanup()  # before the pool starts its resource tracker
    worker_pool(workers).submit(os.getpid)  # a first task starts every worker


def stop_worker_pool() -> None:
    """Kill the pool's workers (a sweep's main process, once every group's results are back, or
    when no launch used them): idle, they would otherwise be sent their stop and joined as
    this process exits, or, still importing, keep it waiting."""
    if _pool:
        _pool.pop()[1].shutdown(wait=False, kill_workers=True)


def run_groups(
    workers: int,
    groups: Sequence[Sequence[Job]],
    hydra_context: HydraContext,
    task_function: TaskFunction,
    config: DictConfig,
    singleton_state: dict[Any, Any],
) -> list[list[JobReturn]]:
    """Each group's :func:`run_jobs_together` through :func:`run_in_worker`, on a pool of
    ``min(workers, len(groups))`` worker processes (:func:`worker_pool`), or in this process
    when that is one, as joblib runs a single worker's tasks; the groups' returns in group
    order. A group that raises, or an interrupt, kills the pool's workers, as joblib's
    ``Parallel`` aborts, and is raised."""
    main, n = os.getpid(), min(workers, len(groups))
    calls = [(main, hydra_context, task_function, config, g, singleton_state) for g in groups]
    if n == 1:
        stop_worker_pool()
        return [
            run_in_worker(*c, label=f"group {k}", first=kept_firsts(config, c[4]))
            for k, c in enumerate(calls)
        ]
    pool = worker_pool(n)
    futures = [
        pool.submit(run_in_worker, *c, label=f"group {k}", first=kept_firsts(config, c[4]))
        for k, c in enumerate(calls)
    ]
    try:
        return [future.result() for future in futures]
    except BaseException:
        stop_worker_pool()
        raise


def quiet_tracker_restart() -> None:
    """A killed resource tracker as one warning line, not a traceback per resource.

    joblib's process pool (loky) keeps a process of its own, the resource tracker, that
    removes the semaphores and memory-mapped folders the sweep's processes share should they
    die. Killed, it is started again at the next message, and the new one, told to forget the
    resources only the killed one had heard of, prints a ``KeyError`` traceback for each. Here
    those messages are not sent (this process removes those resources itself, as it always
    does), and the restart is one line. Once a process; nothing if loky's tracker is not
    what this expects."""
    from joblib.externals.loky.backend import resource_tracker

    tracker = getattr(resource_tracker, "_resource_tracker", None)
    send = getattr(tracker, "_send", None)
    teardown = getattr(tracker, "_teardown_dead_process", None)
    if send is None or teardown is None or getattr(tracker, "_quiet_restart", False):
        return
    lock = threading.Lock()
    known: set[tuple[str, str]] = set()  # registered with the tracker running now
    lost: set[tuple[str, str]] = set()  # registered with a tracker that was killed

    def quiet_send(cmd: str, name: str, rtype: str) -> None:
        with lock:
            if cmd == "REGISTER":
                known.add((name, rtype))
                lost.discard((name, rtype))
            elif (name, rtype) in lost:
                return  # the new tracker never heard of it
            elif cmd == "UNREGISTER":
                known.discard((name, rtype))
        send(cmd, name, rtype)

    def quiet_teardown() -> None:
        pid = tracker._pid  # type: ignore[union-attr]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # loky's own "relaunching" warning: said below
            teardown()
        with lock:
            lost.update(known)
            known.clear()
        log.warning(
            "the sweep's resource tracker (joblib's, process %s) died and was started again; "
            "the sweep goes on",
            pid,
        )

    tracker._send = quiet_send  # type: ignore[union-attr]
    tracker._teardown_dead_process = quiet_teardown  # type: ignore[union-attr]
    tracker._quiet_restart = True  # type: ignore[union-attr]
