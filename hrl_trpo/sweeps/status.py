"""``hrl-trpo-status DIR`` (``python -m hrl_trpo.sweeps.status``): what a run or sweep directory
holds, job by job, and the command that resumes it.

A sweep's jobs are listed from its ``multirun.yaml`` (the sweep as launched, so jobs that never
started are listed too), each as finished, partial (killed; resumable from its checkpoint, or
from the start without one), failed (a bad value, or its job raised: ``error.txt``), damaged (a
log or checkpoint failing its checks, or a finished run whose log is no longer what its
``done.json`` recorded: never resumed) or never started, with the iterations on record.

A search's directory (hydra/sweeper=search) is listed from its Optuna study: each trial with its
state, its parameters and its value, then the jobs of its seeds as a sweep's are; then the
fresh-seed re-evaluation's jobs, and any job directory the study does not name.
"""

from __future__ import annotations

import argparse
import os
import re
import shlex
import sys
from collections import Counter
from pathlib import Path
from typing import Any

from hydra.errors import HydraException
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from hrl_trpo.app.errors import OneLineParser, fail, one_line
from hrl_trpo.logs.checkpoint import RunState, inspect_run

PROG = "hrl-trpo-status"
LABELS = {"new": "never started"}


def sweep_jobs(multirun: DictConfig) -> list[list[str]]:
    """Every job's overrides, in job-number order, as Hydra's basic sweeper expands the sweep
    (its ``hydra.sweeper.params``, then the command line's)."""
    from hrl_trpo.app.hydra_adapter import expand_sweep

    params = OmegaConf.select(multirun, "hydra.sweeper.params") or {}
    arguments = [f"{k}={v}" for k, v in params.items()]
    return expand_sweep(arguments + [str(o) for o in multirun.hydra.overrides.task])


def job_dirs(sweep: Path) -> dict[int, Path]:
    """Job number -> its directory, from each job's ``.hydra/hydra.yaml``."""
    found: dict[int, Path] = {}
    for hydra_yaml in sweep.glob("*/.hydra/hydra.yaml"):
        try:
            num = OmegaConf.load(hydra_yaml).hydra.job.num
        except Exception:  # an unreadable job file: that job shows as never started
            continue
        found[int(num)] = hydra_yaml.parent.parent
    return found


def _iterations(directory: Path) -> int | None:
    try:
        return int(OmegaConf.load(directory / ".hydra" / "config.yaml").iterations)
    except Exception:
        return None


def _arg(override: str) -> str:
    return shlex.quote(override)


PLAIN = re.compile(r"[\w./-]+")
"""A path Hydra's override grammar takes unquoted."""


def _dir_override(key: str, path: Path) -> str:
    """``key=path`` for the shell, the path quoted for Hydra if it needs it (a job directory's
    name holds ``=`` and ``,``)."""
    text = str(path)
    if PLAIN.fullmatch(text):
        return f"{key}={text}"
    if not re.search(r"[\\'\"$`!]", text):
        return f"\"{key}='{text}'\""
    escaped = text.replace("\\", "\\\\").replace("'", "\\'")
    return shlex.quote(f"{key}='{escaped}'")


def _command(*parts: str) -> str:
    return "  " + " ".join(p for p in ("python -m hrl_trpo", *parts) if p)


def _without_resume(overrides: list[str]) -> list[str]:
    return [o for o in overrides if o.split("=", 1)[0].lstrip("+~") != "resume"]


def _row(num: str, state: RunState, total: int | None, job: str, width: int = 4) -> str:
    kind = LABELS.get(state.kind, state.kind)
    done = f"{state.iterations}/{total if total is not None else '?'}"
    ckpt = "-" if state.checkpoint is None else str(state.checkpoint)
    return f"  {num:>{width}}  {kind:<13}  {done:>10}  {ckpt:>10}  {job}"


def _header(last: str, width: int = 4) -> str:
    return f"  {'job':>{width}}  {'state':<13}  {'iterations':>10}  {'checkpoint':>10}  {last}"


