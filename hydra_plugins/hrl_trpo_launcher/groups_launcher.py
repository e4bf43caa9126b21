"""Seed-group launchers: a sweep's jobs that differ only in ``seed`` and ``algo`` are trained
together in one process (``hrl_trpo.app.run.run_group``), the groups handed to joblib's loky
process pool (``hydra/launcher=groups``, the default of ``-m``) or to submitit, one array task
per group (``groups_submitit_local``, ``groups_slurm``). Every job keeps its own directory,
``.hydra/`` files and ``metrics.mcap``.
Their config schemas are this plugin's ``config`` module's (``GroupsLauncherConf``, ...).

Imports of hrl_trpo, joblib and submitit are deferred: Hydra imports every plugin module at
start-up.
"""

import contextlib
import io
import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hydra.core.singleton import Singleton
from hydra.core.utils import JobReturn, JobStatus, configure_log, filter_overrides, setup_globals
from hydra.plugins.launcher import Launcher
from hydra.types import HydraContext, TaskFunction
from hydra_plugins.hydra_submitit_launcher.submitit_launcher import BaseSubmititLauncher
from omegaconf import DictConfig

log = logging.getLogger(__name__)


def _announce(config: DictConfig, groups: Sequence[Sequence[tuple[int, list[str]]]]) -> None:
    jobs = sum(len(g) for g in groups)
    log.info(f"Launching {jobs} jobs as {len(groups)} seed groups : {config.hydra.sweep.dir}")
    for k, group in enumerate(groups):
        for num, overrides in group:
            log.info(f"\t#{num} : {' '.join(filter_overrides(overrides))} (group {k})")


class GroupsLauncher(Launcher):
    """Seed groups as tasks of joblib's loky process pool, one worker per core, as Hydra's joblib
    launcher has them (:func:`hrl_trpo.sweeps.launch.run_groups`); each worker dies with the
    sweep's main process (:func:`hrl_trpo.sweeps.launch.follow_parent`)."""

    def __init__(self, n_jobs: int = -1, group_size: int | None = None) -> None:
        self.n_jobs, self.group_size = n_jobs, group_size
        self.config: DictConfig | None = None
        self.hydra_context: HydraContext | None = None
        self.task_function: TaskFunction | None = None

    def setup(
        self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig
    ) -> None:
        self.config, self.hydra_context, self.task_function = config, hydra_context, task_function

    def launch(
        self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int
    ) -> Sequence[JobReturn]:
        import joblib

        from hrl_trpo.sweeps.launch import (
            check_launcher,
            quiet_tracker_restart,
            run_groups,
            seed_groups,
        )

        assert self.config is not None and self.hydra_context is not None
        check_launcher(self.config.hydra.launcher)
        setup_globals()
        configure_log(self.config.hydra.hydra_logging, self.config.hydra.verbose)
        workers = joblib.cpu_count() if self.n_jobs < 0 else self.n_jobs
        groups = seed_groups(job_overrides, initial_job_idx, workers, self.group_size)
        Path(str(self.config.hydra.sweep.dir)).mkdir(parents=True, exist_ok=True)
        _announce(self.config, groups)
        state = Singleton.get_state()
        quiet_tracker_restart()
        done = run_groups(
            workers, groups, self.hydra_context, self.task_function, self.config, state
        )
        return _in_sweep_order(groups, done)


def _in_sweep_order(
    groups: Sequence[Sequence[tuple[int, list[str]]]], done: Any
) -> list[JobReturn]:
    """The jobs' returns in sweep order, after a summary naming every failed job (Hydra then
    stops at the first of them)."""
    from hrl_trpo.sweeps.launch import failure_summary

    by_num = {
        num: ret
        for g, rets in zip(groups, done, strict=True)
        for (num, _), ret in zip(g, rets, strict=True)
    }
    returns = [by_num[num] for num in sorted(by_num)]
    for line in failure_summary(returns):
        log.error(line)
    return returns


