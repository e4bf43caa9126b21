"""MCAP run logs: one JSON-schema channel per record kind, flushed after every iteration.

The files open in Foxglove (``jsonschema`` schemas, ``json`` messages, ns timestamps). Every
iteration's records go to disk as one chunk with its CRC, so a killed run (no footer) is
salvaged by :func:`read_run` up to its last complete iteration, saying so, and a damaged chunk
is found by its checksum. A write that fails (a full disk) is cut off, so the file is left as
it was after its last whole iteration (a killed run's log, which ``resume=true`` continues), and
a log deleted or replaced while its run writes it stops the run: both as one line naming the
file (:class:`hrl_trpo.logs.files.WriteError`). A run that finishes also attaches each topic's
table as Parquet (``<topic>.parquet``): the messages stay the record Foxglove and salvage read,
and the attachments let a report load a finished run in milliseconds instead of parsing every
message.

Every byte is verifiable. A finished file carries the CRC of its data section (every record
before the summary) and of its summary and footer; every attachment (the config, the run's
metadata again as ``metadata.json``, the tables) carries its own CRC, which :func:`read_run`
checks (the mcap library does not), and the metadata record, which has none, must equal its
copy. Any mismatch makes the run ``salvaged`` with the reason, never silently read.

Arrow runs single-threaded here (``use_threads=False``; pandas' ``read_parquet`` would start
Arrow's thread pools even so). The tables are a few hundred rows, and a process whose Arrow
thread pool is alive at exit can abort after its work is done ("terminate called without an
active exception", exit -6), as ``python -m hrl_trpo.sweeps.status`` once did in CI.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import struct
import time
import warnings
import zlib
from collections import defaultdict
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pyarrow as pa
import pyarrow.json as pa_json
import pyarrow.parquet as pq
from mcap.exceptions import EndOfFile
from mcap.reader import SeekingReader
from mcap.records import Attachment, Channel, DataEnd, Footer, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, StreamReader
from mcap.writer import CompressionType, Writer

from hrl_trpo.logs.files import WriteError, set_aside
from hrl_trpo.shared import EPISODE, ITERATION

if TYPE_CHECKING:  # pandas is the reader's: a run writes its tables with pyarrow alone
    import pandas as pd

MAGIC = b"\x89MCAP0\r\n"
PARQUET = "application/vnd.apache.parquet"
METADATA_COPY = "metadata.json"
"""The run's metadata as an attachment: the metadata record has no CRC, its copy does."""
ATTACHMENT_OPCODE, FOOTER_OPCODE, DATA_END_OPCODE = 0x09, 0x02, 0x0F
FOOTER_LENGTH = 1 + 8 + 8 + 8 + 4  # opcode, record length, summary start, offsets start, CRC
DATA_END_HEAD = bytes([DATA_END_OPCODE]) + (4).to_bytes(8, "little")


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


_STRICT_JSON = json.JSONEncoder(allow_nan=False)
"""``json.dumps(..., allow_nan=False)``'s encoder, made once: a record of finite numbers is
encoded as it is; one with a NaN or infinity raises ``ValueError`` and is :func:`_clean`-ed."""


def _clean(value: Any) -> Any:
    """JSON has no NaN/inf: non-finite floats become null (NaN again when read back)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    return value


class _Sink:
    """A log's file written straight to the OS, with no buffer of its own: after a write that
    failed the file can be cut back (:meth:`cut`) to a known end, and no buffer left behind
    writes more when the file is closed."""

    def __init__(self, file: Path) -> None:
        self.fd = os.open(file, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)  # never overwrite
        self.position = 0
        self.closed = False

    def write(self, data: bytes | memoryview) -> int:
        view = memoryview(data)
        while view:
            written = os.write(self.fd, view)
            self.position += written
            view = view[written:]
        return len(data)

    def tell(self) -> int:
        return self.position

    def flush(self) -> None:
        """Nothing is buffered here: every write is already the OS's."""

    def cut(self, size: int) -> None:
        """Drop what was written after ``size`` bytes (best effort: truncating frees space)."""
        with contextlib.suppress(OSError):
            os.ftruncate(self.fd, size)
            self.position = size

    def same_file(self, path: Path) -> bool:
        """Whether ``path`` still names this file (not deleted, not replaced)."""
        try:
            named = os.stat(path)
        except FileNotFoundError:
            return False
        mine = os.fstat(self.fd)
        return (named.st_dev, named.st_ino) == (mine.st_dev, mine.st_ino)

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            with contextlib.suppress(OSError):  # nothing is buffered: nothing is lost
                os.close(self.fd)

    def __del__(self) -> None:  # a log left open by a run that stopped (its group's error)
        if not getattr(self, "closed", True):
            self.close()


