"""Checkpoints for ``resume=true``, what a run directory holds (:func:`inspect_run`) and whether
a run may continue in it (:func:`check_resume`).

A checkpoint is taken after an iteration (at most every ``checkpoint_interval_s`` seconds) and
holds everything the next iteration depends on: the learner as a whole (parameters, WGPPI's
memory, the hierarchical buffers and option state, its numpy and torch generators), the
recorder's counters and learning curve (each iteration's mean return and env steps, which the
run's ``objective`` is computed from), the random state of each of the run's sub-envs (every
iteration starts each episode with a reset, so nothing else of an env carries over) and how
many log messages the iterations up to it wrote. Resuming copies those messages into a fresh
log (:meth:`hrl_trpo.logs.mcaplog.RunLog.resume`) and plays on from the next iteration, so
what the run writes (its records, summary and ``objective.json``) is what a run never
interrupted writes, timings aside.

It is written atomically (a temporary file, ``fsync``, ``rename``, ``fsync`` of the directory),
after the log it refers to is on disk, and carries a CRC: a kill at any moment leaves the
previous checkpoint or the new one, never a mixture. It is a pickle, so it is only for
directories you trust, like any torch or pickle file.
"""

from __future__ import annotations

import copyreg
import io
import os
import pickle
import struct
import warnings
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from omegaconf import DictConfig, OmegaConf

from hrl_trpo.config import RECORD_FREE, ConfigError, flatten_config, with_schema_defaults
from hrl_trpo.logs import ERROR_FILE, METRICS_FILE

if TYPE_CHECKING:
    import torch

CHECKPOINT_FILE = "checkpoint.pkl"
MAGIC = b"hrl_trpo checkpoint 1\n"
_COUNTS = struct.Struct("<qq")
_HEAD = struct.Struct("<qqI")
"""After the magic bytes: the iteration, the log's message count, and the CRC-32 of those two
and the payload."""


class CheckpointError(Exception):
    """A checkpoint that cannot be read back (damaged, or from another format)."""


@dataclass
class Checkpoint:
    """A run after iteration ``iteration``, whose log then held ``messages`` messages."""

    iteration: int
    messages: int
    learner: Any
    recorder: dict[str, Any]
    env_rngs: list[dict[str, Any]]


def _generator(state: torch.Tensor) -> torch.Generator:
    import torch

    generator = torch.Generator()
    generator.set_state(state)
    return generator


def _reduce_generator(generator: torch.Generator) -> tuple[Any, tuple[torch.Tensor]]:
    return _generator, (generator.get_state(),)


def _dispatch() -> dict[type, Any]:
    """torch's generator has no pickle support of its own: it is pickled as its state. (torch
    is imported here, not above: ``python -m hrl_trpo.status`` reads checkpoints' headers only.)"""
    import torch

    return {**copyreg.dispatch_table, torch.Generator: _reduce_generator}


def save(directory: Path, checkpoint: Checkpoint) -> None:
    """Write ``directory/checkpoint.pkl`` atomically."""
    buf = io.BytesIO()
    pickler = pickle.Pickler(buf, protocol=pickle.HIGHEST_PROTOCOL)
    pickler.dispatch_table = _dispatch()
    pickler.dump(checkpoint)
    payload = buf.getvalue()
    counts = _COUNTS.pack(checkpoint.iteration, checkpoint.messages)
    head = _HEAD.pack(checkpoint.iteration, checkpoint.messages, zlib.crc32(counts + payload))
    path = directory / CHECKPOINT_FILE
    temp = path.with_name(path.name + ".tmp")
    with open(temp, "wb") as f:
        f.write(MAGIC + head + payload)
        f.flush()
        os.fsync(f.fileno())
    os.replace(temp, path)
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)  # the rename itself survives a power cut
    finally:
        os.close(fd)


def peek(directory: Path) -> tuple[int, bytes] | None:
    """The iteration the checkpoint in ``directory`` holds and its verified payload, without
    unpickling it; ``None`` if there is none. Raises :class:`CheckpointError` for a damaged
    one."""
    path = directory / CHECKPOINT_FILE
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return None
    except OSError as e:
        raise CheckpointError(f"{path}: cannot read ({e.strerror})") from None
    n = len(MAGIC) + _HEAD.size
    if not data.startswith(MAGIC) or len(data) < n:
        raise CheckpointError(f"{path}: not a checkpoint of this version (bad magic bytes)")
    iteration, messages, crc = _HEAD.unpack(data[len(MAGIC) : n])
    if zlib.crc32(_COUNTS.pack(iteration, messages) + data[n:]) != crc:
        raise CheckpointError(f"{path}: damaged (its CRC does not match)")
    return iteration, data[n:]


