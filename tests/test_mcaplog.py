"""Run logs: round trip, validity for the mcap library's own reader, salvage of damaged files,
a finished log told from a killed one when its end is lost, and how run files are written
(atomically, never through a symlink) and replaced (set aside, never deleted)."""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import pandas as pd
import pytest
import yaml
from mcap.reader import make_reader
from mcap.writer import Writer

from hrl_trpo.logs.files import UnsafePathError, set_aside, write_atomic
from hrl_trpo.logs.mcaplog import (
    MAGIC,
    McapLogError,
    RunLog,
    _read_finished,
    closing_began,
    read_run,
)
from hrl_trpo.shared import EPISODE, ITERATION

METADATA = {"algo": "vanilla", "env": "CartPole-v0", "seed": 3}
CONFIG_YAML = "algo:\n  name: vanilla\n  delta: 0.01\nenv:\n  id: CartPole-v0\nseed: 3\n"
JSON_TYPES = {bool: "boolean", int: "integer", float: "number", str: "string", list: "array"}


def iteration_record(i: int) -> dict[str, Any]:
    """Every kind of value a record may hold; iteration 1 has a NaN KL (a rejected step)."""
    return {
        "iteration": i,
        "env_steps": 1000 * (i + 1),
        "return_mean": 20.5 + i,
        "kl": math.nan if i == 1 else 0.01 / (i + 1),
        "accepted": i != 1,
        "step_status": "line_search_failed" if i == 1 else "accepted",
        "lengths": [i, 2 * i],
    }


def episode_records(i: int) -> list[dict[str, Any]]:
    return [
        {"iteration": i, "env_steps": 1000 * i + 10 * (j + 1), "return": 10.0 + j, "length": 10}
        for j in range(i + 2)
    ]


def write_iteration(log: RunLog, i: int, flush_between: bool = False) -> None:
    for record in episode_records(i):
        log.write(EPISODE, record)
    if flush_between:
        log.flush()
    log.write(ITERATION, iteration_record(i))
    log.flush()


def write_run(path: Path, iterations: int, split_last: bool = False) -> list[int]:
    """A finished run; ``split_last`` flushes the last iteration's episodes before its
    ``/iteration`` record. Returns the file size after each iteration's flush."""
    sizes = []
    with RunLog(path, METADATA, CONFIG_YAML) as log:
        for i in range(iterations):
            write_iteration(log, i, flush_between=split_last and i == iterations - 1)
            sizes.append(path.stat().st_size)
    return sizes


def expected_tables(iterations: int) -> tuple[pd.DataFrame, pd.DataFrame]:
    its = pd.DataFrame([iteration_record(i) for i in range(iterations)])
    eps = pd.DataFrame([r for i in range(iterations) for r in episode_records(i)])
    return its, eps


def read_clean(path: Path):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return read_run(path)


def test_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "metrics.mcap"
    write_run(path, 4)
    run = read_clean(path)
    its, eps = expected_tables(4)
    pd.testing.assert_frame_equal(run.iterations, its)
    pd.testing.assert_frame_equal(run.episodes, eps)
    assert math.isnan(run.iterations["kl"][1]) and run.iterations["kl"].dtype == "float64"
    assert run.iterations["accepted"].dtype == bool
    assert run.metadata == {"run": {k: str(v) for k, v in METADATA.items()}}
    assert run.attachments == {"config.yaml": CONFIG_YAML.encode()}
    assert run.config == yaml.safe_load(CONFIG_YAML)
    assert not run.salvaged and run.problem is None
    assert run.path == path and type(run.iterations.index) is pd.RangeIndex


def test_non_finite_numbers_are_read_back_as_nan(tmp_path: Path) -> None:
    path = tmp_path / "metrics.mcap"
    with RunLog(path, METADATA, CONFIG_YAML) as log:
        log.write(ITERATION, {"iteration": 0, "x": math.inf, "y": [1.0, -math.inf]})
    table = read_clean(path).iterations
    assert table["x"].dtype == "float64" and math.isnan(table["x"][0])
    assert table["y"][0][0] == 1.0 and math.isnan(table["y"][0][1])


def test_unloggable_value_is_refused_before_anything_is_written(tmp_path: Path) -> None:
    path = tmp_path / "metrics.mcap"
    with RunLog(path, METADATA, CONFIG_YAML) as log:
        write_iteration(log, 0)
        with pytest.raises(TypeError, match=r"^cannot log value \{'nested': 1\} of type dict$"):
            log.write("/other", {"value": {"nested": 1}})
    assert len(read_clean(path).iterations) == 1


