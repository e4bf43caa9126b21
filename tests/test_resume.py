"""``resume=true``: a run stopped at any point and resumed writes what it writes uninterrupted
(every record, attachment and table of its log, its ``objective.json``, the summary and so a
search trial's value; timings aside); a finished run is never re-run; a directory of another
run, a running one or a damaged one is refused, touching nothing. In-process, then through
kill -9 and the command line, with ``python -m hrl_trpo.sweeps.status`` naming each job's state and
printing the command that resumes it.
"""

from __future__ import annotations

import dataclasses
import io
import json
import logging
import os
import signal
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pandas as pd
import pyarrow.parquet as pq
import pytest
import yaml
from hydra import compose, initialize_config_dir
from hydra.core.utils import JobReturn, JobStatus
from mcap.records import Attachment, Channel, Header, Message, Metadata, Schema, Statistics
from mcap.stream_reader import StreamReader

import hrl_trpo.app.run as run_module
import hrl_trpo.logs.recorder as recorder
from hrl_trpo.app.callbacks import claim
from hrl_trpo.app.run import run, run_group
from hrl_trpo.config import CONF_DIR
from hrl_trpo.logs import DONE_FILE, ERROR_FILE, METRICS_FILE
from hrl_trpo.logs.checkpoint import CHECKPOINT_FILE, _check_same_config, inspect_run
from hrl_trpo.logs.mcaplog import FOOTER_LENGTH, PARQUET, RunLog, read_run
from hrl_trpo.logs.mcaplog import MAGIC as MCAP_MAGIC
from hrl_trpo.logs.recorder import RunSummary
from hrl_trpo.shared import RESUME, RunFault, UserError
from hrl_trpo.sweeps.objective import OBJECTIVE_FILE
from hrl_trpo.sweeps.search import _mean_objective
from tests import helpers
from tests.helpers import TIMING

ALGOS = {
    "vanilla": ("algo=vanilla", "algo.batch_steps=300"),
    "knn": ("algo=knn", "algo.batch_steps=300"),
    "wgppi": ("algo=wgppi", "algo.memory=3"),
    "hier": ("algo=hier", "algo.outer_steps=2"),
    "hier_wgppi": ("algo=hier_wgppi", "algo.sub_buffer=40", "algo.gate_buffer=30"),
    "swimmer": ("algo=wgppi", "env=swimmer", "algo.batch_steps=1000", "algo.memory=3"),
    "num_envs": ("algo=vanilla", "algo.batch_steps=300", "env.num_envs=3"),
    "mlp": ("algo=mlp", "algo.batch_steps=300"),  # a torch module's state
    "centred": ("algo=centred", "algo.batch_steps=300"),
    "wasserstein2": (
        *("algo=wgppi", "env=swimmer", "algo.batch_steps=1000", "algo.memory=3"),
        "algo.distance=wasserstein2",
    ),
}


def make_cfg(*overrides: str):
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose("config", overrides=list(overrides))


def stop_at(monkeypatch: pytest.MonkeyPatch, iteration: int) -> None:
    """Runs stop (KeyboardInterrupt, as Ctrl-C) just before recording ``iteration``, after
    a stray episode record of it reached the disk (as a full chunk does mid-iteration)."""
    real = recorder.Recorder.record

    def record(self, it, batch, metrics):
        if it == iteration:
            stray = {"iteration": it, "env_steps": -1, "return": 0.0, "length": 1}
            self.runlog.write("/episode", {**stray, "terminated": False})
            self.runlog.flush()
            raise KeyboardInterrupt
        real(self, it, batch, metrics)

    monkeypatch.setattr(recorder.Recorder, "record", record)


def assert_same_records(a: Path, b: Path) -> None:
    """Runs ``a`` and ``b`` logged the same records (timings aside) and wrote the same
    ``objective.json`` (what a search ranks a trial by)."""
    helpers.assert_same_records(a, b)
    objectives = [json.loads((d / OBJECTIVE_FILE).read_text()) for d in (a, b)]
    assert objectives[0] == objectives[1], OBJECTIVE_FILE


@pytest.mark.parametrize("algo", ALGOS)
def test_a_stopped_run_resumes_to_the_records_of_an_uninterrupted_one(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, algo: str
) -> None:
    args = ("iterations=6", "checkpoint_interval_s=0", "seed=3", *ALGOS[algo])
    run(make_cfg(*args), tmp_path / "whole", progress=False)
    with monkeypatch.context() as m:
        stop_at(m, 4)
        with pytest.raises(KeyboardInterrupt):
            run(make_cfg(*args), tmp_path / "cut", progress=False)
    assert (tmp_path / "cut" / CHECKPOINT_FILE).exists()
    killed_log = (tmp_path / "cut" / METRICS_FILE).read_bytes()
    summary = run(make_cfg(*args, "resume=true"), tmp_path / "cut", progress=False)
    assert summary.iterations == 6
    assert_same_records(tmp_path / "whole", tmp_path / "cut")
    resumes = read_run(tmp_path / "cut" / METRICS_FILE).tables[RESUME]
    assert resumes["iteration"].tolist() == [4]  # the checkpoint after iteration 3
    assert not (tmp_path / "cut" / CHECKPOINT_FILE).exists()
    # the log it continued is kept as it was
    assert (tmp_path / "cut" / f"{METRICS_FILE}.replaced-1").read_bytes() == killed_log


