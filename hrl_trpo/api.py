"""The Python API, for notebooks and scripts: :func:`train` one run, :func:`sweep` seeds and
settings as ``python -m hrl_trpo -m`` does, and :func:`load` the logs of runs and sweeps as
pandas DataFrames (docs/api.md). A bad value raises :class:`hrl_trpo.shared.UserError` with the
one line the command line prints for it.
"""

from __future__ import annotations

import contextlib
import logging
import os
import secrets
import subprocess
import sys
import time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hrl_trpo.shared import UserError

if TYPE_CHECKING:
    import pandas as pd
    from omegaconf import DictConfig

    from hrl_trpo.logs.mcaplog import RunData
    from hrl_trpo.logs.recorder import RunSummary
    from hrl_trpo.report.load import Sweep

log = logging.getLogger("hrl_trpo")
PROG = "hrl_trpo"
ERROR_PREFIX = f"{PROG}: error: "


@dataclass(frozen=True)
class Run:
    """One finished run: its directory, its summary, and its records read from its log."""

    out_dir: Path
    summary: RunSummary

    @property
    def log_path(self) -> Path:
        """The run's ``metrics.mcap``."""
        from hrl_trpo.logs import METRICS_FILE

        return self.out_dir / METRICS_FILE

    @cached_property
    def data(self) -> RunData:
        """Everything the log holds (:func:`hrl_trpo.logs.mcaplog.read_run`), read once."""
        from hrl_trpo.logs.mcaplog import read_run

        return read_run(self.log_path)

    @property
    def iterations(self) -> pd.DataFrame:
        """One row per iteration (``/iteration`` records: return_mean, kl, env_steps, ...)."""
        return self.data.iterations

    @property
    def episodes(self) -> pd.DataFrame:
        """One row per finished episode (``/episode`` records)."""
        return self.data.episodes


def _override(key: str, value: Any) -> str:
    """A keyword argument as the Hydra override ``key=value`` (``True`` -> ``true``)."""
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif value is None:
        text = "null"
    elif isinstance(value, list | tuple):
        text = "[" + ",".join(str(v) for v in value) + "]"
    else:
        text = str(value)
    return f"{key}={text}"


def overrides_of(overrides: Sequence[Any], settings: dict[str, Any]) -> list[str]:
    """The positional overrides (strings such as ``"algo=knn"``) and the keyword settings
    (``iterations=5``) as one list of Hydra overrides; anything else is a :class:`UserError`."""
    for item in overrides:
        if not isinstance(item, str):
            raise UserError(f"an override is a string such as 'algo=knn'; got {item!r}")
    return [*overrides, *(_override(k, v) for k, v in settings.items())]