HEADER = _header("overrides")


def sweep_status(sweep: Path, multirun: DictConfig | None = None) -> list[str]:
    """The status lines of a sweep directory (``multirun``: its ``multirun.yaml``, if read)."""
    multirun = multirun if multirun is not None else OmegaConf.load(sweep / "multirun.yaml")
    jobs, dirs = sweep_jobs(multirun), job_dirs(sweep)
    states: list[RunState] = []
    lines, details = [HEADER], []
    for num, overrides in enumerate(jobs):
        directory = dirs.get(num)
        state = RunState("new") if directory is None else inspect_run(directory)
        states.append(state)
        total = _iterations(directory) if directory is not None else None
        total = total if total is not None else OmegaConf.select(multirun, "iterations")
        lines.append(_row(str(num), state, total, " ".join(_without_resume(overrides))))
        if state.kind in ("failed", "damaged") and state.detail:
            details.append(f"job {num}: {state.detail}")
        if directory is not None and state.kind in ("partial", "failed") and not state.closed:
            job = " ".join(_arg(o) for o in _without_resume(overrides))
            run_dir = _dir_override("hydra.run.dir", directory)
            details.append(f"job {num} alone:\n" + _command(job, "resume=true", run_dir))
    counts = Counter(LABELS.get(s.kind, s.kind) for s in states)
    summary = ", ".join(f"{n} {kind}" for kind, n in counts.items())
    lines.insert(0, f"sweep {sweep}: {len(jobs)} jobs: {summary}")
    lines += details
    if any(not s.closed for s in states):
        task = " ".join(_arg(o) for o in _without_resume(list(multirun.hydra.overrides.task)))
        lines.append("resume the sweep (finished jobs are not re-run):")
        lines.append(_command("-m", task, "resume=true", _dir_override("hydra.sweep.dir", sweep)))
    return lines


SEARCH_SWEEPER = ".SearchSweeper"
"""How ``hydra.sweeper._target_`` of a search ends (as :class:`hrl_trpo.app.callbacks.RunGuard`
tells one)."""
TRIAL_STATES = {"COMPLETE": "complete", "FAIL": "failed", "RUNNING": "unfinished"}
"""Optuna's trial states as listed; ``unfinished``: asked but never told (the search was
stopped while its jobs ran, or is still running)."""


def is_search(multirun: DictConfig) -> bool:
    """Whether ``multirun.yaml`` is a search's (``hydra/sweeper=search``)."""
    return str(OmegaConf.select(multirun, "hydra.sweeper._target_") or "").endswith(SEARCH_SWEEPER)


def study_storage(sweep: Path, multirun: DictConfig) -> str:
    """The URL of the search's Optuna storage: ``hydra.sweeper.storage`` (a relative SQLite
    path taken from the directory the search ran in), else ``study.db`` in the sweep directory.
    Raises :class:`FileNotFoundError` for a SQLite file that is not there: opening it would
    create an empty one."""
    from hrl_trpo.sweeps.objective import STUDY_FILE

    url = OmegaConf.select(multirun, "hydra.sweeper.storage")
    prefix, query = "sqlite:///", ""
    if url is None:
        path = sweep / STUDY_FILE
    elif str(url).startswith(prefix):
        text, mark, rest = str(url)[len(prefix) :].partition("?")
        path, query = Path(text), mark + rest
        cwd = OmegaConf.select(multirun, "hydra.runtime.cwd")
        if not path.is_absolute() and cwd is not None:
            path = Path(str(cwd)) / path
    else:
        return str(url)
    if not path.is_file():
        raise FileNotFoundError(f"{path} does not exist")
    return f"{prefix}{path.resolve()}{query}"