def stop_after_checkpoint(monkeypatch: pytest.MonkeyPatch, iteration: int) -> None:
    """Runs stop (KeyboardInterrupt) just after the checkpoint of ``iteration`` is on disk."""
    real = run_module.save

    def save(directory, checkpoint):
        real(directory, checkpoint)
        if checkpoint.iteration == iteration:
            raise KeyboardInterrupt

    monkeypatch.setattr(run_module, "save", save)


def stop_after_closing(monkeypatch: pytest.MonkeyPatch) -> None:
    """Runs stop (KeyboardInterrupt) once their log is closed (footer written), before their
    checkpoint is removed and their ``objective.json`` written."""
    real = RunLog.close

    def close(self):
        real(self)
        raise KeyboardInterrupt

    monkeypatch.setattr(RunLog, "close", close)


STOPS: dict[str, list[Callable[[pytest.MonkeyPatch], None]]] = {
    "before_its_first_checkpoint": [lambda m: stop_at(m, 0)],
    "mid_run": [lambda m: stop_at(m, 3)],
    "in_the_last_iteration": [lambda m: stop_at(m, 5)],
    "just_after_a_checkpoint": [lambda m: stop_after_checkpoint(m, 2)],
    "after_its_log_closed": [stop_after_closing],
    "twice": [lambda m: stop_at(m, 2), lambda m: stop_at(m, 4)],
}
"""Where a 6-iteration run is stopped, once or more, before it is resumed to its end."""


def log_contents(path: Path) -> tuple[dict[str, Any], dict[str, pd.DataFrame]]:
    """Everything a finished ``metrics.mcap`` says, record by record, but what is wall-clock
    (timestamps, timing fields) and the ``/resume`` records (with their schema, channel, table
    and count): the header, metadata, attachments, schemas and channels (by topic: ids follow
    the order topics first appear), every message in order, and the statistics. The Parquet
    attachments come back as tables (their bytes hold timings), the config as its values but
    ``resume`` (the command's flag: a run resumed from a checkpoint keeps its first command's
    config, one started over logs ``resume: true``), the rest as bytes."""
    plain: dict[str, Any] = {"metadata": [], "attachments": {}, "channels": {}, "messages": []}
    tables: dict[str, pd.DataFrame] = {}
    schemas: dict[int, Schema] = {}
    topics: dict[int, str] = {}
    resume_table = RESUME.strip("/") + ".parquet"
    with open(path, "rb") as f:
        for record in StreamReader(f, validate_crcs=True).records:
            if isinstance(record, Header):
                plain["header"] = (record.profile, record.library)
            elif isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                topics[record.id] = record.topic
                schema = schemas[record.schema_id]
                if record.topic != RESUME:
                    plain["channels"][record.topic] = (
                        record.message_encoding, dict(record.metadata),
                        schema.name, schema.encoding, bytes(schema.data),
                    )  # fmt: skip
            elif isinstance(record, Message):
                if topics[record.channel_id] != RESUME:
                    fields = json.loads(record.data)
                    untimed = {k: v for k, v in fields.items() if k not in TIMING}
                    plain["messages"].append((topics[record.channel_id], untimed))
            elif isinstance(record, Metadata):
                plain["metadata"].append((record.name, dict(record.metadata)))
            elif isinstance(record, Attachment) and record.name != resume_table:
                if record.media_type == PARQUET:
                    table = pq.read_table(io.BytesIO(record.data)).to_pandas()
                    tables[record.name] = table.drop(columns=[c for c in TIMING if c in table])
                elif record.name == "config.yaml":  # as the command said but ``resume``
                    config = yaml.safe_load(bytes(record.data))
                    config.pop("resume")  # a run started over under resume=true says true
                    plain["attachments"][record.name] = (record.media_type, config)
                else:
                    plain["attachments"][record.name] = (record.media_type, bytes(record.data))
            elif isinstance(record, Statistics):
                counts = {topics[c]: n for c, n in record.channel_message_counts.items()}
                resumes = counts.pop(RESUME, 0)
                one = int(resumes > 0)  # the /resume schema, channel and table
                plain["statistics"] = (
                    record.message_count - resumes, counts, record.metadata_count,
                    record.attachment_count - one, record.schema_count - one,
                    record.channel_count - one,
                )  # fmt: skip
    return plain, tables


