"""Every use of Hydra's private API, in one module: the names of ``hydra._internal`` the app,
the sweeps and the plugins build on, the patches of Hydra's ``Hydra`` class, and
:func:`start_job`, the first half of Hydra's ``run_job``.

Private names change without notice between Hydra releases, so this module is written for one
release (:data:`HYDRA_VERSION`), and tests/test_hydra_adapter.py fails on any other, naming
each private name and signature used here: a Hydra upgrade is checked against this file alone.
"""

from __future__ import annotations

import argparse
import functools
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from hydra._internal.callbacks import Callbacks
from hydra._internal.config_loader_impl import ConfigLoaderImpl, get_overrides_dirname
from hydra._internal.core_plugins import basic_sweeper
from hydra._internal.hydra import Hydra
from hydra._internal.utils import get_args_parser
from hydra.core.config_loader import ConfigLoader
from hydra.core.hydra_config import HydraConfig
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.utils import JobReturn, JobRuntime, JobStatus, env_override
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, OmegaConf, open_dict, read_write

from hrl_trpo.logs.files import refuse_symlink

__all__ = [
    "HYDRA_VERSION",
    "Callbacks",
    "apply_overrides",
    "check_composed_runs",
    "check_composed_sweeps",
    "compose_mode_only_if",
    "expand_sweep",
    "flag_actions",
    "overrides_dirname",
    "start_job",
    "sweep_jobs",
]

HYDRA_VERSION = "1.3.8"
"""The hydra-core release whose private names and ``run_job`` this module was written for."""


