"""MCAP run logs: one JSON-schema channel per record kind, flushed after every iteration.

The files open in Foxglove (``jsonschema`` schemas, ``json`` messages, ns timestamps). A killed
run leaves a file without a footer; :func:`read_run` salvages it up to its last complete chunk
and says so.
"""

from __future__ import annotations

import io
import json
import math
import time
import warnings
from collections import defaultdict
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd
import yaml
from mcap.exceptions import EndOfFile
from mcap.records import Attachment, Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

MAGIC = b"\x89MCAP0\r\n"
ITERATION, EPISODE = "/iteration", "/episode"


class McapLogError(Exception):
    """A run log that cannot be read at all."""


def _json_type(value: Any) -> str | list[str]:
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, int):
        return "integer"
    if isinstance(value, float):
        return ["number", "null"]
    if isinstance(value, str):
        return "string"
    if isinstance(value, list | tuple):
        return "array"
    raise TypeError(f"cannot log value {value!r} of type {type(value).__name__}")


def _clean(value: Any) -> Any:
    """JSON has no NaN/inf: non-finite floats become null (NaN again when read back)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    return value


class RunLog:
    """Append-only log of one run. Use as a context manager; call :meth:`flush` per iteration."""

    def __init__(self, path: str | Path, metadata: Mapping[str, str], config_yaml: str) -> None:
        self.path = Path(path)
        self._file = open(self.path, "xb")  # noqa: SIM115 - closed in close(); never overwrite a log
        self._writer = Writer(self._file, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="hrl_trpo")
        self._channels: dict[str, int] = {}
        now = time.time_ns()
        self._writer.add_metadata("run", {k: str(v) for k, v in metadata.items()})
        self._writer.add_attachment(
            now, now, "config.yaml", "application/yaml", config_yaml.encode("utf-8")
        )
        self._writer.flush()

    def _channel(self, topic: str, record: Mapping[str, Any]) -> int:
        if topic not in self._channels:
            schema = {
                "title": topic.strip("/"),
                "type": "object",
                "properties": {k: {"type": _json_type(v)} for k, v in record.items()},
            }
            schema_id = self._writer.register_schema(
                name=topic.strip("/"), encoding="jsonschema", data=json.dumps(schema).encode()
            )
            self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding="json", schema_id=schema_id
            )
        return self._channels[topic]

    def write(self, topic: str, record: Mapping[str, Any]) -> None:
        channel = self._channel(topic, record)
        data = json.dumps({k: _clean(v) for k, v in record.items()}, allow_nan=False).encode()
        now = time.time_ns()
        self._writer.add_message(channel, log_time=now, data=data, publish_time=now)

    def flush(self) -> None:
        """Close the current chunk and push it to disk: a kill after this loses nothing."""
        self._writer.flush()

    def close(self) -> None:
        if not self._file.closed:
            self._writer.finish()
            self._file.close()

    def __enter__(self) -> RunLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass
class RunData:
    """Everything one ``metrics.mcap`` holds, as pandas tables keyed by topic."""

    path: Path
    tables: dict[str, pd.DataFrame]
    metadata: dict[str, dict[str, str]]
    attachments: dict[str, bytes] = field(default_factory=dict)
    salvaged: bool = False
    problem: str | None = None

    @property
    def iterations(self) -> pd.DataFrame:
        return self.tables.get(ITERATION, pd.DataFrame())

    @property
    def episodes(self) -> pd.DataFrame:
        return self.tables.get(EPISODE, pd.DataFrame())

    @property
    def config(self) -> dict[str, Any]:
        raw = self.attachments.get("config.yaml")
        return yaml.safe_load(raw) if raw else {}


def read_run(path: str | Path) -> RunData:
    """Read a run log; a file with no footer is salvaged up to its last complete iteration.

    Raises :class:`McapLogError` for a file that is missing or is not MCAP at all.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise McapLogError(f"{path}: cannot read ({e.strerror})") from e
    if not data.startswith(MAGIC):
        raise McapLogError(f"{path}: not an MCAP file (bad magic bytes)")

    numbers: dict[int, list[str]] = {}
    topics: dict[int, str] = {}
    floats: dict[str, list[str]] = {}
    rows: dict[str, list[dict[str, Any]]] = defaultdict(list)
    metadata: dict[str, dict[str, str]] = {}
    attachments: dict[str, bytes] = {}
    footer = False
    problem = None
    try:
        for record in StreamReader(io.BytesIO(data), validate_crcs=True).records:
            if isinstance(record, Schema):
                numbers[record.id] = _number_fields(record.data)
            elif isinstance(record, Channel):
                topics[record.id] = record.topic
                floats[record.topic] = numbers.get(record.schema_id, [])
            elif isinstance(record, Message):
                rows[topics[record.channel_id]].append(json.loads(record.data))
            elif isinstance(record, Metadata):
                metadata[record.name] = dict(record.metadata)
            elif isinstance(record, Attachment):
                attachments[record.name] = bytes(record.data)
            elif isinstance(record, Footer):
                footer = True
    except EndOfFile:
        problem = "no footer: the file ends early (the run was killed or is still running)"
    except Exception as e:  # any damage past the last good chunk: keep what was read before it
        problem = f"damaged after the last complete chunk ({type(e).__name__}: {e})"
    if not footer and problem is None:
        problem = "no footer (the run was killed or is still running)"

    tables = {topic: _table(r, floats.get(topic, [])) for topic, r in rows.items()}
    salvaged = problem is not None
    if salvaged:
        _trim_to_last_iteration(tables)
        n = len(tables.get(ITERATION, ()))
        warnings.warn(f"{path}: salvaged {n} iterations; {problem}", stacklevel=2)
    return RunData(path, tables, metadata, attachments, salvaged, problem)


def _number_fields(schema_data: bytes) -> list[str]:
    """Fields the writer declared as numbers (see :func:`_json_type`); their nulls are NaN."""
    properties = json.loads(schema_data).get("properties", {})
    return [k for k, p in properties.items() if p.get("type") == _json_type(0.0)]


def _table(rows: list[dict[str, Any]], floats: list[str]) -> pd.DataFrame:
    """Rows as a DataFrame; number columns are float64 even when every value was NaN (null)."""
    df = pd.DataFrame(rows)
    return df.astype({k: "float64" for k in floats if k in df})


def _trim_to_last_iteration(tables: dict[str, pd.DataFrame]) -> None:
    """Drop records of an iteration whose ``/iteration`` record did not make it to disk."""
    it = tables.get(ITERATION)
    last = int(it["iteration"].max()) if it is not None and len(it) else -1
    for topic, df in tables.items():
        if topic != ITERATION and "iteration" in df:
            tables[topic] = df[df["iteration"] <= last].reset_index(drop=True)