def outputs(directory: Path) -> tuple[dict[str, Any], dict[str, pd.DataFrame]]:
    """What a run wrote to ``directory``, file by file, timings and wall-clock fields aside:
    the log as :func:`log_contents` reads it, JSON files as their values (``done.json`` but its
    wall time and the log's size and hash, which hold timestamps), the rest as bytes. The logs
    a resume set aside (``metrics.mcap.replaced-<n>``) are not the run's output."""
    plain: dict[str, Any] = {}
    tables: dict[str, pd.DataFrame] = {}
    for path in sorted(p for p in directory.rglob("*") if p.is_file()):
        name = str(path.relative_to(directory))
        if name.startswith(f"{METRICS_FILE}.replaced-"):
            continue
        if name == METRICS_FILE:
            plain[name], log_tables = log_contents(path)
            tables.update({f"{name}:{k}": v for k, v in log_tables.items()})
        elif name.endswith(".json"):  # objective.json: its values, for a readable diff
            plain[name] = json.loads(path.read_text())
            if name == DONE_FILE:
                del plain[name]["log"], plain[name]["summary"]["wall_time"]
        else:
            plain[name] = path.read_bytes()
    return plain, tables


def untimed(summary: RunSummary | BaseException) -> dict[str, Any]:
    """A run's summary (what ``run`` returns, a sweep's job its ``objective``) but its wall
    time."""
    assert isinstance(summary, RunSummary), summary
    return {k: v for k, v in dataclasses.asdict(summary).items() if k != "wall_time"}


def assert_same_outputs(a: Path, b: Path) -> None:
    """Runs ``a`` and ``b`` wrote the same files with the same content, timings aside."""
    (pa, ta), (pb, tb) = outputs(a), outputs(b)
    assert pa.keys() == pb.keys(), b.name
    for name in pa:
        assert pa[name] == pb[name], name
    assert ta.keys() == tb.keys()
    for name in ta:
        pd.testing.assert_frame_equal(ta[name], tb[name], check_exact=True, obj=name)


@pytest.mark.parametrize("algo", ["vanilla", "wgppi", "hier_wgppi", "num_envs"])
def test_a_resumed_run_writes_everything_the_uninterrupted_run_writes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, algo: str
) -> None:
    """Seed 3 stopped at each point of :data:`STOPS` and resumed writes, file by file, what it
    writes uninterrupted (records, metadata, attachments, tables, statistics,
    ``objective.json``) and returns the same summary, timings aside."""
    args = ("iterations=6", "checkpoint_interval_s=0", "seed=3", *ALGOS[algo])
    whole = untimed(run(make_cfg(*args), tmp_path / "whole", progress=False))
    objective = json.loads((tmp_path / "whole" / OBJECTIVE_FILE).read_text())
    assert objective["iterations"] == 6 and objective["value"] == whole["objective"]
    for name, stops in STOPS.items():
        cut = tmp_path / name
        for k, stop in enumerate(stops):
            with monkeypatch.context() as m:
                stop(m)
                with pytest.raises(KeyboardInterrupt):
                    run(make_cfg(*args, *(["resume=true"] if k else [])), cut, progress=False)
        resumed = run(make_cfg(*args, "resume=true"), cut, progress=False)
        assert_same_outputs(tmp_path / "whole", cut)
        assert untimed(resumed) == whole, name


def trial_value(results: list[RunSummary | BaseException]) -> float | None:
    """A search trial's value from its seeds' results, as the launcher hands them to it."""
    returns = []
    for result in results:
        ret = JobReturn(status=JobStatus.COMPLETED)
        ret.return_value = untimed(result)["objective"]
        returns.append(ret)
    return _mean_objective(returns)


