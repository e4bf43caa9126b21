"""Hydra callbacks that refuse a run or a sweep before Hydra writes anything.

Hydra creates a job's directory and writes its ``.hydra/`` files before the task function
starts, so a check made there comes too late: a refused rerun would already have rewritten the
old run's ``.hydra/config.yaml``, and an invalid value would leave a folder behind. These checks
run first (``hydra.callbacks`` in ``conf/config.yaml``). Hydra 1.3 turns an exception in a
callback into a warning and goes on, so a refusal here ends the process itself: one
``hrl_trpo: error: ...`` line, exit status 2.
"""

from __future__ import annotations

import fcntl
import os
import traceback
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf, open_dict

from hrl_trpo.app.errors import (
    RUN_DIR_ENV,
    SWEEP_DIR_ENV,
    fail,
    quiet_worker_cleanup,
    traceback_requested,
)
from hrl_trpo.config import ConfigError
from hrl_trpo.logs import METRICS_FILE
from hrl_trpo.shared import UserError
from hrl_trpo.sweeps.launch import check_group_size, load_training, task_config

if TYPE_CHECKING:
    from hrl_trpo.app.run import Checked

PROG = "hrl_trpo"

CLAIM = ".hrl_trpo-claimed"
WRITTEN = (CLAIM, ".hydra", ".hydra/config.yaml", ".hydra/hydra.yaml", ".hydra/overrides.yaml",
           "hrl_trpo.log", "multirun.yaml")  # fmt: skip
"""What Hydra and the claim write into a run's or sweep's directory by name: a symbolic link
under one of them would have the write land in a file of someone else's."""
"""Created exclusively in a run or sweep directory by the first process to use it."""

_CHECKED: dict[Path, Checked] = {}
"""The single runs :class:`RunGuard` checked in this process, by directory, until each run
takes its checks (:func:`checks_made`)."""


def checks_made(out_dir: Path | str) -> Checked | None:
    """What :class:`RunGuard` found checking the run in ``out_dir`` before Hydra wrote in it
    (:func:`hrl_trpo.app.run.preflight`), taken by the run so it checks nothing twice; None when
    no guard checked it (``hydra.callbacks`` without it, or a sweep's job)."""
    return _CHECKED.pop(Path(out_dir).resolve(), None)


def claim(directory: Path, key: str, what: str, resume: bool = False) -> int:
    """Make ``directory`` this process's, or refuse it with one line if a run or sweep already
    has it (its files or its claim) or is starting in it at the same moment. With ``resume``,
    a directory whose run or sweep is no longer running may be taken over. Returns the claim's
    file descriptor: its lock (``flock``) is this process's until it exits, however it exits,
    so a resume can tell a killed run from a running one."""
    if directory.exists() and not directory.is_dir():
        raise ConfigError(
            f"{key}={str(directory)!r} is a file, not a directory: pick a new {key}; nothing "
            "was touched"
        )
    found = "run" if (directory / METRICS_FILE).exists() else "sweep"
    if (found == "run" or (directory / "multirun.yaml").exists()) and not resume:
        raise ConfigError(
            f"{key}={str(directory)!r} already holds a {found}: pick a new {key}, or add "
            f"resume=true to continue it; nothing in it was touched"
        )
    linked = [name for name in WRITTEN if (directory / name).is_symlink()]
    if linked:
        raise ConfigError(
            f"{key}={str(directory)!r} holds a symbolic link, {linked[0]}, where a {what} "
            "writes: remove it, or pick a new directory; nothing in it was touched"
        )
    try:
        directory.mkdir(parents=True, exist_ok=True)
        flags = os.O_CREAT | os.O_WRONLY | os.O_NOFOLLOW | (0 if resume else os.O_EXCL)
        fd = os.open(directory / CLAIM, flags, 0o644)
    except FileExistsError:
        raise ConfigError(
            f"{key}={str(directory)!r} is already taken by another {what}: pick a new {key}; "
            "nothing in it was touched"
        ) from None
    except OSError as e:
        verb = "written" if directory.is_dir() else "created"
        raise ConfigError(f"{key}={str(directory)!r} cannot be {verb}: {e.strerror}") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        raise ConfigError(
            f"{key}={str(directory)!r} is in use by a {what} that is still running; nothing in "
            "it was touched"
        ) from None
    return fd