def load(directory: Path) -> Checkpoint | None:
    """The checkpoint in ``directory``, ``None`` if it has none. Raises
    :class:`CheckpointError` for one that fails its CRC or cannot be unpickled."""
    path = directory / CHECKPOINT_FILE
    found = peek(directory)
    if found is None:
        return None
    payload = found[1]
    try:
        checkpoint = pickle.loads(payload)
    except Exception as e:  # a class renamed since, a missing module: it cannot be resumed
        raise CheckpointError(f"{path}: cannot be read back ({type(e).__name__}: {e})") from None
    if not isinstance(checkpoint, Checkpoint):
        raise CheckpointError(f"{path}: holds a {type(checkpoint).__name__}, not a checkpoint")
    return checkpoint


@dataclass(frozen=True)
class RunState:
    """What a run directory holds.

    ``kind``: ``new`` (no log yet), ``finished``, ``failed`` (stopped at a bad value, or its job
    raised: ``error.txt``), ``partial`` (killed: no footer), or ``damaged`` (a finished log that
    fails a checksum, or a damaged checkpoint). ``iterations``: iterations on record;
    ``checkpoint``: the iteration its checkpoint holds (``None``: none); ``config``: the log's
    config attachment (YAML); ``summary``: the last iteration's counters and mean return."""

    kind: str
    iterations: int = 0
    checkpoint: int | None = None
    detail: str = ""
    config: str | None = None
    summary: dict[str, float] | None = None
    closed: bool = False  # the log has its footer: the run ended (finished or failed)


def inspect_run(directory: Path) -> RunState:
    """The :class:`RunState` of ``directory``, read from its log, checkpoint and error file."""
    from hrl_trpo.logs.mcaplog import MAGIC as MCAP_MAGIC
    from hrl_trpo.logs.mcaplog import McapLogError, read_run

    path = directory / METRICS_FILE
    error = directory / ERROR_FILE
    reason = _error_reason(error) if error.exists() else ""
    if not path.exists():
        return RunState("failed" if reason else "new", detail=reason)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            data = read_run(path)
        with open(path, "rb") as f:
            f.seek(max(0, path.stat().st_size - len(MCAP_MAGIC)))
            footer = f.read() == MCAP_MAGIC  # a killed log ends mid-way, never in magic bytes
    except (McapLogError, OSError) as e:
        return RunState("damaged", detail=str(e))
    config = data.attachments.get("config.yaml")
    text = config.decode("utf-8", "replace") if config is not None else None
    it = data.iterations
    summary = None
    if len(it):
        last = it.iloc[-1]
        summary = {k: float(last[k]) for k in ("env_steps", "episodes", "return_mean", "wall_time")}
    state = {"iterations": len(it), "config": text, "summary": summary, "closed": footer}
    if footer:
        if data.salvaged:
            return RunState("damaged", detail=data.problem or "", **state)
        faults = data.tables.get("/fault")
        if faults is not None and len(faults) and (faults["action"] == "failed").any():
            last = faults[faults["action"] == "failed"].iloc[-1]
            why = f"iteration {int(last['iteration'])}: bad value in an episode: {last['detail']}"
            return RunState("failed", detail=why, **state)
        return RunState("finished", **state)
    try:
        found = peek(directory)
    except CheckpointError as e:
        return RunState("damaged", detail=str(e), **state)
    at = None if found is None else found[0]
    detail = reason or (data.problem or "")
    return RunState("failed" if reason else "partial", checkpoint=at, detail=detail, **state)


def check_resume(cfg: DictConfig, out_dir: Path) -> RunState | None:
    """What ``resume=true`` would continue in ``out_dir`` (``None``: no log, a fresh start),
    touching nothing. Raises :class:`ConfigError` for a run of another config, or a damaged
    one."""
    if not (out_dir / METRICS_FILE).exists():
        return None
    state = inspect_run(out_dir)
    _check_same_config(cfg, state.config, out_dir)
    if state.kind == "damaged":
        raise ConfigError(
            f"resume=true: the run in {str(out_dir)!r} is damaged ({state.detail}); move it "
            "away to run it again"
        )
    return state


def _check_same_config(cfg: DictConfig, logged: str | None, out_dir: Path) -> None:
    """Refuse to continue a run under another config than its own (keys of
    :data:`RECORD_FREE` aside; a key added since the run was logged must be at its default)."""
    if logged is None:
        return
    import yaml

    then = flatten_config(with_schema_defaults(yaml.safe_load(logged) or {}))
    now = flatten_config(OmegaConf.to_container(cfg, resolve=True))
    for key in sorted(then.keys() | now.keys()):
        if key not in RECORD_FREE and then.get(key) != now.get(key):
            raise ConfigError(
                f"resume=true: {str(out_dir)!r} holds a run of another config ({key}="
                f"{then.get(key)!r} there, {now.get(key)!r} now): resume it with its own command"
            )


def _error_reason(path: Path) -> str:
    """The last line of a job's traceback (``error.txt``): the exception and its message."""
    try:
        lines = [line for line in path.read_text("utf-8", "replace").splitlines() if line.strip()]
    except OSError:
        return "error.txt cannot be read"
    return lines[-1].strip() if lines else "failed (empty error.txt)"