def compose_config(overrides: Sequence[str]) -> DictConfig:
    """The config ``python -m hrl_trpo OVERRIDES`` composes, its ``hydra`` node included, by
    Hydra's compose API; a composition error is the CLI's one line as a :class:`UserError`."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.errors import ConfigCompositionException, HydraException
    from omegaconf.errors import OmegaConfBaseException

    from hrl_trpo.app.cli import unknown_key
    from hrl_trpo.app.errors import one_line
    from hrl_trpo.config import CONF_DIR

    if GlobalHydra.instance().is_initialized():
        raise UserError("Hydra is initialised already (inside initialize()?): call this outside")
    try:
        with initialize_config_dir(str(CONF_DIR), version_base="1.3", job_name=PROG):
            return compose("config", overrides=list(overrides), return_hydra_config=True)
    except ConfigCompositionException as e:
        message = unknown_key(e) or one_line(e)
        if message.startswith("Ambiguous value"):
            message += ": a list of values is a sweep, run it with hrl_trpo.sweep(...)"
        raise UserError(message) from None
    except (HydraException, OmegaConfBaseException) as e:
        raise UserError(one_line(e)) from None


def _refuse_sweep_preset(cfg: DictConfig) -> None:
    """A preset that defines a sweep (``hydra.sweeper.params``) is refused by :func:`train`, as
    the CLI refuses it without ``-m``: its jobs are what it means, not one run of its base."""
    from omegaconf import OmegaConf

    preset = OmegaConf.select(cfg, "hydra.runtime.choices.experiment")
    params = OmegaConf.select(cfg, "hydra.sweeper.params")
    if preset is not None and params:
        swept = " ".join(f"{k}={v}" for k, v in params.items())
        raise UserError(
            f"experiment={preset} defines a sweep ({swept}): run it with "
            f"hrl_trpo.sweep('experiment={preset}'); nothing was written"
        )


@contextlib.contextmanager
def _console(progress: bool) -> Iterator[None]:
    """The ``hrl_trpo`` logger's progress lines on stdout while a run trains, where nothing
    shows them yet (a notebook's logging is unconfigured; INFO lines are dropped)."""
    if not progress:
        yield
        return
    level = log.level
    handler = None if log.hasHandlers() else logging.StreamHandler(sys.stdout)
    if handler is not None:
        handler.setFormatter(logging.Formatter("%(message)s"))
        log.addHandler(handler)
    if log.getEffectiveLevel() > logging.INFO:
        log.setLevel(logging.INFO)
    try:
        yield
    finally:
        log.setLevel(level)
        if handler is not None:
            log.removeHandler(handler)


def train(
    *overrides: str, out_dir: str | Path | None = None, progress: bool = True, **settings: Any
) -> Run:
    """One run of the config ``python -m hrl_trpo OVERRIDES`` composes, trained in this process
    and logged to ``out_dir/metrics.mcap`` (default: the CLI's ``hydra.run.dir``). Keyword
    settings are overrides too: ``train("algo=knn", iterations=5)``. Raises
    :class:`UserError` for a bad value or a used directory, and
    :class:`hrl_trpo.shared.RunFault` for a run stopped by a faulty episode."""
    from hrl_trpo.app.run import run
    from hrl_trpo.sweeps.launch import task_config

    given = overrides_of(overrides, settings)
    cfg = compose_config(given)
    _refuse_sweep_preset(cfg)
    directory = Path(out_dir if out_dir is not None else str(cfg.hydra.run.dir))
    task_overrides = [o for o in given if not o.lstrip("+~").startswith("hydra")]
    with _console(progress):
        summary = run(task_config(cfg), directory, progress, overrides=task_overrides)
        log.info(
            "done %s: %d iterations, %d steps, final return %.2f, %.1fs -> %s",
            ",".join(task_overrides) or "defaults",
            summary.iterations,
            summary.env_steps,
            summary.final_return_mean,
            summary.wall_time,
            directory,
        )
    return Run(directory, summary)


def _seed_override(seeds: int | Iterable[int] | None, overrides: Sequence[str]) -> list[str]:
    """``seeds`` as the override that sweeps them: ``n`` is ``seed=range(n)``, a list of seeds
    is ``seed=a,b,...``; None adds nothing (the preset's seeds, or seed 0)."""
    if seeds is None:
        return []
    if any(o.lstrip("+~").split("=", 1)[0] == "seed" for o in overrides):
        raise UserError(f"seeds={seeds!r} and a seed= override both given: give one")
    if isinstance(seeds, bool) or not isinstance(seeds, int | Iterable):
        raise UserError(f"seeds={seeds!r} is invalid: a count (seeds=5) or a list of seeds")
    if isinstance(seeds, int):
        if seeds < 1:
            raise UserError(f"seeds={seeds} is invalid: must be >= 1")
        return [f"seed=range({seeds})"]
    chosen = list(seeds)
    if not chosen or not all(isinstance(s, int) and not isinstance(s, bool) for s in chosen):
        raise UserError(f"seeds={chosen!r} is invalid: a non-empty list of integer seeds")
    return ["seed=" + ",".join(str(s) for s in chosen)]


def _sweep_dir(out_dir: str | Path | None, overrides: Sequence[str]) -> tuple[Path, list[str]]:
    """Where the sweep writes: ``out_dir``, a ``hydra.sweep.dir=`` override, or a fresh
    directory laid out as ``conf/config.yaml``'s ``hydra.sweep.dir``; and the override that
    sets it."""
    given = [o for o in overrides if o.startswith("hydra.sweep.dir=")]
    if out_dir is not None and given:
        raise UserError(f"out_dir={str(out_dir)!r} and {given[-1]!r} both given: give one")
    if given:
        return Path(given[-1].split("=", 1)[1]), []
    if out_dir is None:
        stamp = time.strftime("%Y-%m-%d/%H-%M-%S")
        out_dir = Path("runs", "multirun", f"{stamp}_{secrets.token_hex(3)}")
    return Path(out_dir), [f"hydra.sweep.dir={out_dir}"]


def sweep(
    *overrides: str,
    seeds: int | Iterable[int] | None = None,
    out_dir: str | Path | None = None,
    workers: int | None = None,
    progress: bool = True,
    **settings: Any,
) -> Sweep:
    """The sweep ``python -m hrl_trpo -m OVERRIDES`` runs (comma lists and ``range()`` sweep, a
    preset's sweep is its own), then :func:`load` of its directory. ``seeds``: a count or a
    list of seeds; ``workers``: processes (default: one per core). Raises :class:`UserError`
    with the CLI's error line.

    It runs the CLI in a subprocess rather than in this process: so the sweep is the CLI's
    (the seed-group launcher's groups over every core, its ``multirun.yaml`` and ``.hydra/``
    files, which ``hrl-trpo-status``, ``resume=true`` and the report read), and Hydra's job
    logging and working state stay out of the notebook."""
    given = overrides_of(overrides, settings)
    extra = _seed_override(seeds, given)
    if workers is not None:
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise UserError(f"workers={workers!r} is invalid: must be an integer >= 1")
        extra.append(f"hydra.launcher.n_jobs={workers}")
    directory, where = _sweep_dir(out_dir, given)
    command = [sys.executable, "-m", "hrl_trpo", "-m", *given, *extra, *where]
    status, error = _run_cli(command, progress)
    if status != 0:
        kept = f" (what finished is in {str(directory)!r})" if directory.is_dir() else ""
        raise UserError(f"{error or f'the sweep ended with exit status {status}'}{kept}")
    return load(directory)


def _run_cli(command: Sequence[str], progress: bool) -> tuple[int, str | None]:
    """Run ``command``, echoing its output line by line when ``progress`` (a notebook shows
    what this process prints, not its children's); its exit status and last error line. An
    interrupt stops it as Ctrl-C stops the CLI (its records are kept)."""
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
    error = None
    with subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env
    ) as proc:
        assert proc.stdout is not None
        try:
            for line in proc.stdout:
                if line.startswith(ERROR_PREFIX):
                    error = line.removeprefix(ERROR_PREFIX).strip()
                if progress:
                    print(line, end="", flush=True)
        except KeyboardInterrupt:
            proc.terminate()  # SIGTERM: the CLI ends as on Ctrl-C
            proc.wait()
            raise
    return proc.returncode, error


def load(*dirs: str | Path, incomplete: str = "exclude") -> Sweep:
    """Every run under ``dirs`` (run directories, sweep directories, or their parents) read as
    the report reads them (:func:`hrl_trpo.report.load.load`): ``.frame`` holds one row per
    run and iteration, ``.runs`` one row per run with its status. ``incomplete="truncate"``
    keeps salvaged and incomplete runs, cut to their panel's shortest run."""
    from hrl_trpo.report.config import Incomplete
    from hrl_trpo.report.load import load as load_runs

    if not dirs:
        raise UserError("load() needs a run or sweep directory")
    for d in dirs:
        if not isinstance(d, str | os.PathLike):
            raise UserError(f"a directory is a str or Path; got {d!r}")
    try:
        how = Incomplete(incomplete)
    except ValueError:
        choices = ", ".join(i.value for i in Incomplete)
        raise UserError(f"incomplete={incomplete!r} is invalid: one of {choices}") from None
    return load_runs(dirs, incomplete=how)