def json_type_ok(value: Any, declared: str | list[str]) -> bool:
    allowed = {declared} if isinstance(declared, str) else set(declared)
    kind = "null" if value is None else JSON_TYPES[type(value)]
    return kind in allowed or (kind == "integer" and "number" in allowed)


def test_file_is_valid_mcap_for_the_library_reader(tmp_path: Path) -> None:
    path = tmp_path / "metrics.mcap"
    t0 = time.time_ns()
    write_run(path, 3)
    t1 = time.time_ns()
    with path.open("rb") as f:
        reader = make_reader(f, validate_crcs=True)
        header = reader.get_header()
        assert (header.profile, header.library) == ("", "hrl_trpo")
        summary = reader.get_summary()
        assert summary is not None
        assert summary.statistics.message_count == 3 + sum(
            len(episode_records(i)) for i in range(3)
        )
        assert {c.topic for c in summary.channels.values()} == {ITERATION, EPISODE}
        log_times, topics = [], []
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            assert schema is not None and schema.encoding == "jsonschema"
            assert channel.message_encoding == "json"
            declared = json.loads(schema.data)
            assert declared["type"] == "object" and schema.name == channel.topic.strip("/")
            assert declared["title"] == schema.name
            record = json.loads(message.data)
            assert set(record) == set(declared["properties"])
            for key, value in record.items():
                assert json_type_ok(value, declared["properties"][key]["type"]), key
            assert message.publish_time == message.log_time
            log_times.append(message.log_time)
            topics.append(channel.topic)
        assert t0 <= min(log_times) and max(log_times) <= t1
        assert log_times == sorted(log_times)
        assert topics.count(ITERATION) == 3
        copy, config, *tables = reader.iter_attachments()
        assert config.name == "config.yaml" and config.media_type == "application/yaml"
        assert t0 <= config.log_time <= t1
        assert copy.name == "metadata.json" and json.loads(copy.data)["run"]["seed"] == "3"
        assert sorted(a.name for a in tables) == ["episode.parquet", "iteration.parquet"]
        assert all(a.media_type == "application/vnd.apache.parquet" for a in tables)
        (metadata,) = reader.iter_metadata()
        assert metadata.name == "run" and metadata.metadata["seed"] == "3"


def chunk_ends(data: bytes, start: int, end: int) -> list[int]:
    """Where each chunk record between ``start`` and ``end`` ends (an iteration's bytes are its
    chunk, then the chunk's message indexes)."""
    ends, pos = [], start
    while pos < end:
        length = int.from_bytes(data[pos + 1 : pos + 9], "little")
        if data[pos] == 0x06:
            ends.append(pos + 9 + length)
        pos += 9 + length
    return ends


def truncated_copy(path: Path, at: int) -> Path:
    copy = path.with_name(f"cut_{at}.mcap")
    copy.write_bytes(path.read_bytes()[:at])
    return copy