def __getattr__(name: str) -> Any:
    """``BasicSweeper`` and ``BasicSweeperConf``, Hydra's basic sweeper and its schema, looked up
    when asked for: Hydra's plugin scan executes its plugin modules again, making new classes,
    and a sweeper must extend the class Hydra's module holds then."""
    if name in ("BasicSweeper", "BasicSweeperConf"):
        return getattr(basic_sweeper, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def flag_actions() -> dict[str, argparse.Action]:
    """Hydra's command-line flags (``-m``, ``--cfg``, ``-cd``, ...), each with its argparse
    action (what value it takes), from Hydra's own parser."""
    return {s: a for a in get_args_parser()._actions for s in a.option_strings}


@functools.cache
def _parser() -> OverridesParser:
    """Hydra's override parser without a config loader, made once a process: making one
    registers its grammar's functions anew (a few ms), and a seed group parses a job's
    ``seed=...`` thrice (:func:`apply_overrides` twice, :func:`overrides_dirname`)."""
    return OverridesParser.create()


def expand_sweep(arguments: Sequence[str]) -> list[list[str]]:
    """Every job's overrides, in job-number order, as Hydra's basic sweeper expands the sweep
    arguments ``arguments`` (one batch: no ``max_batch_size``)."""
    parsed = _parser().parse_overrides(list(arguments))
    batches = basic_sweeper.BasicSweeper.split_arguments(parsed, None)
    return [job for batch in batches for job in batch]


def apply_overrides(cfg: DictConfig, overrides: Sequence[str]) -> None:
    """Apply ``overrides`` (``key=value`` lines) to a composed ``cfg`` in place, the way Hydra's
    config loader applies the command line's: the same type checks and error messages."""
    parsed = _parser().parse_overrides(list(overrides))
    ConfigLoaderImpl._apply_overrides_to_config(parsed, cfg)


def overrides_dirname(overrides: Sequence[str], dirname: DictConfig) -> str:
    """``hydra.job.override_dirname`` of a job with these task overrides, as Hydra makes it
    from ``hydra.job.config.override_dirname`` (``dirname``: its separators, excluded keys)."""
    return get_overrides_dirname(
        overrides=_parser().parse_overrides(list(overrides)),
        kv_sep=dirname.kv_sep,
        item_sep=dirname.item_sep,
        exclude_keys=dirname.exclude_keys,
    )


def compose_mode_only_if(needed: Callable[[Sequence[str]], bool]) -> None:
    """Make Hydra's ``get_mode`` compose the config (to read ``hydra.mode``) only when
    ``needed(overrides)``; otherwise it answers None, and Hydra takes the mode from ``-m`` as it
    does after composing. Calling this again replaces the condition."""
    compose_mode = getattr(Hydra.get_mode, "__wrapped__", Hydra.get_mode)

    def get_mode(self: Hydra, config_name: str | None, overrides: list[str]) -> Any:
        return compose_mode(self, config_name, overrides) if needed(overrides) else None

    get_mode.__wrapped__ = compose_mode  # type: ignore[attr-defined]
    Hydra.get_mode = get_mode  # type: ignore[method-assign]


def check_composed_runs(check: Callable[[DictConfig], None]) -> None:
    """Make Hydra's ``run`` (a single run) pass the config it composes to ``check``, which may
    raise, before any callback or job writes a file. Calling this again replaces the check."""
    _check_composed("run", lambda hydra, cfg: check(cfg))


def check_composed_sweeps(check: Callable[[DictConfig, ConfigLoader], None]) -> None:
    """Make Hydra's ``multirun`` (a sweep) pass the config it composes and its config loader
    (which composes the jobs) to ``check``, which may raise, before any callback, sweeper or
    launcher writes a file. Calling this again replaces the check."""
    _check_composed("multirun", lambda hydra, cfg: check(cfg, hydra.config_loader))


def _check_composed(method: str, check: Callable[[Hydra, DictConfig], None]) -> None:
    """Wrap ``Hydra.<method>`` so the config it composes goes to ``check`` first."""
    original = getattr(Hydra, method)
    original = getattr(original, "__wrapped__", original)

    def checked(self: Hydra, *args: Any, **kwargs: Any) -> Any:
        compose = self.compose_config

        def composed(*c_args: Any, **c_kwargs: Any) -> DictConfig:
            cfg = compose(*c_args, **c_kwargs)
            check(self, cfg)
            return cfg

        self.compose_config = composed  # type: ignore[method-assign]  # this call's only
        try:
            return original(self, *args, **kwargs)
        finally:
            del self.compose_config

    checked.__wrapped__ = original  # type: ignore[attr-defined]
    setattr(Hydra, method, checked)


def sweep_jobs(config: DictConfig, loader: ConfigLoader) -> list[list[str]]:
    """Every job's overrides, in job-number order, of the sweep Hydra's basic sweeper would run
    for ``config`` (its ``hydra.sweeper.params``, then the command line's overrides), without
    writing anything. Raises ``ValueError`` naming an override that sweeps no value
    (``seed=range(5,1)``, ``seed=glob(*)``) or cannot be expanded (``range(0,3,0)``)."""
    params = OmegaConf.select(config, "hydra.sweeper.params") or {}
    lines = [f"{k}={v}" for k, v in params.items()]
    lines += [str(o) for o in config.hydra.overrides.task]
    parsed = OverridesParser.create(config_loader=loader).parse_overrides(lines)
    for override in parsed:
        if not override.is_sweep_override() or not override.is_discrete_sweep():
            continue  # an interval: the basic sweeper's own error names it
        try:
            values = list(override.sweep_string_iterator())
        except ValueError as e:
            raise ValueError(f"{override.input_line} cannot be expanded: {e}") from None
        if not values:
            raise ValueError(f"{override.input_line} sweeps no value: its sweep is empty")
    batches = basic_sweeper.BasicSweeper.split_arguments(parsed, None)
    return [job for batch in batches for job in batch]


def start_job(
    hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig, task: DictConfig
) -> JobReturn:
    """What Hydra's ``run_job`` does for a sweep's job before its task function is called: the
    job's directory, its ``.hydra/`` files, its :class:`JobReturn` (completed; its value is set
    when the group has trained) and the ``on_job_start`` callbacks; ``task`` is ``config`` without
    its hydra node.

    Kept here rather than calling ``run_job`` because a seed group starts every job before any
    trains, and ``run_job`` runs the task function and ``on_job_end`` in the same call; and the
    job's hydra node is copied once, where ``run_job`` makes four copies of the config or its
    hydra node. It follows ``run_job``'s code of :data:`HYDRA_VERSION`; tests/test_launch.py
    compares every file and field with ``run_job``'s."""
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
            _save_job_files(files, task, hydra_cfg, config.hydra.overrides.task)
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


def _save_job_files(files: Path, task: DictConfig, hydra_cfg: DictConfig, overrides: Any) -> None:
    """A job's ``.hydra/config.yaml``, ``hydra.yaml`` and ``overrides.yaml``, as ``run_job``
    writes them."""
    files.mkdir(parents=True, exist_ok=True)
    for name, cfg in (
        ("config.yaml", task),
        ("hydra.yaml", hydra_cfg),
        ("overrides.yaml", overrides),
    ):
        refuse_symlink(files / name)  # a planted link is refused, never written through
        (files / name).write_text(OmegaConf.to_yaml(cfg), encoding="utf-8")
