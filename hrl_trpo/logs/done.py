"""``done.json``: the record that a run ended, written beside its log once the log is closed.

A finished log ends in its summary, footer and magic bytes, and a log that lost them looks like
the log of a killed run, which ``resume=true`` would continue or start over. So the end of a run
is also recorded apart from the log, atomically (:func:`hrl_trpo.logs.files.write_atomic`):
how it ended (``finished`` or ``failed``), its iterations and last counters, and the log's size
and SHA-256 then. A run directory with a ``done.json`` is a run that ended; if its log is not
those bytes any more, the run is damaged (:func:`log_problem`), never resumed or re-run.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from hrl_trpo.logs import DONE_FILE, METRICS_FILE
from hrl_trpo.logs.files import WriteError, write_atomic

FORMAT = "hrl_trpo done"
VERSION = 1
SUMMARY_KEYS = ("env_steps", "episodes", "return_mean", "wall_time")


class DoneError(Exception):
    """A ``done.json`` that cannot be read: the run ended, but its record of it is damaged."""


@dataclass(frozen=True)
class Done:
    """What ``done.json`` says: how the run ended (``finished``/``failed``, with ``detail``),
    its iterations on record, its last counters, and its log's size and SHA-256."""

    ended: str
    iterations: int
    summary: dict[str, float]
    detail: str
    size: int
    sha256: str


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(1 << 20):
            digest.update(chunk)
    return digest.hexdigest()


def write_done(
    directory: Path,
    ended: str,
    iterations: int,
    summary: Mapping[str, float],
    detail: str = "",
) -> Done:
    """Record that the run in ``directory`` ended (``ended``: ``finished`` or ``failed``), its
    closed log as it is now; a counter missing from ``summary`` is NaN. Raises
    :class:`hrl_trpo.logs.files.WriteError` if the log is gone: its run is not recorded as
    ended."""
    log = directory / METRICS_FILE
    counters = {k: float(summary.get(k, math.nan)) for k in SUMMARY_KEYS}
    try:
        done = Done(ended, iterations, counters, detail,
                    log.stat().st_size, _sha256(log))  # fmt: skip
    except FileNotFoundError:
        raise WriteError(log) from None
    record = {
        "format": FORMAT,
        "version": VERSION,
        "ended": done.ended,
        "iterations": done.iterations,
        "summary": {k: v if math.isfinite(v) else None for k, v in done.summary.items()},
        "detail": done.detail,
        "log": {"file": METRICS_FILE, "bytes": done.size, "sha256": done.sha256},
    }
    write_atomic(directory / DONE_FILE, (json.dumps(record, indent=1) + "\n").encode())
    return done


def read_done(directory: Path) -> Done | None:
    """``directory``'s ``done.json``; ``None`` if it has none. Raises :class:`DoneError` for one
    that cannot be read or is not one."""
    path = directory / DONE_FILE
    try:
        record = json.loads(path.read_bytes())
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as e:
        raise DoneError(f"{path}: cannot be read ({type(e).__name__}: {e})") from None
    try:
        if record["format"] != FORMAT or record["version"] != VERSION:
            raise ValueError("another format")
        log = record["log"]
        summary = {k: math.nan if record["summary"][k] is None else float(record["summary"][k])
                   for k in SUMMARY_KEYS}  # fmt: skip
        done = Done(str(record["ended"]), int(record["iterations"]), summary,
                    str(record["detail"]), int(log["bytes"]), str(log["sha256"]))  # fmt: skip
    except (KeyError, TypeError, ValueError) as e:
        raise DoneError(f"{path}: not a record of a run's end ({type(e).__name__}: {e})") from None
    if done.ended not in ("finished", "failed"):
        raise DoneError(f"{path}: says the run ended {done.ended!r}, not finished or failed")
    return done


def log_problem(directory: Path, done: Done) -> str | None:
    """How the log in ``directory`` differs from the one ``done`` recorded, ``None`` if it is
    the same bytes."""
    log = directory / METRICS_FILE
    try:
        size = log.stat().st_size
    except FileNotFoundError:
        return f"{log} is missing"
    except OSError as e:
        return f"{log} cannot be read ({e.strerror})"
    if size != done.size:
        how = "cut short" if size < done.size else "longer"
        return f"{log} is {size} bytes, {done.size} when the run ended: {how}"
    try:
        same = _sha256(log) == done.sha256
    except OSError as e:
        return f"{log} cannot be read ({e.strerror})"
    return None if same else f"{log} is not the bytes it was when the run ended (its SHA-256)"