class RunLog:
    """Append-only log of one run. Use as a context manager; call :meth:`flush` per iteration."""

    def __init__(
        self,
        path: str | Path,
        metadata: Mapping[str, str],
        config_yaml: str,
        overrides: Sequence[str] | None = None,
    ) -> None:
        path = Path(path)
        try:
            self._open(path, path)
        except FileExistsError:
            raise  # never overwrite a log, or anything else
        except OSError as e:
            raise WriteError(path, e) from e
        now = time.time_ns()
        run = {k: str(v) for k, v in metadata.items()}
        try:
            with self._writing():
                self._writer.add_metadata("run", run)
                self._writer.add_attachment(
                    now, now, METADATA_COPY, "application/json", json.dumps({"run": run}).encode()
                )
                self._writer.add_attachment(
                    now, now, "config.yaml", "application/yaml", config_yaml.encode("utf-8")
                )
                if overrides is not None:  # the command line's, as Hydra's .hydra/overrides.yaml
                    text = json.dumps(list(overrides))  # JSON is YAML: one flow list, quoted
                    self._writer.add_attachment(
                        now, now, "overrides.yaml", "application/yaml", text.encode("utf-8")
                    )
                self._writer.flush()
        except WriteError:
            self._sink.close()
            path.unlink(missing_ok=True)  # our own file, begun just now: it holds no record
            raise

    def _open(self, path: Path, file: Path) -> None:
        """Start an empty MCAP file at ``file`` (new: never overwrite), the log of ``path``."""
        self.path = path
        self._sink = _Sink(file)  # closed in close() or abandon(); never overwrites a log
        self._watch = file == path  # whether path must still name it (not while resuming)
        self._failed: WriteError | None = None
        self._whole = 0  # the file's size after its last whole write (flush)
        self._writer = Writer(
            self._sink,  # type: ignore[arg-type]  # what the writer uses of a file
            use_chunking=True,  # flush() closes a chunk: one CRC-checked chunk per iteration
            compression=CompressionType.NONE,
            enable_crcs=True,
            enable_data_crcs=True,
        )
        self._writer.start(profile="", library="hrl_trpo")
        self._channels: dict[str, int] = {}
        self._rows: dict[str, list[bytes]] = defaultdict(list)  # each message's JSON
        self._keys: dict[str, dict[str, None]] = defaultdict(dict)  # fields in order of appearance
        self._numbers: dict[str, list[str]] = {}
        self.messages = 0
        """Messages written so far (a checkpoint says how many of them it covers)."""

    @classmethod
    def resume(cls, path: str | Path, messages: int) -> RunLog:
        """The killed log at ``path`` continued: its metadata, attachments and first
        ``messages`` messages (those a checkpoint covers) copied, one chunk per iteration as
        written, into a new file that then replaces it atomically (the file it continues is
        kept, :func:`hrl_trpo.logs.files.set_aside`); later messages (an unfinished iteration)
        are dropped. Raises :class:`McapLogError` if the file holds fewer intact
        messages, or has a footer (a finished run is never continued)."""
        path = Path(path)
        head, kept, schemas, channels = _continued(path, messages)
        log = cls.__new__(cls)
        temp = path.with_name(path.name + ".resuming")
        temp.unlink(missing_ok=True)  # a resume killed before its rename
        try:
            log._open(path, temp)
            with log._writing():
                log._copy(head, kept, schemas, channels)
            log.sync()
        except (OSError, WriteError) as e:
            if hasattr(log, "_sink"):
                log._sink.close()
            temp.unlink(missing_ok=True)  # our own copy, cut short: the log is untouched
            raise e if isinstance(e, WriteError) else WriteError(path, e) from e
        set_aside(path, keep=True)  # the log it continues is kept, as metrics.mcap.replaced-<n>
        os.replace(temp, path)
        log._watch = True  # path names it now
        return log

    def _copy(
        self,
        head: list[Metadata | Attachment],
        kept: list[Message],
        schemas: dict[int, Schema],
        channels: dict[int, Channel],
    ) -> None:
        """A killed log's metadata, attachments and messages written again (:meth:`resume`)."""
        log = self
        for record in head:
            if isinstance(record, Metadata):
                log._writer.add_metadata(record.name, dict(record.metadata))
            else:
                log._writer.add_attachment(
                    record.log_time, record.create_time, record.name, record.media_type,
                    bytes(record.data),
                )  # fmt: skip
        log._writer.flush()
        ids: dict[int, int] = {}  # old channel id -> new
        for message in kept:
            channel = channels[message.channel_id]
            if message.channel_id not in ids:
                schema = schemas[channel.schema_id]
                schema_id = log._writer.register_schema(schema.name, schema.encoding, schema.data)
                log._numbers[channel.topic] = _number_fields(schema.data)
                ids[message.channel_id] = log._channels[channel.topic] = (
                    log._writer.register_channel(channel.topic, channel.message_encoding, schema_id)
                )
            raw = bytes(message.data)
            log._add(channel.topic, ids[message.channel_id], raw, json.loads(raw), message.log_time)
            if channel.topic == ITERATION:
                log._writer.flush()

    def _channel(self, topic: str, record: Mapping[str, Any]) -> int:
        if topic not in self._channels:
            schema = {
                "title": topic.strip("/"),
                "type": "object",
                "properties": {k: {"type": _json_type(v)} for k, v in record.items()},
            }
            schema_data = json.dumps(schema).encode()
            schema_id = self._writer.register_schema(
                name=topic.strip("/"), encoding="jsonschema", data=schema_data
            )
            self._numbers[topic] = _number_fields(schema_data)
            self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding="json", schema_id=schema_id
            )
        return self._channels[topic]

    def write(self, topic: str, record: Mapping[str, Any]) -> None:
        with self._writing():  # a full chunk goes to the file here
            channel = self._channel(topic, record)
            record = record if isinstance(record, dict) else dict(record)
            try:
                data = _STRICT_JSON.encode(record)  # most records: every number finite
            except ValueError:
                record = {k: _clean(v) for k, v in record.items()}
                data = _STRICT_JSON.encode(record)
            self._add(topic, channel, data.encode(), record, time.time_ns())

    @contextlib.contextmanager
    def _writing(self) -> Iterator[None]:
        """Writes to the file: once one fails (:class:`WriteError`), the file is cut back to its
        end after its last whole write and nothing more is written to it."""
        if self._failed is not None:
            raise self._failed
        try:
            yield
        except OSError as e:
            self._sink.cut(self._whole)
            self._failed = WriteError(self.path, e)
            raise self._failed from e

    def _check_in_place(self) -> None:
        """Raise :class:`WriteError` if ``path`` no longer names the file written (deleted or
        replaced): its records would go nowhere, and its run must not look finished."""
        if self._watch and not self._sink.same_file(self.path):
            self._failed = WriteError(self.path)
            raise self._failed

    def _add(self, topic: str, channel: int, data: bytes, fields: Mapping, now: int) -> None:
        self._rows[topic].append(data)
        self._keys[topic].update(dict.fromkeys(fields))
        self._writer.add_message(channel, log_time=now, data=data, publish_time=now)
        self.messages += 1

    def flush(self) -> None:
        """Push everything written so far to the OS: a kill after this loses none of it.
        Raises :class:`WriteError` if it cannot be written, or the file is not at ``path``."""
        with self._writing():
            self._writer.flush()
        self._whole = self._sink.position
        self._check_in_place()

    def sync(self) -> None:
        """:meth:`flush`, and ask the OS to put it on the disk (``fsync``): a power cut after
        this loses none of it (a checkpoint, which refers to the log, comes after)."""
        self.flush()
        with self._writing():
            os.fsync(self._sink.fd)

    def close(self) -> None:
        """Attach every topic's table as Parquet, then write the summary and footer. One that
        cannot be written (:class:`WriteError`) leaves the log as a killed run's, and a log
        that is no longer at ``path`` is not finished."""
        if self._sink.closed:
            return
        if self._failed is not None:
            self.abandon()
            raise self._failed
        try:
            self._check_in_place()
            with self._writing():
                now = time.time_ns()
                for topic, rows in self._rows.items():
                    table = _arrow_table(rows, self._numbers[topic]).select(list(self._keys[topic]))
                    buf = io.BytesIO()
                    pq.write_table(table, buf)
                    name = _parquet_name(topic)
                    self._writer.add_attachment(now, now, name, PARQUET, buf.getvalue())
                self._writer.finish()
            self._check_in_place()
        finally:
            self._sink.close()

    def abandon(self) -> None:
        """Close the file as a killed run leaves it (no tables, no footer): for a run stopped
        from outside (Ctrl-C, SIGTERM) or by a write that failed, which :func:`read_run` then
        reads as salvaged, its iterations kept and the one in progress dropped."""
        self._sink.close()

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
        return self._table(ITERATION)

    @property
    def episodes(self) -> pd.DataFrame:
        return self._table(EPISODE)

    def _table(self, topic: str) -> pd.DataFrame:
        import pandas as pd

        return self.tables.get(topic, pd.DataFrame())

    @property
    def config(self) -> dict[str, Any]:
        import yaml

        raw = self.attachments.get("config.yaml")
        return yaml.safe_load(raw) if raw else {}

    @property
    def overrides(self) -> list[str] | None:
        """The command line's overrides, if the run attached them."""
        raw = self.attachments.get("overrides.yaml")
        return [str(o) for o in json.loads(raw)] if raw else None


