"""``hrl-trpo-export tensorboard DIR... [--out OUT]``: TensorBoard event files for every run
found under the directories, so runs and sweeps open in ``tensorboard --logdir OUT``.

One event-file directory per run, named by the run's path relative to the directories given;
one scalar per numeric ``/iteration`` column, at x = the run's env steps; the run's config and
overrides as text and as hparams. It needs the ``[tensorboard]`` extra. Bad input (no run,
an ``--out`` that cannot be written, only runs with nothing to export) is one line and exit
status 2, with nothing written.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hrl_trpo.app.errors import OneLineParser, fail
from hrl_trpo.report.config import ReportError
from hrl_trpo.report.load import RunFile, discover, read_one

PROG = "hrl-trpo-export"
DEFAULT_OUT = Path("reports", "tensorboard")
STEP = "env_steps"
NOT_SCALARS = ("iteration", STEP)
"""``/iteration`` columns that are the x axes, not scalars of their own."""
EVENTS_PREFIX = "events.out.tfevents."


@dataclass(frozen=True)
class Export:
    """One run to export: where it is and the event directory it is written to."""

    run_dir: Path
    event_dir: Path


def scalar_columns(iterations: Any) -> list[str]:
    """The ``/iteration`` columns exported as scalars: every numeric or boolean one but the x
    axes (list-valued columns are already one float column per entry)."""
    from pandas.api.types import is_bool_dtype, is_numeric_dtype

    return [
        c
        for c in iterations.columns
        if c not in NOT_SCALARS
        and (is_numeric_dtype(iterations[c]) or is_bool_dtype(iterations[c]))
    ]


def plan(dirs: Sequence[str | Path], out: str | Path) -> list[Export]:
    """Each run under ``dirs`` with its event directory under ``out``, named by its path
    relative to the deepest directory holding every ``dir`` (a run given alone: its own name).
    Raises :class:`ReportError` for a missing directory, no runs, or an event directory that
    would lie inside a run."""
    runs = discover(dirs)
    base = Path(os.path.commonpath([Path(d).resolve() for d in dirs]))
    if base in runs:
        base = base.parent
    out = Path(out).resolve()
    check_writable(out)
    exports = [Export(r, out / r.relative_to(base)) for r in runs]
    for e in exports:
        for r in runs:
            if e.event_dir == r or e.event_dir.is_relative_to(r):
                raise ReportError(
                    f"--out {str(out)!r} would write event files inside the run {str(r)!r}: "
                    "choose a directory outside the runs"
                )
    return exports


def check_writable(out: Path) -> None:
    """Raise :class:`ReportError` unless ``out`` is a directory, or can be made one, that this
    process may write in: its nearest existing ancestor is a directory it may write."""
    if out.exists() and not out.is_dir():
        raise ReportError(f"--out {str(out)!r} is a file, not a directory")
    existing = next(p for p in (out, *out.parents) if p.exists())
    if not existing.is_dir():
        raise ReportError(f"--out {str(out)!r} cannot be made: {str(existing)!r} is a file")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise ReportError(f"--out {str(out)!r} cannot be written: {str(existing)!r} is read-only")


def _config_text(run: RunFile) -> str:
    """The run's overrides and resolved config as markdown, for TensorBoard's text tab."""
    overrides = " ".join(run.overrides) or "(none)"
    config = json.dumps(run.config, indent=2, sort_keys=True, default=str)
    indented = "\n".join(f"    {line}" for line in config.splitlines())
    return f"overrides: `{overrides}`\n\n{indented}"


def _hparams(run: RunFile) -> dict[str, Any]:
    """The run's flat config as TensorBoard hparams (numbers, booleans and strings only)."""
    from hrl_trpo.config import flatten_config

    flat = flatten_config(run.config)
    return {
        k: v if isinstance(v, int | float | bool | str) else str(v)
        for k, v in flat.items()
        if v is not None
    }


def write_run(run: RunFile, event_dir: Path) -> int:
    """Write one run's event file into ``event_dir`` (its earlier event files replaced): each
    scalar column at x = env steps, the config as text and hparams; the scalars written."""
    from torch.utils.tensorboard import SummaryWriter
    from torch.utils.tensorboard.summary import hparams

    it = run.iterations
    assert it is not None
    event_dir.mkdir(parents=True, exist_ok=True)
    for old in event_dir.glob(f"{EVENTS_PREFIX}*"):
        old.unlink()
    columns = scalar_columns(it)
    steps = it[STEP].astype("int64").tolist()
    with SummaryWriter(log_dir=str(event_dir)) as writer:
        for column in columns:
            values = it[column].astype(float).tolist()
            for step, value in zip(steps, values, strict=True):
                writer.add_scalar(column, value, step)
        writer.add_text("config", _config_text(run), 0)
        experiment, start, end = hparams(_hparams(run), {"return_mean": float("nan")})
        for summary in (experiment, start, end):
            writer.file_writer.add_summary(summary)
    return len(columns) * len(steps)


def export_tensorboard(dirs: Sequence[str | Path], out: str | Path) -> list[str]:
    """Export every run under ``dirs`` to ``out``; one line per run (written, or skipped with
    why: a run with no readable ``/iteration`` record has nothing to plot)."""
    exports = plan(dirs, out)
    lines = []
    for e in exports:
        run = read_one(e.run_dir)
        if run.iterations is None or STEP not in run.iterations:
            lines.append(f"skipped {e.run_dir}: {run.reason or 'no env_steps column'}")
            continue
        n = write_run(run, e.event_dir)
        lines.append(f"{e.event_dir}: {n} scalars from {e.run_dir}")
    return lines


def _parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog=PROG,
        description="Export runs' logs (metrics.mcap) to other tools' formats.",
    )
    sub = parser.add_subparsers(dest="format", required=True, metavar="FORMAT")
    tb = sub.add_parser(
        "tensorboard",
        help="TensorBoard event files, one directory per run (needs the [tensorboard] extra)",
        description="TensorBoard event files for every run under DIR...: one directory per run "
        "(its path relative to DIR), one scalar per numeric /iteration column at x = env steps, "
        "the config as text and hparams. Then: tensorboard --logdir OUT",
    )
    tb.add_argument("dirs", nargs="+", metavar="DIR", help="sweep or run directories (or parents)")
    tb.add_argument(
        "--out", default=str(DEFAULT_OUT), help=f"where the event files go (default {DEFAULT_OUT})"
    )
    return parser


def main(argv: Sequence[str] | None = None) -> None:
    """The console script ``hrl-trpo-export`` (``python -m hrl_trpo.report.export``)."""
    args = _parser().parse_args(argv)
    try:
        import torch.utils.tensorboard  # noqa: F401
    except ImportError:
        fail(PROG, "TensorBoard is not installed: pip install 'hrl_trpo[tensorboard]'")
    try:
        lines = export_tensorboard(args.dirs, args.out)
    except ReportError as e:
        fail(PROG, str(e))
    print("\n".join(lines))
    written = sum(1 for line in lines if not line.startswith("skipped "))
    if not written:
        fail(PROG, f"no run under {' '.join(args.dirs)} has an /iteration record to export")
    print(f"{written} runs exported -> {args.out}: tensorboard --logdir {args.out}")


if __name__ == "__main__":
    main(sys.argv[1:])