class _GroupsSubmitit(BaseSubmititLauncher):
    """Seed groups as one submitit array task each; the queue parameters are the submitit
    plugin's (``hydra.launcher.partition``, ``timeout_min``, ...)."""

    def __init__(self, group_size: int | None = None, **params: Any) -> None:
        super().__init__(**params)
        self.group_size = group_size

    def __call__(  # type: ignore[override]
        self,
        jobs: list[tuple[int, list[str]]],
        singleton_state: dict[Any, Any],
        first: dict[Any, Any] | None = None,
    ) -> list[JobReturn]:
        import submitit

        from hrl_trpo.sweeps.launch import run_jobs_together

        assert self.hydra_context is not None and self.config is not None
        assert self.task_function is not None
        job_id = str(submitit.JobEnvironment().job_id)
        return run_jobs_together(self.hydra_context, self.task_function, self.config, jobs,
                                 singleton_state, job_id, first=first)  # fmt: skip

    def launch(
        self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int
    ) -> Sequence[JobReturn]:
        import submitit
        from hydra_plugins.hydra_submitit_launcher.config import BaseQueueConf
        from omegaconf import OmegaConf
        from submitit.core.utils import FailedJobError, FailedSubmissionError

        from hrl_trpo.shared import UserError
        from hrl_trpo.sweeps.launch import kept_firsts, seed_groups

        assert self.config is not None
        workers = int(self.params.get("array_parallelism", 1))
        groups = seed_groups(job_overrides, initial_job_idx, workers, self.group_size)
        init = {"folder": self.params["submitit_folder"]}
        if "max_num_timeout" in self.params:
            init[f"{self._EXECUTOR}_max_num_timeout"] = self.params["max_num_timeout"]
        executor = submitit.AutoExecutor(cluster=self._EXECUTOR, **init)
        base = set(OmegaConf.structured(BaseQueueConf).keys())
        executor.update_parameters(
            **{
                k if k in base else f"{self._EXECUTOR}_{k}": v
                for k, v in self.params.items()
                if k not in {"submitit_folder", "max_num_timeout"}
            }
        )
        Path(str(self.config.hydra.sweep.dir)).mkdir(parents=True, exist_ok=True)
        _announce(self.config, groups)
        state = Singleton.get_state()
        firsts = [kept_firsts(self.config, g) for g in groups]  # composed by the checks
        try:
            with contextlib.redirect_stderr(io.StringIO()) as printed:  # submitit prints sbatch's
                tasks = executor.map_array(self, groups, [state] * len(groups), firsts)
        except (FailedJobError, FailedSubmissionError, OSError) as e:
            raise UserError(self._refused(e, printed.getvalue())) from None
        return _in_sweep_order(
            groups, [self._returns(t, g) for t, g in zip(tasks, groups, strict=True)]
        )

    def _refused(self, error: BaseException, printed: str) -> str:
        """The line of a submission the queue refused (no controller, a bad partition): its
        first line, and how to submit the sweep again once that is put right."""
        assert self.config is not None
        text = str(error).strip() or printed.strip() or type(error).__name__
        where = "Slurm" if self._EXECUTOR == "slurm" else "submitit"
        return (
            f"{where} refused the submission ({text.splitlines()[0]}): nothing ran; once that "
            f"is put right, the same command with {_resume_in(self.config)} submits the sweep"
        )

    def checkpoint(
        self,
        jobs: list[tuple[int, list[str]]],
        singleton_state: Any,
        first: dict[Any, Any] | None = None,
    ) -> Any:
        """What a requeued task runs (Slurm's requeue on preemption, or on a timeout within
        ``max_num_timeout``), given its call's arguments: its jobs with ``resume=true``, so each
        goes on from its last checkpoint (``resume`` is not part of a job's directory name), and
        composed anew (``first`` holds the families without ``resume=true``)."""
        import submitit

        again = [
            (num, [o for o in overrides if not o.startswith("resume=")] + ["resume=true"])
            for num, overrides in jobs
        ]
        return submitit.helpers.DelayedSubmission(self, again, singleton_state)

    def _returns(self, task: Any, group: Sequence[tuple[int, list[str]]]) -> list[JobReturn]:
        """A task's job returns. A task that ended without any (cancelled, killed) or was
        stopped by Slurm's signal without a requeue (out of time) fails each of its jobs with
        one line naming the task and how to go on."""
        from submitit.core.utils import UncompletedJobError

        from hrl_trpo.shared import RunFault

        try:
            returns = task.results()[0]
        except UncompletedJobError:
            returns = [JobReturn(overrides=list(o), status=JobStatus.FAILED) for _, o in group]
        for ret in returns:
            error = ret._return_value
            if ret.status == JobStatus.FAILED and not isinstance(error, Exception):
                error = UncompletedJobError(f"ended without a result: {task.state}")
            if isinstance(error, UncompletedJobError):
                where = "Slurm" if self._EXECUTOR == "slurm" else "submitit"
                reason = (str(error).strip().splitlines() or ["no result"])[0].rstrip(".")
                ret._return_value = RunFault(
                    f"{where} job {task.job_id} stopped ({reason}): every finished iteration "
                    f"is kept; the same command with {_resume_in(self.config)} goes on from "
                    "the last checkpoint"
                )
        return returns


def _resume_in(config: Any) -> str:
    """``hydra.sweep.dir=<the sweep's> resume=true``: the default directory is named by the
    time, so the same command without it would start another sweep."""
    return f"hydra.sweep.dir={config.hydra.sweep.dir} resume=true"


class GroupsLocalLauncher(_GroupsSubmitit):
    _EXECUTOR = "local"


class GroupsSlurmLauncher(_GroupsSubmitit):
    _EXECUTOR = "slurm"

    def launch(
        self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int
    ) -> Sequence[JobReturn]:
        from ._slurm_queue import watch_queue

        watch_queue()  # a cluster without accounting: job states from squeue, not sacct
        return super().launch(job_overrides, initial_job_idx)