def _continued(
    path: Path, messages: int
) -> tuple[list[Metadata | Attachment], list[Message], dict[int, Schema], dict[int, Channel]]:
    """What :meth:`RunLog.resume` copies of the killed log at ``path``: the records before its
    first message, its first ``messages`` intact messages, its schemas and channels. Raises
    :class:`McapLogError` if it holds fewer, or has a footer (a finished run)."""
    try:
        data = path.read_bytes()
    except OSError as e:
        raise McapLogError(f"{path}: cannot read ({e.strerror})") from e
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    head: list[Metadata | Attachment] = []  # what precedes the first message
    kept: list[Message] = []
    try:
        for record in StreamReader(io.BytesIO(data), validate_crcs=True).records:
            if isinstance(record, Footer):
                raise McapLogError(f"{path}: the run finished; it cannot be continued")
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Metadata | Attachment) and not kept:
                head.append(record)
            elif isinstance(record, Message) and len(kept) < messages:
                kept.append(record)
    except McapLogError:
        raise
    except Exception:  # the end of a killed file, or damage: what was read before it counts
        pass
    if len(kept) < messages:
        raise McapLogError(
            f"{path}: holds {len(kept)} intact messages, its checkpoint covers {messages}: "
            "the log is damaged"
        )
    return head, kept, schemas, channels


