"""Hydra callbacks that refuse a run or a sweep before Hydra writes anything.

Hydra creates a job's directory and writes its ``.hydra/`` files before the task function
starts, so a check made there comes too late: a refused rerun would already have rewritten the
old run's ``.hydra/config.yaml``, and an invalid value would leave a folder behind. These checks
run first (``hydra.callbacks`` in ``conf/config.yaml``). Hydra 1.3 turns an exception in a
callback into a warning and goes on, so a refusal here ends the process itself: one
``hrl_trpo: error: ...`` line, exit status 2.
"""

from __future__ import annotations

import os
import traceback
from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf, open_dict

from hrl_trpo.config import ConfigError
from hrl_trpo.errors import fail, traceback_requested
from hrl_trpo.logs import METRICS_FILE

PROG = "hrl_trpo"

CLAIM = ".hrl_trpo-claimed"
"""Created exclusively in a run or sweep directory by the first process to use it."""


def claim(directory: Path, key: str, what: str) -> None:
    """Make ``directory`` this process's, or refuse it with one line if a run or sweep already
    has it (its files or its claim) or is starting in it at the same moment."""
    if (directory / METRICS_FILE).exists() or (directory / "multirun.yaml").exists():
        raise ConfigError(
            f"{key}={str(directory)!r} already holds a {what}: pick a new {key}; nothing in it "
            "was touched"
        )
    try:
        directory.mkdir(parents=True, exist_ok=True)
        os.close(os.open(directory / CLAIM, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
    except FileExistsError:
        raise ConfigError(
            f"{key}={str(directory)!r} is already taken by another {what}: pick a new {key}; "
            "nothing in it was touched"
        ) from None
    except OSError as e:
        raise ConfigError(f"{key}={str(directory)!r} cannot be created: {e.strerror}") from None


def _pin(config: DictConfig, key: str) -> Path:
    """``config``'s directory under ``key``, resolved once and written back, so Hydra uses the
    very directory that was checked."""
    directory = str(OmegaConf.select(config, key))
    with open_dict(config):
        OmegaConf.update(config, key, directory)
    return Path(directory)


def _refuse(e: ConfigError) -> None:
    if traceback_requested():  # HYDRA_FULL_ERROR=1
        traceback.print_exception(e)
    fail(PROG, str(e))


class RunGuard(Callback):
    """A single run: every value checked and the run directory claimed, before any file."""

    def on_run_start(self, config: DictConfig, **kwargs: Any) -> None:
        from hrl_trpo.run import preflight

        task = OmegaConf.masked_copy(config, [k for k in config if k != "hydra"])
        try:
            preflight(task)
            claim(_pin(config, "hydra.run.dir"), "hydra.run.dir", "run")
        except ConfigError as e:
            _refuse(e)

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        try:
            claim(_pin(config, "hydra.sweep.dir"), "hydra.sweep.dir", "sweep")
        except ConfigError as e:
            _refuse(e)