def test_a_trial_of_resumed_seeds_gets_the_uninterrupted_value(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A search trial's seeds stopped at different points and resumed as one group: each
    writes what it writes uninterrupted, and the trial gets the value it gets uninterrupted."""
    args = ("iterations=6", "checkpoint_interval_s=0", *ALGOS["wgppi"])
    seeds = (0, 1, 2)
    cfgs = [make_cfg(*args, f"seed={s}") for s in seeds]
    whole = run_group(cfgs, [tmp_path / f"whole{s}" for s in seeds])
    for s, at in zip(seeds, (4, 1, 0), strict=True):
        with monkeypatch.context() as m:
            stop_at(m, at)
            with pytest.raises(KeyboardInterrupt):
                run(cfgs[s], tmp_path / f"cut{s}", progress=False)
    resumed = [make_cfg(*args, f"seed={s}", "resume=true") for s in seeds]
    results = run_group(resumed, [tmp_path / f"cut{s}" for s in seeds])
    for s in seeds:
        assert_same_outputs(tmp_path / f"whole{s}", tmp_path / f"cut{s}")
    assert [untimed(r) for r in results] == [untimed(r) for r in whole]
    assert trial_value(results) == trial_value(whole) is not None


def test_a_run_stopped_twice_resumes_twice(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    args = ("iterations=7", "checkpoint_interval_s=0", *ALGOS["wgppi"])
    run(make_cfg(*args), tmp_path / "whole", progress=False)
    for at, cfg in ((2, make_cfg(*args)), (5, make_cfg(*args, "resume=true"))):
        with monkeypatch.context() as m:
            stop_at(m, at)
            with pytest.raises(KeyboardInterrupt):
                run(cfg, tmp_path / "cut", progress=False)
    run(make_cfg(*args, "resume=true"), tmp_path / "cut", progress=False)
    assert_same_records(tmp_path / "whole", tmp_path / "cut")
    resumes = read_run(tmp_path / "cut" / METRICS_FILE).tables[RESUME]
    assert resumes["iteration"].tolist() == [2, 5]


def test_a_group_resumes_runs_stopped_at_different_iterations(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Seed 0 stopped after iteration 3, seed 1 after iteration 1, seed 2 before its first
    checkpoint, seed 3 finished, seed 4 never started: one resumed group brings each to the
    records it has alone."""
    args = ("iterations=5", "checkpoint_interval_s=0", *ALGOS["wgppi"])
    cfgs = [make_cfg(*args, f"seed={s}") for s in range(5)]
    for s, cfg in enumerate(cfgs):
        run(cfg, tmp_path / f"whole{s}", progress=False)
    for s, at in ((0, 4), (1, 2), (2, 0)):
        with monkeypatch.context() as m:
            stop_at(m, at)
            with pytest.raises(KeyboardInterrupt):
                run(cfgs[s], tmp_path / f"cut{s}", progress=False)
    run(cfgs[3], tmp_path / "cut3", progress=False)
    finished = (tmp_path / "cut3" / METRICS_FILE).read_bytes()
    resumed = [make_cfg(*args, f"seed={s}", "resume=true") for s in range(5)]
    results = run_group(resumed, [tmp_path / f"cut{s}" for s in range(5)])
    assert [r.iterations for r in results] == [5] * 5
    for s in range(5):
        assert_same_records(tmp_path / f"whole{s}", tmp_path / f"cut{s}")
    assert (tmp_path / "cut3" / METRICS_FILE).read_bytes() == finished  # never re-run


def test_a_finished_run_is_never_re_run(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    args = ("iterations=2", "algo.batch_steps=200")
    first = run(make_cfg(*args), tmp_path / "r", progress=False)
    before = (tmp_path / "r" / METRICS_FILE).read_bytes()
    with caplog.at_level(logging.INFO, logger="hrl_trpo"):
        again = run(make_cfg(*args, "resume=true"), tmp_path / "r", progress=False)
    assert "the run ended before; not re-run" in caplog.text
    assert (tmp_path / "r" / METRICS_FILE).read_bytes() == before
    assert (again.env_steps, again.episodes, again.final_return_mean) == (
        first.env_steps, first.episodes, first.final_return_mean,
    )  # fmt: skip


def test_a_run_failed_at_a_bad_value_stays_failed(tmp_path: Path) -> None:
    args = ("env.id=FaultyCartPole-v1", "+env.kwargs.p=0.5", "iterations=3")
    with pytest.raises(RunFault):
        run(make_cfg(*args), tmp_path / "bad", progress=False)
    before = (tmp_path / "bad" / METRICS_FILE).read_bytes()
    with pytest.raises(RunFault, match=r"reward nan .* not re-run"):
        run(make_cfg(*args, "resume=true"), tmp_path / "bad", progress=False)
    assert (tmp_path / "bad" / METRICS_FILE).read_bytes() == before


def test_resume_without_a_run_starts_one_and_clears_a_stale_error(tmp_path: Path) -> None:
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / ERROR_FILE).write_text("OSError: earlier\n")
    summary = run(make_cfg("iterations=2", "resume=true"), tmp_path / "r", progress=False)
    assert summary.iterations == 2 and not (tmp_path / "r" / ERROR_FILE).exists()


def test_a_run_stopped_before_its_first_checkpoint_starts_over(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    args = ("iterations=3", "algo.batch_steps=200")  # the default interval: no checkpoint yet
    run(make_cfg(*args), tmp_path / "whole", progress=False)
    with monkeypatch.context() as m:
        stop_at(m, 2)
        with pytest.raises(KeyboardInterrupt):
            run(make_cfg(*args), tmp_path / "cut", progress=False)
    assert not (tmp_path / "cut" / CHECKPOINT_FILE).exists()
    killed_log = (tmp_path / "cut" / METRICS_FILE).read_bytes()
    run(make_cfg(*args, "resume=true"), tmp_path / "cut", progress=False)
    assert_same_records(tmp_path / "whole", tmp_path / "cut")
    assert RESUME not in read_run(tmp_path / "cut" / METRICS_FILE).tables
    # the log it started over from is moved aside, never deleted
    assert (tmp_path / "cut" / f"{METRICS_FILE}.replaced-1").read_bytes() == killed_log


def test_resume_refuses_another_config_and_a_damaged_log_touching_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    args = ("iterations=4", "checkpoint_interval_s=0", "algo.batch_steps=200")
    with monkeypatch.context() as m:
        stop_at(m, 2)
        with pytest.raises(KeyboardInterrupt):
            run(make_cfg(*args), tmp_path / "cut", progress=False)
    files = {p.name: p.read_bytes() for p in (tmp_path / "cut").iterdir()}
    with pytest.raises(UserError, match=r"another config \(algo.delta=0.01 there, 0.02 now\)"):
        run(make_cfg(*args, "algo.delta=0.02", "resume=true"), tmp_path / "cut", progress=False)
    # a setting the log predates counts as at its default: at it the run resumes, not off it
    with pytest.warns(UserWarning, match="salvaged"):
        logged = read_run(tmp_path / "cut" / METRICS_FILE).config
    del logged["policy"]["init_scale"]
    old = yaml.safe_dump(logged)
    _check_same_config(make_cfg(*args, "resume=true"), old, tmp_path / "cut")
    with pytest.raises(UserError, match=r"\(policy.init_scale=0.0 there, 0.1 now\)"):
        _check_same_config(make_cfg(*args, "policy.init_scale=0.1"), old, tmp_path / "cut")
    # what never changes a record may change
    cfg = make_cfg(*args, "checkpoint_interval_s=5", "progress_interval_s=1", "resume=true")
    log = tmp_path / "cut" / METRICS_FILE
    data = bytearray(log.read_bytes())
    data[data.find(b'"return_mean"')] ^= 0x04  # iteration 0's record (chunks are uncompressed)
    log.write_bytes(bytes(data))
    files[METRICS_FILE] = bytes(data)
    with pytest.raises(UserError, match="intact messages, its checkpoint covers"):
        run(cfg, tmp_path / "cut", progress=False)
    assert {p.name: p.read_bytes() for p in (tmp_path / "cut").iterdir()} == files


def first_table(data: bytes) -> int:
    """Where a finished log's first Parquet table starts: a cut there leaves what a killed run
    leaves (every chunk, none of what closing a log writes)."""
    pos = len(MCAP_MAGIC)
    while pos + 9 <= len(data):
        opcode, length = data[pos], int.from_bytes(data[pos + 1 : pos + 9], "little")
        if opcode == 0x09 and PARQUET.encode() in data[pos : pos + 9 + length]:
            return pos
        pos += 9 + length
    raise AssertionError("no Parquet table in the log")


def flip_magic_bit(data: bytes) -> bytes:
    damaged = bytearray(data)
    damaged[-3] ^= 0x01
    return bytes(damaged)


END_DAMAGE: dict[str, Callable[[bytes], bytes]] = {
    "cut_1_byte": lambda d: d[:-1],
    "cut_its_magic": lambda d: d[: -len(MCAP_MAGIC)],
    "cut_its_footer": lambda d: d[: -len(MCAP_MAGIC) - FOOTER_LENGTH],
    "cut_half_its_tables": lambda d: d[: (first_table(d) + len(d)) // 2],
    "cut_all_its_tables": lambda d: d[: first_table(d)],
    "a_bit_of_its_magic": flip_magic_bit,
}
"""Damage to a finished log's end: cuts of several lengths (the last, the shortest of which
leaves exactly what a killed run leaves), and one flipped bit in its trailing magic bytes."""


def files_in(directory: Path) -> dict[str, bytes]:
    return {str(p.relative_to(directory)): p.read_bytes() for p in directory.rglob("*")
            if p.is_file()}  # fmt: skip


@pytest.mark.parametrize("damage", END_DAMAGE)
def test_a_finished_run_with_a_damaged_end_is_refused_and_kept(tmp_path: Path, damage) -> None:
    """A finished run stays known as finished whatever happened to its log's end: ``resume=true``
    refuses it in one line naming the directory, and changes no byte of it (it never deletes
    or re-runs it); ``inspect_run`` (what ``status`` lists) says damaged, the run ended."""
    args = ("iterations=3", "algo.batch_steps=200")
    directory = tmp_path / "r"
    run(make_cfg(*args), directory, progress=False)
    log = directory / METRICS_FILE
    log.write_bytes(END_DAMAGE[damage](log.read_bytes()))
    before = files_in(directory)
    with pytest.raises(UserError, match="damaged") as refused:
        run(make_cfg(*args, "resume=true"), directory, progress=False)
    assert files_in(directory) == before
    message = str(refused.value)
    assert "\n" not in message and str(directory) in message, message
    state = inspect_run(directory)
    assert (state.kind, state.closed, state.iterations) == ("damaged", True, 3), state


def test_checkpoints_are_taken_at_most_as_often_as_the_interval_says(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import hrl_trpo.app.run as run_module

    saved: list[int] = []
    real = run_module.save
    monkeypatch.setattr(run_module, "save", lambda d, c: (saved.append(c.iteration), real(d, c)))
    clock = iter(float(t) for t in range(100))  # one second per call
    monkeypatch.setattr(run_module.time, "monotonic", lambda: next(clock))
    run(make_cfg("iterations=8", "checkpoint_interval_s=2.5", "algo.batch_steps=100"),
        tmp_path / "r", progress=False)  # fmt: skip
    # the clock reads 0 at the start, then 1, 2, ... after each iteration; a checkpoint needs
    # 2.5 s since the last (and reads the clock again when it is taken)
    assert saved == [2, 5] and not (tmp_path / "r" / CHECKPOINT_FILE).exists()
    saved.clear()
    run(make_cfg("iterations=3", "checkpoint_interval_s=null", "algo.batch_steps=100"),
        tmp_path / "never", progress=False)  # fmt: skip
    assert saved == []


KILLER = """
import os, signal, sys
import hrl_trpo.logs.recorder as recorder
from gymnasium.envs.classic_control.cartpole import CartPoleEnv
from hrl_trpo.envs import vector

after = int(os.environ["KILL_AFTER_RECORDS"])
seen = [0]
real_record = recorder.Recorder.record

def record(self, *args):
    real_record(self, *args)
    seen[0] += 1

def stepping(step):
    def wrapped(self, *args):
        if seen[0] >= after:  # the first env step after that many /iteration records
            os.kill(os.getpid(), signal.SIGKILL)
        return step(self, *args)
    return wrapped

recorder.Recorder.record = record
CartPoleEnv.step = stepping(CartPoleEnv.step)
vector._ArrayVector.step = stepping(vector._ArrayVector.step)
sys.argv = ["hrl_trpo", *sys.argv[1:]]
from hrl_trpo.app.cli import main
main()
"""


def cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
    return subprocess.run([sys.executable, "-m", "hrl_trpo", *args], capture_output=True,
                          text=True, env=env, cwd=cwd, timeout=300)  # fmt: skip


def killed(tmp_path: Path, after_records: int, *args: str) -> None:
    """The CLI with ``args``, killed by SIGKILL at the first env step after ``after_records``
    iteration records (so mid-iteration)."""
    script = tmp_path / "kill_after.py"
    script.write_text(KILLER)
    env = {**os.environ, "KILL_AFTER_RECORDS": str(after_records)}
    proc = subprocess.run([sys.executable, str(script), *args], capture_output=True, text=True,
                          env=env, timeout=300)  # fmt: skip
    assert proc.returncode == -signal.SIGKILL, proc.stderr


def status(directory: Path) -> list[str]:
    proc = subprocess.run([sys.executable, "-m", "hrl_trpo.sweeps.status", str(directory)],
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.splitlines()


CLI_ALGOS = {
    "vanilla": ("algo=vanilla", "algo.batch_steps=1000"),
    "wgppi": ("algo=wgppi", "algo.memory=3"),
    "hier_wgppi": ("algo=hier_wgppi", "algo.sub_buffer=40", "algo.gate_buffer=30"),
}


@pytest.mark.slow
@pytest.mark.parametrize("algo", CLI_ALGOS)
def test_kill_9_mid_run_then_resume_gives_the_uninterrupted_records(tmp_path, algo) -> None:
    args = ("iterations=6", "checkpoint_interval_s=0", *CLI_ALGOS[algo])
    run(make_cfg(*args), tmp_path / "whole", progress=False)
    cut = tmp_path / "cut"
    killed(tmp_path, 3, *args, f"hydra.run.dir={cut}")
    state = inspect_run(cut)
    assert (state.kind, state.iterations, state.checkpoint) == ("partial", 3, 2)
    lines = status(cut)
    assert lines[2].split()[1:4] == ["partial", "3/6", "2"]
    assert lines[-1].strip().endswith(f"resume=true hydra.run.dir={cut}")
    proc = cli(*args, "resume=true", f"hydra.run.dir={cut}")
    assert proc.returncode == 0, proc.stderr
    assert "resuming after iteration 2" in proc.stdout + proc.stderr
    assert_same_records(tmp_path / "whole", cut)
    assert status(cut)[2].split()[1:3] == ["finished", "6/6"]


@pytest.mark.slow
def test_a_killed_sweep_resumes_from_the_command_status_prints(tmp_path) -> None:
    """Six seeds in groups of two, one group at a time, killed in the second group: jobs 0-1
    finished, 2-3 partial, 4-5 never started. The command ``status`` prints finishes the sweep
    to the records each seed has alone, and re-runs none of the finished jobs."""
    args = ("iterations=4", "checkpoint_interval_s=0", "algo.batch_steps=500")
    sweep = tmp_path / "sweep"
    launch = ("hydra.launcher.n_jobs=1", "hydra.launcher.group_size=2")
    killed(tmp_path, 4 * 2 + 2 * 2, "-m", "seed=range(6)", *args, *launch,
           f"hydra.sweep.dir={sweep}")  # fmt: skip
    lines = status(sweep)
    assert lines[0] == f"sweep {sweep}: 6 jobs: 2 finished, 2 partial, 2 never started"
    rows = [line.split()[:4] for line in lines[2:8]]
    assert rows == [
        ["0", "finished", "4/4", "-"],
        ["1", "finished", "4/4", "-"],
        ["2", "partial", "2/4", "1"],
        ["3", "partial", "2/4", "1"],
        ["4", "never", "started", "0/4"],
        ["5", "never", "started", "0/4"],
    ]
    finished = {n: (d / "metrics.mcap").read_bytes() for n, d in jobs(sweep).items() if n < 2}
    command = lines[-1].strip()
    assert command.startswith("python -m hrl_trpo -m") and "resume=true" in command
    proc = subprocess.run(command.replace("python", sys.executable, 1), shell=True,
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert status(sweep)[0] == f"sweep {sweep}: 6 jobs: 6 finished"
    for n, directory in jobs(sweep).items():
        run(make_cfg(*args, f"seed={n}"), tmp_path / f"alone{n}", progress=False)
        assert_same_records(tmp_path / f"alone{n}", directory)
        if n < 2:
            assert (directory / "metrics.mcap").read_bytes() == finished[n]


def jobs(sweep: Path) -> dict[int, Path]:
    return {int(p.name.split("_")[0]): p for p in sweep.iterdir() if p.is_dir()}


def files_of(directory: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(directory)): p.read_bytes() for p in directory.rglob("*") if p.is_file()
    }


@pytest.mark.slow
def test_resume_refuses_a_running_run_and_another_config_touching_nothing(tmp_path) -> None:
    args = ("iterations=4", "checkpoint_interval_s=0", "algo.batch_steps=300")
    killed(tmp_path, 2, *args, f"hydra.run.dir={tmp_path / 'r'}")
    before = files_of(tmp_path / "r")
    proc = cli(*args, "algo.delta=0.5", "resume=true", f"hydra.run.dir={tmp_path / 'r'}")
    assert proc.returncode == 2
    assert proc.stderr.splitlines()[-1].startswith("hrl_trpo: error: resume=true: ")
    assert "another config (algo.delta=0.01 there, 0.5 now)" in proc.stderr
    fd = claim(tmp_path / "r", "hydra.run.dir", "run", resume=True)  # as a running run holds it
    try:
        proc = cli(*args, "resume=true", f"hydra.run.dir={tmp_path / 'r'}")
    finally:
        os.close(fd)
    assert proc.returncode == 2
    assert proc.stderr.splitlines()[-1].endswith(
        "is in use by a run that is still running; nothing in it was touched"
    )
    assert files_of(tmp_path / "r") == before
    assert cli(*args, "resume=true", f"hydra.run.dir={tmp_path / 'r'}").returncode == 0


@pytest.mark.slow
def test_the_command_refuses_a_finished_run_cut_at_its_end_in_one_line(tmp_path) -> None:
    args = ("iterations=2", "algo.batch_steps=100", f"hydra.run.dir={tmp_path / 'r'}")
    assert cli(*args).returncode == 0
    log = tmp_path / "r" / METRICS_FILE
    log.write_bytes(log.read_bytes()[:-20])
    before = files_of(tmp_path / "r")
    proc = cli(*args, "resume=true")
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert lines[-1].startswith("hrl_trpo: error: resume=true: ") and "damaged" in lines[-1]
    assert str(tmp_path / "r") in lines[-1] and "Traceback" not in proc.stderr
    assert files_of(tmp_path / "r") == before
    assert status(tmp_path / "r")[2].split()[1] == "damaged"


@pytest.mark.slow
def test_the_command_refuses_a_killed_run_whose_log_lost_what_its_checkpoint_covers(
    tmp_path,
) -> None:
    """A killed run's log cut below its checkpoint cannot go on from it: ``resume=true`` refuses
    it in one line before Hydra writes in the directory (its ``.hydra`` files and log untouched),
    and status lists it damaged, with no command to resume it."""
    args = ("iterations=6", "algo.batch_steps=100", "checkpoint_interval_s=0")
    run_dir = f"hydra.run.dir={tmp_path / 'r'}"
    killed(tmp_path, 4, *args, run_dir)
    log = tmp_path / "r" / METRICS_FILE
    log.write_bytes(log.read_bytes()[:3000])
    before = files_of(tmp_path / "r")
    proc = cli(*args, run_dir, "resume=true")
    assert proc.returncode == 2, proc.stderr
    (line,) = proc.stderr.strip().splitlines()
    assert line.startswith("hrl_trpo: error: resume=true: ") and "its checkpoint covers" in line
    assert "resuming after" not in proc.stdout + proc.stderr
    assert files_of(tmp_path / "r") == before
    row = status(tmp_path / "r")
    assert row[2].split()[1] == "damaged" and not any("resume it" in r for r in row), row


@pytest.mark.slow
def test_resume_of_a_sweep_with_other_overrides_is_refused(tmp_path) -> None:
    args = ("iterations=2", "algo.batch_steps=100")
    assert cli("-m", "seed=0,1", *args, f"hydra.sweep.dir={tmp_path}").returncode == 0
    before = files_of(tmp_path)
    proc = cli("-m", "seed=0,2", *args, "resume=true", f"hydra.sweep.dir={tmp_path}")  # 1 gone
    assert proc.returncode == 2
    assert "holds the sweep 'seed=0,1 iterations=2 algo.batch_steps=100'" in proc.stderr
    assert files_of(tmp_path) == before
    longer = ("iterations=3", "algo.batch_steps=100")  # more seeds would be an extension
    proc = cli("-m", "seed=0,1,2", *longer, "resume=true", f"hydra.sweep.dir={tmp_path}")
    assert proc.returncode == 2 and "holds the sweep" in proc.stderr
    assert files_of(tmp_path) == before


@pytest.mark.slow
def test_status_of_a_failed_job_and_of_something_else(tmp_path) -> None:
    args = ("iterations=2", "algo.batch_steps=100", f"hydra.sweep.dir={tmp_path / 's'}")
    proc = cli("-m", "env.id=FaultyCartPole-v1", "+env.kwargs.p=0.0,1.0", *args)
    assert proc.returncode != 0
    lines = status(tmp_path / "s")
    assert lines[0].endswith("2 jobs: 1 finished, 1 failed")
    proc = subprocess.run([sys.executable, "-m", "hrl_trpo.sweeps.status",
                           str(tmp_path / "nothing")],
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [
        f"hrl-trpo-status: error: {str(tmp_path / 'nothing')!r} is not a run or sweep directory "
        "(no multirun.yaml, .hydra)"
    ]


@pytest.mark.parametrize("head", [b"", b"\x89MC"])
def test_a_run_killed_as_it_opened_its_log_starts_over(tmp_path: Path, head: bytes) -> None:
    """A log cut before its magic bytes (a worker killed as its run opened it) holds nothing:
    resume=true sets it aside and trains the run from the start; status calls it partial."""
    from hrl_trpo.logs.checkpoint import inspect_run

    args = ("iterations=3", "seed=2", "algo.batch_steps=300")
    run(make_cfg(*args), tmp_path / "whole", progress=False)
    cut = tmp_path / "cut"
    cut.mkdir()
    (cut / METRICS_FILE).write_bytes(head)
    assert inspect_run(cut).kind == "partial"
    run(make_cfg(*args, "resume=true"), cut, progress=False)
    assert_same_records(tmp_path / "whole", cut)
    assert (cut / f"{METRICS_FILE}.replaced-1").read_bytes() == head


def test_a_log_whose_magic_is_damaged_is_not_taken_for_a_cut_one(tmp_path: Path) -> None:
    from hrl_trpo.logs.checkpoint import inspect_run

    run(make_cfg("iterations=2", "algo.batch_steps=300"), tmp_path / "r", progress=False)
    log = tmp_path / "r" / METRICS_FILE
    data = bytearray(log.read_bytes())
    data[1] ^= 0x01  # the second magic byte
    log.write_bytes(bytes(data))
    assert inspect_run(tmp_path / "r").kind == "damaged"
    (tmp_path / "s").mkdir()
    (tmp_path / "s" / METRICS_FILE).write_bytes(b"\x89MD")  # not a prefix of the magic
    assert inspect_run(tmp_path / "s").kind == "damaged"