def check_continues(path: str | Path, messages: int) -> None:
    """Raise :class:`McapLogError` unless :meth:`RunLog.resume` can continue the log at
    ``path`` from a checkpoint covering ``messages`` messages; reads it, writes nothing."""
    _continued(Path(path), messages)


def read_run(path: str | Path) -> RunData:
    """Read a run log. A finished file whose checksums all pass is read from its tables; any
    other (killed: no footer; or failing a check: a CRC, a record that cannot be what it says)
    is salvaged record by record up to its last complete iteration, with the reason.

    Raises :class:`McapLogError` for a file that is missing or is not MCAP at all.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise McapLogError(f"{path}: cannot read ({e.strerror})") from e
    if not data.startswith(MAGIC):
        raise McapLogError(f"{path}: not an MCAP file (bad magic bytes)")
    problem = None
    intact = data.endswith(MAGIC) and (problem := checksum_problem(data)) is None
    finished = _read_finished(path, data) if intact else None
    return finished if finished is not None else _read_stream(path, data, problem)


def checksum_problem(data: bytes) -> str | None:
    """Why a file with a footer fails its checksums (the summary and footer's CRC, the data
    section's CRC, each attachment's CRC), or ``None`` if it passes them all."""
    end = len(data) - len(MAGIC)
    footer = end - FOOTER_LENGTH
    if footer < len(MAGIC) or data[footer] != FOOTER_OPCODE:
        return "damaged footer"
    if data[footer + 1 : footer + 9] != (FOOTER_LENGTH - 9).to_bytes(8, "little"):
        return "damaged footer"
    summary_start, _, summary_crc = struct.unpack_from("<QQI", data, footer + 9)
    start = summary_start or footer
    if not len(MAGIC) <= start <= footer:
        return "damaged footer"
    if summary_crc and zlib.crc32(data[start : footer + FOOTER_LENGTH - 4]) != summary_crc:
        return "the summary or the footer fails its CRC"
    data_end = start - 13  # opcode, length 4, CRC: covered by no CRC, so checked as bytes
    if data_end < len(MAGIC) or data[data_end : data_end + 9] != DATA_END_HEAD:
        return "damaged data-section end"
    (data_crc,) = struct.unpack_from("<I", data, data_end + 9)
    if data_crc and zlib.crc32(data[:data_end]) != data_crc:
        return "the data section fails its CRC"
    return None


CHUNK_OPCODE = 0x06


def closing_began(data: bytes) -> bool:
    """Whether a log without its footer holds what only closing it writes: an attachment after
    its first chunk (the tables, :meth:`RunLog.close`), even one cut short, or a data end. A
    killed run's log never does, so such a log is a finished one that lost its end."""
    pos, chunks = len(MAGIC), False
    while pos + 9 <= len(data):
        opcode, length = data[pos], int.from_bytes(data[pos + 1 : pos + 9], "little")
        if opcode == DATA_END_OPCODE or (opcode == ATTACHMENT_OPCODE and chunks):
            return True
        if opcode not in DATA_OPCODES:
            return False
        chunks |= opcode == CHUNK_OPCODE
        pos += 9 + length
    return False