def check_sweep_resume(config: DictConfig, directory: Path) -> None:
    """``resume=true`` continues a sweep only with the overrides it was started with, or with
    more seeds (:func:`extends_seeds`): its finished jobs are then kept, not run again."""
    stored = directory / "multirun.yaml"
    if not stored.exists():
        return
    try:
        before = OmegaConf.load(stored).hydra.overrides.task
    except Exception as e:
        raise ConfigError(f"{str(stored)!r} cannot be read: {e}") from None
    then, now = _task_overrides(before), _task_overrides(config.hydra.overrides.task)
    if then != now and not extends_seeds(then, now):
        raise ConfigError(
            f"hydra.sweep.dir={str(directory)!r} holds the sweep "
            f"{' '.join(then)!r}, not {' '.join(now)!r}: continue it with its own overrides, or "
            "pick a new hydra.sweep.dir"
        )


def extends_seeds(then: list[str], now: list[str]) -> bool:
    """Whether the sweep ``now`` is ``then`` with more seeds: the same overrides but ``seed``,
    whose values (``seed=range(10)``, ``seed=0,1,2``) include every seed of ``then``'s."""
    others_then = [o for o in then if not o.startswith("seed=")]
    others_now = [o for o in now if not o.startswith("seed=")]
    if others_then != others_now:
        return False
    try:
        return _seeds(then) <= _seeds(now)
    except Exception:  # an override Hydra cannot read: not an extension (Hydra names it later)
        return False


def _seeds(overrides: list[str]) -> set[str]:
    """The seeds a sweep's ``seed=...`` override expands to, as Hydra's sweeper expands them."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    seeds: set[str] = set()
    for override in OverridesParser.create().parse_overrides(
        [o for o in overrides if o.startswith("seed=")]
    ):
        if override.is_sweep_override():
            seeds |= set(override.sweep_string_iterator())
        else:
            seeds.add(override.get_value_element_as_str())
    return seeds


def _task_overrides(overrides: Any) -> list[str]:
    return [str(o) for o in overrides if str(o).split("=", 1)[0].lstrip("+~") != "resume"]


def _pin(config: DictConfig, key: str) -> Path:
    """``config``'s directory under ``key``, resolved once and written back, so Hydra uses the
    very directory that was checked."""
    directory = str(OmegaConf.select(config, key))
    with open_dict(config):
        OmegaConf.update(config, key, directory)
    return Path(directory)


def _refuse(e: UserError) -> None:
    if traceback_requested():  # HYDRA_FULL_ERROR=1
        traceback.print_exception(e)
    fail(PROG, str(e))


class RunGuard(Callback):
    """A single run: every value checked and the run directory claimed, before any file; with
    ``resume=true``, the directory's run checked to be this command's. The run takes these
    checks rather than making them again (:func:`checks_made`)."""

    def __init__(self) -> None:
        self.claims: list[int] = []  # held open (and locked) until the process exits

    def on_run_start(self, config: DictConfig, **kwargs: Any) -> None:
        load_training()  # torch and the learners, imported as a sweep's workers import them
        from hrl_trpo.app.run import preflight

        task = task_config(config)  # typed: a key forced in with + is refused
        try:
            directory = _pin(config, "hydra.run.dir")
            # as typed: an override's ${...} is the user's text, not resolved
            overrides = OmegaConf.to_container(config.hydra.overrides.task, resolve=False)
            checked = preflight(task, directory, overrides)  # read-only: a refusal claims nothing
            self.claims.append(claim(directory, "hydra.run.dir", "run", bool(task.resume)))
            os.environ[RUN_DIR_ENV] = str(directory)  # for the line of an interrupt
        except UserError as e:
            _refuse(e)
        _CHECKED[directory.resolve()] = checked

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        try:
            check_group_size(config.hydra.launcher.get("group_size"))  # before the claim
            directory = _pin(config, "hydra.sweep.dir")
            searching = str(config.hydra.sweeper.get("_target_", "")).endswith(".SearchSweeper")
            resume = bool(config.get("resume", False)) or searching  # a search continues
            if resume:
                check_sweep_resume(config, directory)
            self.claims.append(claim(directory, "hydra.sweep.dir", "sweep", resume))
            os.environ[SWEEP_DIR_ENV] = str(directory)  # the line of a dead worker, an interrupt
            quiet_worker_cleanup()  # before the pool starts its resource tracker
        except UserError as e:
            _refuse(e)