def load_study(sweep: Path, multirun: DictConfig) -> Any:
    """The search's Optuna study, read without writing to its storage (no tables created, no
    schema upgraded). Raises whatever opening it raises (``KeyError``: no such study)."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = optuna.storages.RDBStorage(study_storage(sweep, multirun), skip_table_creation=True)
    name = str(OmegaConf.select(multirun, "hydra.sweeper.study_name") or "search")
    return optuna.load_study(study_name=name, storage=storage)


def _params(params: dict[str, Any]) -> str:
    """A trial's parameters as the overrides its jobs were given (floats in full)."""
    return " ".join(f"{k}={v!r}" if isinstance(v, float) else f"{k}={v}" for k, v in params.items())


def _first_line(error: BaseException) -> str:
    """The first line of an error's message (its type's name if it has none)."""
    text = str(error).strip().strip("'\"")
    return text.splitlines()[0] if text else type(error).__name__


def _search_groups(study: Any, multirun: DictConfig) -> list[tuple[str, list[int]]]:
    """Each trial (a heading: its state, value and parameters) with its seeds' job numbers,
    then the fresh-seed re-evaluation's baseline and best, as the study records them."""
    attrs = study.user_attrs
    seeds = int(attrs.get("seeds") or OmegaConf.select(multirun, "hydra.sweeper.seeds") or 1)
    objective = attrs.get("objective") or OmegaConf.select(multirun, "objective")
    groups: list[tuple[str, list[int]]] = []
    for t in study.trials:
        state = TRIAL_STATES.get(t.state.name, t.state.name.lower())
        value = "" if t.value is None else f", {objective} = {t.value:.6g}"
        heading = f"trial {t.number}: {state}{value}: {_params(t.params) or '-'}"
        groups.append((heading, [t.number * seeds + s for s in range(seeds)]))
    fresh = attrs.get("fresh")
    if fresh:
        seen = list(fresh["seeds"])
        on = f"seed {seen[0]}" if len(seen) == 1 else f"seeds {seen[0]}..{seen[-1]}"
        groups.append(
            (f"baseline (the fixed overrides only) on fresh {on}", list(fresh["baseline_jobs"]))
        )
        groups.append((f"best (trial {fresh['trial']}) on fresh {on}", list(fresh["best_jobs"])))
    return groups


def search_status(sweep: Path, multirun: DictConfig) -> list[str]:
    """The status lines of a search's directory: its trials from its study (a study that
    cannot be read is named, and the job directories listed without it), each trial's jobs,
    and the command that continues the search."""
    dirs = job_dirs(sweep)
    total = OmegaConf.select(multirun, "iterations")
    groups: list[tuple[str, list[int]]] = []
    try:
        study = load_study(sweep, multirun)
    except KeyError:  # optuna's "Record does not exist"
        name = OmegaConf.select(multirun, "hydra.sweeper.study_name")
        study, about = None, f"its storage holds no study named {name!r}"
    except Exception as e:  # any other reason the study cannot be read: say it, list the jobs
        study, about = None, f"its study cannot be read ({_first_line(e)})"
    else:
        groups = _search_groups(study, multirun)
        trials = Counter(TRIAL_STATES.get(t.state.name, t.state.name.lower()) for t in study.trials)
        counted = ", ".join(f"{n} {state}" for state, n in trials.items())
        objective = study.user_attrs.get("objective") or OmegaConf.select(multirun, "objective")
        direction = study.direction.name.lower()
        about = f"study {study.study_name!r}, objective {objective} ({direction}): "
        about += f"{len(study.trials)} trials" + (f": {counted}" if counted else "")
    named = {n for _, nums in groups for n in nums}
    if rest := sorted(n for n in dirs if n not in named):
        heading = "job directories the study does not name" if study else "job directories"
        groups.append((heading, rest))
    width = max([4, *(len(str(n)) for _, nums in groups for n in nums)])
    lines, details, states = [_header("directory", width)], [], []
    for heading, nums in groups:
        lines.append(f"  {heading}")
        for num in nums:
            directory = dirs.get(num)
            state = RunState("new") if directory is None else inspect_run(directory)
            states.append(state)
            iterations = _iterations(directory) if directory is not None else None
            iterations = total if iterations is None else iterations
            name = "-" if directory is None else directory.name
            lines.append(_row(str(num), state, iterations, name, width))
            if state.kind in ("failed", "damaged") and state.detail:
                details.append(f"job {num}: {state.detail}")
    counts = Counter(LABELS.get(s.kind, s.kind) for s in states)
    jobs = f"{len(states)} jobs" + (": " + ", ".join(f"{n} {k}" for k, n in counts.items()))
    lines.insert(0, f"search {sweep}: {about}; {jobs if states else 'no jobs yet'}")
    lines += details
    hydra = [
        str(o)
        for o in OmegaConf.select(multirun, "hydra.overrides.hydra") or []
        if str(o).split("=", 1)[0] not in ("hydra.mode", "hydra.sweep.dir")
    ]
    task = [str(o) for o in OmegaConf.select(multirun, "hydra.overrides.task") or []]
    lines.append("the same command continues the search with new trials (an unfinished trial's "
                 "jobs are not resumed):")  # fmt: skip
    args = " ".join(_arg(o) for o in (*task, *hydra))
    lines.append(_command("-m", args, _dir_override("hydra.sweep.dir", sweep)))
    return lines