DATA_OPCODES = frozenset({0x01, 0x03, 0x04, 0x05, 0x06, 0x07, 0x09, 0x0C, 0x0F})
"""The records an MCAP data section may hold (header, schemas, channels, messages, chunks and
their message indexes, attachments, metadata, data end). MCAP readers skip records of unknown
type and stop at a footer, so a flipped opcode could silently drop a whole chunk, or all that
follows it: :func:`scan_records` calls such a record damage."""

MESSAGE_INDEX_OPCODE = 0x07


@dataclass(frozen=True)
class Scan:
    """What a walk over the data section's records found: the offset of the first record that
    cannot be what it says it is (``None`` if none), and the attachments failing their CRC."""

    bad_record: int | None
    damaged: list[str]


def scan_records(data: bytes) -> Scan:
    """Walk the data section record by record, stopping quietly at a record cut short (a killed
    run's end): a record of a type the data section never holds, a footer before the file's
    end, a data end or message index whose length does not fit its layout, and attachments
    whose CRC does not match their bytes (the mcap library skips that check)."""
    damaged, pos = [], len(MAGIC)
    while pos + 9 <= len(data):
        opcode, length = data[pos], int.from_bytes(data[pos + 1 : pos + 9], "little")
        end = pos + 9 + length
        if opcode == FOOTER_OPCODE and pos == len(data) - len(MAGIC) - FOOTER_LENGTH:
            break
        if end > len(data):
            break
        if opcode not in DATA_OPCODES or not _fits(data, pos, opcode, length):
            return Scan(pos, damaged)
        if opcode == DATA_END_OPCODE:
            break
        if opcode == ATTACHMENT_OPCODE:
            (stored,) = struct.unpack_from("<I", data, end - 4)
            if stored and zlib.crc32(data[pos + 9 : end - 4]) != stored:
                damaged.append(_attachment_name(data, pos))
        pos = end
    return Scan(None, damaged)


