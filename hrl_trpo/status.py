"""``python -m hrl_trpo.status DIR``: what a run or sweep directory holds, job by job, and the
command that resumes it.

A sweep's jobs are listed from its ``multirun.yaml`` (the sweep as launched, so jobs that never
started are listed too), each as finished, partial (killed; resumable from its checkpoint, or
from the start without one), failed (a bad value, or its job raised: ``error.txt``), damaged or
never started, with the iterations on record.
"""

from __future__ import annotations

import argparse
import os
import re
import shlex
import sys
from collections import Counter
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from hrl_trpo.checkpoint import RunState, inspect_run
from hrl_trpo.errors import fail

PROG = "hrl_trpo.status"
LABELS = {"new": "never started"}


def sweep_jobs(multirun: DictConfig) -> list[list[str]]:
    """Every job's overrides, in job-number order, as Hydra's basic sweeper expands the sweep
    (its ``hydra.sweeper.params``, then the command line's)."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    params = OmegaConf.select(multirun, "hydra.sweeper.params") or {}
    arguments = [f"{k}={v}" for k, v in params.items()]
    arguments += [str(o) for o in multirun.hydra.overrides.task]
    parsed = OverridesParser.create().parse_overrides(arguments)
    return [job for batch in BasicSweeper.split_arguments(parsed, None) for job in batch]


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


def _row(num: str, state: RunState, total: int | None, job: str) -> str:
    kind = LABELS.get(state.kind, state.kind)
    done = f"{state.iterations}/{total if total is not None else '?'}"
    ckpt = "-" if state.checkpoint is None else str(state.checkpoint)
    return f"  {num:>4}  {kind:<13}  {done:>10}  {ckpt:>10}  {job}"


HEADER = f"  {'job':>4}  {'state':<13}  {'iterations':>10}  {'checkpoint':>10}  overrides"


def sweep_status(sweep: Path) -> list[str]:
    """The status lines of a sweep directory."""
    multirun = OmegaConf.load(sweep / "multirun.yaml")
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


def main(argv: list[str] | None = None) -> None:
    """Print the status of the directory on the command line; a directory that is neither a run
    nor a sweep is one error line and exit status 2."""
    parser = argparse.ArgumentParser(
        prog=PROG,
        description=(__doc__ or "").replace("``", ""),
        formatter_class=argparse.RawDescriptionHelpFormatter,  # the paragraphs as written
    )
    parser.add_argument("directory", type=Path, help="a run's or a sweep's directory")
    args = parser.parse_args(argv)
    directory: Path = args.directory
    if (directory / "multirun.yaml").exists():
        lines = sweep_status(directory)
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