def run_status(directory: Path) -> list[str]:
    """The status lines of a single run's directory."""
    state = inspect_run(directory)
    overrides_file = directory / ".hydra" / "overrides.yaml"
    overrides = [str(o) for o in OmegaConf.load(overrides_file)] if overrides_file.exists() else []
    lines = [f"run {directory}:", HEADER]
    lines.append(_row("-", state, _iterations(directory), " ".join(_without_resume(overrides))))
    if state.detail and state.kind in ("failed", "damaged"):
        lines.append(f"  {state.detail}")
    if not state.closed and state.kind != "damaged":
        args = " ".join(_arg(o) for o in _without_resume(overrides))
        lines.append("resume it:")
        lines.append(_command(args, "resume=true", _dir_override("hydra.run.dir", directory)))
    return lines


def _load_multirun(path: Path) -> DictConfig:
    """``multirun.yaml``; one that cannot be read is an error line naming it."""
    try:
        multirun = OmegaConf.load(path)
    except Exception as e:  # OSError, a YAML error: either way the file is unusable
        fail(PROG, f"{str(path)!r} cannot be read: {_first_line(e)}")
    if not isinstance(multirun, DictConfig) or "hydra" not in multirun:
        fail(PROG, f"{str(path)!r} is not a sweep's multirun.yaml (no hydra node)")
    return multirun


def main(argv: list[str] | None = None) -> None:
    """Print the status of the directory on the command line; a directory that is neither a run
    nor a sweep is one error line and exit status 2."""
    parser = OneLineParser(
        prog=PROG,
        description=(__doc__ or "").replace("``", ""),
        formatter_class=argparse.RawDescriptionHelpFormatter,  # the paragraphs as written
    )
    parser.add_argument("directory", type=Path, help="a run's, a sweep's or a search's directory")
    args = parser.parse_args(argv)
    directory: Path = args.directory
    if (directory / "multirun.yaml").exists():
        multirun = _load_multirun(directory / "multirun.yaml")
        status = search_status if is_search(multirun) else sweep_status
        try:
            lines = status(directory, multirun)
        except (HydraException, OmegaConfBaseException) as e:  # a sweep it cannot expand
            fail(PROG, f"{str(directory / 'multirun.yaml')!r}: cannot list its jobs: {one_line(e)}")
    elif (directory / ".hydra").is_dir() or (directory / "metrics.mcap").exists():
        lines = run_status(directory)
    else:
        fail(PROG, f"{str(directory)!r} is not a run or sweep directory (no multirun.yaml, .hydra)")
    try:
        print("\n".join(lines))
        sys.stdout.flush()
    except BrokenPipeError:  # piped into head: the reader has what it wanted
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())


if __name__ == "__main__":
    main()