def _fits(data: bytes, pos: int, opcode: int, length: int) -> bool:
    """Whether a record's length fits its type's layout (for the types where it is fixed)."""
    if opcode == DATA_END_OPCODE:
        return length == 4
    if opcode == MESSAGE_INDEX_OPCODE:  # channel id u16, then an array of (u64, u64) pairs
        return length >= 6 and length == 6 + int.from_bytes(data[pos + 11 : pos + 15], "little")
    if opcode == ATTACHMENT_OPCODE:
        return length >= 4
    return True


def _attachment_name(data: bytes, pos: int) -> str:
    """An attachment record's name, or its offset if the name itself is unreadable."""
    try:
        (size,) = struct.unpack_from("<I", data, pos + 9 + 16)
        return data[pos + 29 : pos + 29 + size].decode()
    except (struct.error, UnicodeDecodeError):
        return f"the attachment at byte {pos}"


def _parquet_name(topic: str) -> str:
    return topic.strip("/").replace("/", ".") + ".parquet"


def _read_finished(path: Path, data: bytes) -> RunData | None:
    """A finished run through its summary: metadata and Parquet tables, no message parsing.

    ``None`` for a file without an intact summary or without the tables (salvage reads those).
    """
    try:
        reader = SeekingReader(io.BytesIO(data), validate_crcs=True)
        summary = reader.get_summary()
        if summary is None or not summary.attachment_indexes:
            return None
        attachments = {a.name: bytes(a.data) for a in reader.iter_attachments()}
        attachments.pop(METADATA_COPY, None)  # the data section's CRC covered the metadata
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        topics = [channel.topic for channel in summary.channels.values()]
        if any(_parquet_name(t) not in attachments for t in topics):
            return None
        tables = {t: _from_parquet(attachments.pop(_parquet_name(t))) for t in topics}
    except Exception:  # anything odd: the record-by-record reader decides what is salvageable
        return None
    return RunData(path, tables, metadata, attachments)


def _from_parquet(raw: bytes) -> pd.DataFrame:
    """A topic's table, read without Arrow's thread pools (see the module's docstring)."""
    table = pq.ParquetFile(pa.BufferReader(raw)).read(use_threads=False)
    df = table.to_pandas(use_threads=False)
    for column in table.schema:  # Parquet lists come back as numpy arrays
        if pa.types.is_list(column.type) or pa.types.is_large_list(column.type):
            df[column.name] = [None if v is None else v.tolist() for v in df[column.name]]
    return df