@pytest.mark.parametrize("split_last", [False, True], ids=["one_flush", "episodes_flushed"])
def test_truncation_inside_the_last_iteration_keeps_the_previous_iterations(
    tmp_path: Path, split_last: bool
) -> None:
    """Cut anywhere in the bytes of the last iteration: the run is salvaged up to the iteration
    before, and no episode of the lost iteration survives (even when its episodes were flushed
    to disk before its ``/iteration`` record)."""
    path = tmp_path / "metrics.mcap"
    *_, start, end = write_run(path, 4, split_last=split_last)
    last = chunk_ends(path.read_bytes(), start, end)[-1]  # the /iteration record's chunk
    its, eps = expected_tables(3)
    for at in sorted({start + 1, start + 9, start + 20, (start + last) // 2, last - 1}):
        with pytest.warns(UserWarning, match=re.escape("salvaged 3 iterations")):
            run = read_run(truncated_copy(path, at))
        assert run.salvaged and run.problem is not None
        pd.testing.assert_frame_equal(run.iterations, its)
        pd.testing.assert_frame_equal(run.episodes, eps)
        assert (
            run.config == yaml.safe_load(CONFIG_YAML)
            and run.metadata["run"]["env"] == "CartPole-v0"
        )


def test_killed_run_with_a_damaged_last_record_keeps_the_previous_iterations(
    tmp_path: Path,
) -> None:
    path = tmp_path / "metrics.mcap"
    *_, start, end = write_run(path, 4)
    data = bytearray(path.read_bytes()[:end])
    data[start + 1 : start + 9] = b"\xff" * 8  # the length of the last iteration's first record
    corrupt = tmp_path / "corrupt.mcap"
    corrupt.write_bytes(bytes(data))
    with pytest.warns(UserWarning, match="salvaged 3 iterations"):
        run = read_run(corrupt)
    assert run.salvaged
    pd.testing.assert_frame_equal(run.iterations, expected_tables(3)[0])


def test_a_damaged_finished_run_is_salvaged_from_its_verified_chunks(tmp_path: Path) -> None:
    """A flipped byte in a finished run's last message fails the data section's CRC and that
    chunk's: the run is salvaged to the iteration before. One in a Parquet table fails its own
    CRC too: the run is read from its messages, all of them, and says so."""
    path = tmp_path / "metrics.mcap"
    *_, start, end = write_run(path, 4)
    its, eps = expected_tables(4)
    data = bytearray(path.read_bytes())
    data[(start + chunk_ends(data, start, end)[-1]) // 2] ^= 0xFF
    (tmp_path / "msg.mcap").write_bytes(bytes(data))
    with pytest.warns(UserWarning, match="salvaged 3 iterations"):
        run = read_run(tmp_path / "msg.mcap")
    assert run.salvaged and run.problem.startswith(
        "damaged after the last complete record (CRCValidationError: crc validation failed in Chunk"
    )
    pd.testing.assert_frame_equal(run.iterations, expected_tables(3)[0])
    data = bytearray(path.read_bytes())
    at = data.rindex(b"PAR1") - 10  # inside the last Parquet attachment
    data[at] ^= 0xFF
    (tmp_path / "att.mcap").write_bytes(bytes(data))
    with pytest.warns(UserWarning, match="salvaged 4 iterations"):
        run = read_run(tmp_path / "att.mcap")
    assert run.salvaged
    assert run.problem == "iteration.parquet fails its CRC; the data section fails its CRC"
    pd.testing.assert_frame_equal(run.iterations, its)
    pd.testing.assert_frame_equal(run.episodes, eps)


@pytest.mark.slow  # one read per byte of the file
@pytest.mark.parametrize("finished", [True, False], ids=["finished", "killed"])
def test_every_flipped_byte_is_detected(tmp_path: Path, finished: bool) -> None:
    """Flip each byte of a small run file in turn (every bit position in turn): a finished
    file is never read as clean; a killed one is read as salvaged, never with a changed
    number: each table it returns is a prefix of the true one."""
    path = tmp_path / "metrics.mcap"
    if finished:
        write_run(path, 3)
    else:
        path = killed_copy(path, lambda log: [write_iteration(log, i) for i in range(3)])
    clean = path.read_bytes()
    meta = {"run": {k: str(v) for k, v in METADATA.items()}}
    its, eps = expected_tables(3)
    undetected = []
    for at in range(len(clean)):
        data = bytearray(clean)
        data[at] ^= 1 << (at % 8)
        flipped = tmp_path / "flipped.mcap"
        flipped.write_bytes(bytes(data))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                run = read_run(flipped)
            except McapLogError:
                continue
        if finished and not run.salvaged:
            undetected.append(at)
            continue
        for got, want in ((run.iterations, its), (run.episodes, eps)):
            if len(got):
                pd.testing.assert_frame_equal(got, want.iloc[: len(got)])
        if run.metadata not in ({}, meta):
            assert "metadata" in run.problem, at
        if run.config not in ({}, yaml.safe_load(CONFIG_YAML)):
            assert "config.yaml" in run.problem, at
    assert undetected == []


def test_truncation_after_the_last_iteration_keeps_everything(tmp_path: Path) -> None:
    path = tmp_path / "metrics.mcap"
    *_, end = write_run(path, 4)
    for at in (end, end + 5, path.stat().st_size - 1):
        with pytest.warns(UserWarning, match="salvaged 4 iterations"):
            run = read_run(truncated_copy(path, at))
        assert run.salvaged
        its, eps = expected_tables(4)
        pd.testing.assert_frame_equal(run.iterations, its)
        pd.testing.assert_frame_equal(run.episodes, eps)


def test_killed_run_keeps_every_flushed_iteration(tmp_path: Path) -> None:
    """A copy of a log that is still open (no footer) holds all flushed iterations, not the
    one still buffered; closing the log afterwards gives the complete run."""
    path = tmp_path / "metrics.mcap"
    log = RunLog(path, METADATA, CONFIG_YAML)
    try:
        for i in range(3):
            write_iteration(log, i)
        log.write(EPISODE, episode_records(3)[0])
        log.write(ITERATION, iteration_record(3))
        killed = tmp_path / "killed.mcap"
        killed.write_bytes(path.read_bytes())
    finally:
        log.close()
    with pytest.warns(UserWarning, match="salvaged 3 iterations"):
        run = read_run(killed)
    assert run.salvaged and "footer" in run.problem
    its, eps = expected_tables(3)
    pd.testing.assert_frame_equal(run.iterations, its)
    pd.testing.assert_frame_equal(run.episodes, eps)
    assert run.config == yaml.safe_load(CONFIG_YAML)
    complete = read_clean(path)
    assert not complete.salvaged and len(complete.iterations) == 4


def test_run_killed_before_its_first_iteration_keeps_metadata_and_config(tmp_path: Path) -> None:
    path = tmp_path / "metrics.mcap"
    with RunLog(path, METADATA, CONFIG_YAML):
        killed = tmp_path / "killed.mcap"
        killed.write_bytes(path.read_bytes())
    with pytest.warns(UserWarning, match="salvaged 0 iterations"):
        run = read_run(killed)
    assert run.iterations.empty and run.episodes.empty
    assert run.config == yaml.safe_load(CONFIG_YAML) and run.metadata["run"]["seed"] == "3"


@pytest.mark.parametrize("content", [None, b"", b"this is not an mcap file\n" * 20, "dir"])
def test_unreadable_files_raise_with_the_path(tmp_path: Path, content: bytes | str | None) -> None:
    path = tmp_path / "metrics.mcap"
    if content == "dir":
        path.mkdir()
    elif content is not None:
        path.write_bytes(content)
    with pytest.raises(McapLogError, match=re.escape(str(path))):
        read_run(path)


@pytest.mark.parametrize("existing", ["log", "other"])
def test_run_log_never_overwrites(tmp_path: Path, existing: str) -> None:
    path = tmp_path / "metrics.mcap"
    if existing == "log":
        write_run(path, 2)
    else:
        path.write_bytes(b"someone else's file")
    before = path.read_bytes()
    with pytest.raises(FileExistsError):
        RunLog(path, METADATA, CONFIG_YAML)
    assert path.read_bytes() == before
    if existing == "log":
        assert len(read_clean(path).iterations) == 2


def test_salvage_says_why_and_keeps_the_path(tmp_path: Path) -> None:
    """A cut at a record boundary is "no footer: the file ends early"; a damaged record names
    the error it raised. Both are the reason a report shows for the run."""
    path = tmp_path / "metrics.mcap"
    *_, start, end = write_run(path, 4)
    cut = truncated_copy(path, end)
    with pytest.warns(UserWarning, match="salvaged 4 iterations") as caught:
        run = read_run(cut)
    if "MUTANT_UNDER_TEST" not in os.environ:  # mutmut's trampolines add frames to every call
        assert caught[0].filename == __file__, "the warning points at read_run's caller"
    assert run.path == cut
    assert run.problem == "no footer: the file ends early (the run was killed or is still running)"
    data = bytearray(path.read_bytes()[:end])
    data[start + 1 : start + 9] = b"\xff" * 8
    corrupt = tmp_path / "corrupt.mcap"
    corrupt.write_bytes(bytes(data))
    with pytest.warns(UserWarning, match="salvaged 3 iterations"):
        run = read_run(corrupt)
    assert run.path == corrupt
    assert run.problem.startswith(
        "damaged after the last complete record (RecordLengthLimitExceeded: CHUNK record"
    )


def killed_copy(path: Path, write) -> Path:
    """The log as it stands on disk after ``write(log)`` and a flush, had the run been killed
    there (no footer, no tables); the original is then closed."""
    log = RunLog(path, METADATA, CONFIG_YAML)
    try:
        write(log)
        log.flush()
        killed = path.with_name("killed.mcap")
        killed.write_bytes(path.read_bytes())
    finally:
        log.close()
    return killed


def test_salvaged_number_columns_stay_float_when_every_value_is_null(tmp_path: Path) -> None:
    """A killed run whose KL was NaN on every iteration (JSON null): still a float column."""

    def write(log: RunLog) -> None:
        for i in range(2):
            log.write(ITERATION, {"iteration": i, "kl": math.nan, "lengths": [1.0, math.nan]})
            log.flush()

    killed = killed_copy(tmp_path / "metrics.mcap", write)
    with pytest.warns(UserWarning, match="salvaged 2 iterations"):
        table = read_run(killed).iterations
    assert table["kl"].dtype == "float64" and table["kl"].isna().all()
    assert table["lengths"][1][0] == 1.0 and math.isnan(table["lengths"][1][1])


def test_run_killed_in_its_first_iteration_keeps_no_episode(tmp_path: Path) -> None:
    """Episodes of iteration 0 were flushed, its /iteration record was not: none survive.
    A topic without an ``iteration`` column is kept whole."""

    def write(log: RunLog) -> None:
        log.write("/setup", {"obs_dim": 4})
        for record in episode_records(0):
            log.write(EPISODE, record)

    killed = killed_copy(tmp_path / "metrics.mcap", write)
    with pytest.warns(UserWarning, match="salvaged 0 iterations"):
        run = read_run(killed)
    assert run.iterations.empty and run.episodes.empty
    pd.testing.assert_frame_equal(run.tables["/setup"], pd.DataFrame({"obs_dim": [4]}))


def test_a_foreign_log_with_a_bad_data_crc_is_flagged(tmp_path: Path) -> None:
    """An MCAP file from another writer, with data-section CRCs and a schemaless channel: read
    record by record; a flipped byte fails the CRC and the run is marked salvaged, not used
    as if it were intact."""
    path = tmp_path / "foreign.mcap"
    with path.open("wb") as f:
        writer = Writer(f, use_chunking=False, enable_data_crcs=True)
        writer.start()
        channel = writer.register_channel(topic=ITERATION, message_encoding="json", schema_id=0)
        for i in range(3):
            data = json.dumps({"iteration": i, "return_mean": 10.0 + i}).encode()
            writer.add_message(channel, log_time=i, data=data, publish_time=i)
        bare = writer.register_schema("bare", "jsonschema", b'{"type": "object"}')  # no properties
        other = writer.register_channel(topic="/other", message_encoding="json", schema_id=bare)
        writer.add_message(other, log_time=3, data=b'{"v": 1}', publish_time=3)
        writer.finish()
    run = read_clean(path)
    assert not run.salvaged and run.iterations["return_mean"].tolist() == [10.0, 11.0, 12.0]
    pd.testing.assert_frame_equal(run.tables["/other"], pd.DataFrame({"v": [1]}))
    data = path.read_bytes()
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(data.replace(b"11.0", b"91.0"))
    with pytest.warns(UserWarning, match="salvaged"):
        run = read_run(damaged)
    assert run.salvaged and run.problem == "the data section fails its CRC"


def test_finished_run_with_a_missing_list_reads_from_its_tables(tmp_path: Path) -> None:
    """An iteration without its list metric is a null in the Parquet table; the finished run
    is still read from its tables."""
    path = tmp_path / "metrics.mcap"
    sizes = []
    with RunLog(path, METADATA, CONFIG_YAML) as log:
        for i in range(3):
            lengths = {"lengths": [i, None]} if i != 1 else {}
            log.write(ITERATION, {"iteration": i, "x": 1.0 * i} | lengths)
            log.flush()
            sizes.append(path.stat().st_size)
    assert _read_finished(path, path.read_bytes()) is not None  # read from its tables
    table = read_clean(path).iterations
    assert table["x"].tolist() == [0.0, 1.0, 2.0] and table["lengths"][2][0] == 2.0
    assert math.isnan(table["lengths"][0][1]) and table["lengths"][1] is None


def test_schema_and_table_names_are_the_topic_without_slashes(tmp_path: Path) -> None:
    path = tmp_path / "metrics.mcap"
    with RunLog(path, METADATA, CONFIG_YAML) as log:
        log.write("/X/maxX", {"value": 1})
    with path.open("rb") as f:
        reader = make_reader(f)
        (schema,) = reader.get_summary().schemas.values()
        names = sorted(a.name for a in reader.iter_attachments())
    assert schema.name == "X/maxX" and json.loads(schema.data)["title"] == "X/maxX"
    assert names == ["X.maxX.parquet", "config.yaml", "metadata.json"]
    pd.testing.assert_frame_equal(read_clean(path).tables["/X/maxX"], pd.DataFrame({"value": [1]}))


def test_tables_take_the_type_of_every_row(tmp_path: Path) -> None:
    """Arrow tabulates each topic in one pass over all its messages: an integer field that later
    holds a float, a list that starts all-null and a float field first logged as NaN read back
    from the Parquet tables as the messages hold them."""
    path = tmp_path / "metrics.mcap"
    rows = 5000  # more than one default 1 MB block of JSON
    with RunLog(path, METADATA, CONFIG_YAML) as log:
        for i in range(rows):
            last = i == rows - 1
            log.write(
                ITERATION,
                {
                    "iteration": i,
                    "kl": math.nan if i == 0 else 0.1 * i,
                    "count": 0.5 if last else 1,
                    "usage": [0.25] if last else [None],
                    "pad": "x" * 300,
                },
            )
    run = read_clean(path)
    it = run.iterations
    assert list(it["count"].iloc[[0, -1]]) == [1.0, 0.5]
    assert math.isnan(it["kl"].iloc[0]) and it["kl"].iloc[-1] == pytest.approx(0.1 * (rows - 1))
    assert it["usage"].iloc[-1] == [0.25] and math.isnan(it["usage"].iloc[0][0])
    assert list(it.columns) == ["iteration", "kl", "count", "usage", "pad"]


def test_a_list_field_missing_from_some_records_is_nan_there(tmp_path: Path) -> None:
    """Salvage parses the messages: a list field some records lack (an option's usage) reads
    back as the list where present, with its nulls as NaN, and as NaN where absent."""

    def write(log: RunLog) -> None:
        log.write(ITERATION, {"iteration": 0, "usage": [0.5, None]})
        log.write(ITERATION, {"iteration": 1})

    killed = killed_copy(tmp_path / "metrics.mcap", write)
    with pytest.warns(UserWarning, match="salvaged 2 iterations"):
        it = read_run(killed).iterations
    assert it["usage"].iloc[0][0] == 0.5 and math.isnan(it["usage"].iloc[0][1])
    assert math.isnan(it["usage"].iloc[1])


def messages_after(iterations: int) -> int:
    return sum(len(episode_records(i)) + 1 for i in range(iterations))


def test_resume_keeps_the_checkpointed_messages_and_goes_on_to_a_clean_log(tmp_path: Path) -> None:
    """A log killed in iteration 3 and continued from a checkpoint after iteration 2: the half
    iteration is dropped, the metadata and attachments are kept, and the finished file is the
    one an uninterrupted run writes (its records; the chunks' timestamps aside)."""
    write_run(tmp_path / "whole.mcap", 5)

    def write(log: RunLog) -> None:
        for i in range(3):
            write_iteration(log, i)
        for record in episode_records(3)[:2]:  # iteration 3, cut short
            log.write(EPISODE, record)

    killed = killed_copy(tmp_path / "metrics.mcap", write)
    with RunLog.resume(killed, messages_after(3)) as log:
        assert log.messages == messages_after(3)
        for i in (3, 4):
            write_iteration(log, i)
    assert not killed.with_name(killed.name + ".resuming").exists()
    whole, continued = read_clean(tmp_path / "whole.mcap"), read_clean(killed)
    assert continued.metadata == whole.metadata and continued.config == whole.config
    for topic in (ITERATION, EPISODE):
        pd.testing.assert_frame_equal(continued.tables[topic], whole.tables[topic])


def test_resume_refuses_a_finished_log_and_one_with_fewer_messages(tmp_path: Path) -> None:
    write_run(tmp_path / "done.mcap", 2)
    before = (tmp_path / "done.mcap").read_bytes()
    with pytest.raises(McapLogError, match="the run finished"):
        RunLog.resume(tmp_path / "done.mcap", 3)
    killed = killed_copy(tmp_path / "metrics.mcap", lambda log: write_iteration(log, 0))
    kept = killed.read_bytes()
    with pytest.raises(McapLogError, match="holds 3 intact messages, its checkpoint covers 4"):
        RunLog.resume(killed, 4)
    assert (tmp_path / "done.mcap").read_bytes() == before and killed.read_bytes() == kept


def test_resume_after_a_resume_killed_before_its_rename(tmp_path: Path) -> None:
    """A resume killed while copying leaves its temporary file and the original untouched; the
    next resume starts the copy again."""
    killed = killed_copy(tmp_path / "metrics.mcap", lambda log: write_iteration(log, 0))
    kept = killed.read_bytes()
    killed.with_name(killed.name + ".resuming").write_bytes(kept[:40])
    with RunLog.resume(killed, messages_after(1)) as log:
        write_iteration(log, 1)
    assert read_clean(killed).tables[ITERATION]["iteration"].tolist() == [0, 1]


THREADS_SCRIPT = """
import os, sys, warnings
from pathlib import Path
from hrl_trpo.logs.mcaplog import RunLog, read_run
from hrl_trpo.shared import ITERATION

def threads():  # jemalloc's background threads (Arrow's allocator) come and go on their own
    tasks = Path("/proc/self/task")
    names = [(tasks / t / "comm").read_text().strip() for t in os.listdir(tasks)]
    return sum(name != "jemalloc_bg_thd" for name in names)

before = threads()
path = Path(sys.argv[1])
log = RunLog(path, {"seed": 0}, "seed: 0\\n")
for i in range(3):
    log.write(ITERATION, {"iteration": i, "kl": 0.01, "status": "ok", "lengths": [i, 1.0]})
    log.flush()
killed = path.with_name("killed.mcap")
killed.write_bytes(path.read_bytes())
log.close()
assert len(read_run(path).iterations) == 3
with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    assert len(read_run(killed).iterations) == 3
print(before, threads())
"""


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="counts threads in /proc")
def test_writing_and_reading_a_log_starts_no_native_threads(tmp_path: Path) -> None:
    """Arrow's thread pools, once started, can abort the process at exit after its work is
    done (exit -6, "terminate called without an active exception"): a log is written and read
    (finished and salvaged) without them."""
    proc = subprocess.run([sys.executable, "-c", THREADS_SCRIPT, str(tmp_path / "metrics.mcap")],
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    before, after = map(int, proc.stdout.split())
    assert after == before


def test_a_finished_log_that_lost_its_end_is_told_from_a_killed_one(tmp_path: Path) -> None:
    """Every cut up to the last iteration's flush is what a kill can leave: not closed. Every cut
    that keeps a record of what closing the log writes (a table's record head at least, or the
    data end) is a finished log cut short."""
    path = tmp_path / "metrics.mcap"
    *_, end = write_run(path, 3)
    data = path.read_bytes()
    assert not any(closing_began(data[:at]) for at in range(len(MAGIC), end + 9))
    assert all(closing_began(data[:at]) for at in range(end + 9, len(data) + 1, 7))
    assert closing_began(data[: -len(MAGIC)]) and closing_began(data)


def test_set_aside_keeps_every_log_and_overwrites_nothing(tmp_path: Path) -> None:
    log = tmp_path / "metrics.mcap"
    for n in (1, 2, 3):
        log.write_bytes(b"log %d" % n)
        assert set_aside(log).name == f"metrics.mcap.replaced-{n}" and not log.exists()
    kept = [(tmp_path / f"metrics.mcap.replaced-{n}").read_bytes() for n in (1, 2, 3)]
    assert kept == [b"log 1", b"log 2", b"log 3"]
    log.write_bytes(b"log 4")  # about to be replaced atomically: the name stays meanwhile
    assert set_aside(log, keep=True).read_bytes() == log.read_bytes() == b"log 4"


def test_write_atomic_never_writes_through_a_symlink(tmp_path: Path) -> None:
    theirs = tmp_path / "theirs"
    theirs.write_text("theirs")
    (tmp_path / "done.json").symlink_to(theirs)
    with pytest.raises(UnsafePathError, match="symbolic link") as refused:
        write_atomic(tmp_path / "done.json", b"{}")
    assert str(tmp_path / "done.json") in str(refused.value)
    assert theirs.read_text() == "theirs" and (tmp_path / "done.json").is_symlink()
    write_atomic(tmp_path / "objective.json", b"{}")
    write_atomic(tmp_path / "objective.json", b"{ }")
    assert (tmp_path / "objective.json").read_bytes() == b"{ }"
    assert sorted(os.listdir(tmp_path)) == ["done.json", "objective.json", "theirs"]