def _read_stream(path: Path, data: bytes, problem: str | None = None) -> RunData:
    """Every record in file order; stops at the first damaged one and keeps what came before.
    ``problem``: what made the summary unusable (a failed checksum), if anything."""

    numbers: dict[int, list[str]] = {}
    topics: dict[int, str] = {}
    floats: dict[str, list[str]] = {}
    rows: dict[str, list[dict[str, Any]]] = defaultdict(list)
    metadata: dict[str, dict[str, str]] = {}
    attachments: dict[str, bytes] = {}
    footer = False
    found = scan_records(data)
    damaged = found.damaged
    if found.bad_record is not None:  # read up to it; it is the damage
        data = data[: found.bad_record]
        problem = f"a record of unknown type at byte {found.bad_record}"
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
            elif isinstance(record, Attachment) and record.media_type != PARQUET:
                if record.name not in damaged:
                    attachments[record.name] = bytes(record.data)
            elif isinstance(record, Footer):
                footer = True
    except EndOfFile:
        problem = (
            problem or "no footer: the file ends early (the run was killed or is still running)"
        )
    except CRCValidationError as e:
        if not (problem and isinstance(e.record, DataEnd)):  # else the summary's check said it
            problem = f"damaged after the last complete record ({type(e).__name__}: {e})"
    except Exception as e:  # any damage past the last good record: keep what was read before it
        problem = f"damaged after the last complete record ({type(e).__name__}: {e})"
    if not footer and problem is None:
        problem = "no footer (the run was killed or is still running)"
    if footer and problem is None and not data.endswith(MAGIC):
        problem = "damaged end of file (its magic bytes)"
    if damaged:
        problem = f"{', '.join(damaged)} fails its CRC" + (f"; {problem}" if problem else "")
    if METADATA_COPY in attachments and json.loads(attachments.pop(METADATA_COPY)) != metadata:
        problem = "the metadata record differs from its copy" + (f"; {problem}" if problem else "")

    tables = {topic: _table(r, floats.get(topic, [])) for topic, r in rows.items()}
    salvaged = problem is not None
    if salvaged:
        _trim_to_last_iteration(tables)
        n = len(tables.get(ITERATION, ()))
        # stacklevel 3: the warning points at read_run's caller
        warnings.warn(f"{path}: salvaged {n} iterations; {problem}", stacklevel=3)
    return RunData(path, tables, metadata, attachments, salvaged, problem)


def _number_fields(schema_data: bytes) -> list[str]:
    """Fields the writer declared as numbers (see :func:`_json_type`); their nulls are NaN."""
    properties = json.loads(schema_data).get("properties", {})
    return [k for k, p in properties.items() if p.get("type") == _json_type(0.0)]


def _arrow_table(messages: list[bytes], floats: list[str]) -> pa.Table:
    """A topic's JSON messages as an Arrow table (Arrow's JSON reader: no pandas at run time),
    columns in order of first appearance; number columns are float64 even when every value was
    NaN (null), as :func:`_table` reads them back."""
    data = b"\n".join(messages)
    return pa_json.read_json(
        io.BytesIO(data),
        # one block: types of all rows
        read_options=pa_json.ReadOptions(use_threads=False, block_size=len(data) + 1),
        parse_options=pa_json.ParseOptions(
            explicit_schema=pa.schema([(k, pa.float64()) for k in floats])
        ),
    )


def _table(rows: list[dict[str, Any]], floats: list[str]) -> pd.DataFrame:
    """Rows as a DataFrame; number columns are float64 even when every value was NaN (null), and
    nulls inside lists (``option_usage``) are NaN too."""
    import pandas as pd

    df = pd.DataFrame(rows)
    for column in df.columns:
        if df[column].map(lambda v: isinstance(v, list)).any():
            df[column] = df[column].map(_nan_list)
    return df.astype({k: "float64" for k in floats if k in df})


def _nan_list(value: Any) -> Any:
    return [math.nan if v is None else v for v in value] if isinstance(value, list) else value


def _trim_to_last_iteration(tables: dict[str, pd.DataFrame]) -> None:
    """Drop records of an iteration whose ``/iteration`` record did not make it to disk."""
    it = tables.get(ITERATION)
    last = int(it["iteration"].max()) if it is not None and len(it) else -1
    for topic, df in tables.items():
        if topic != ITERATION and "iteration" in df:
            tables[topic] = df[df["iteration"] <= last].reset_index(drop=True)
