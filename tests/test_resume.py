"""``resume=true``: a run stopped at any point and resumed logs what it logs uninterrupted; a
finished run is never re-run; a directory of another run, a running one or a damaged one is
refused, touching nothing. In-process here; through kill -9 in :mod:`tests.test_cli_resume`."""

from __future__ import annotations

import logging
from pathlib import Path

import pandas as pd
import pytest
from hydra import compose, initialize_config_dir

import hrl_trpo.logs.recorder as recorder
from hrl_trpo.checkpoint import CHECKPOINT_FILE
from hrl_trpo.config import CONF_DIR, ConfigError
from hrl_trpo.logs import ERROR_FILE, METRICS_FILE
from hrl_trpo.logs.mcaplog import read_run
from hrl_trpo.loop import RunFault
from hrl_trpo.run import RESUME, run, run_group

TIMING = ("wall_time", "sample_seconds", "update_seconds")

ALGOS = {
    "vanilla": ("algo=vanilla", "algo.batch_steps=300"),
    "knn": ("algo=knn", "algo.batch_steps=300"),
    "wgppi": ("algo=wgppi", "algo.memory=3"),
    "hier": ("algo=hier", "algo.outer_steps=2"),
    "hier_wgppi": ("algo=hier_wgppi", "algo.sub_buffer=40", "algo.gate_buffer=30"),
    "swimmer": ("algo=wgppi", "env=swimmer", "algo.batch_steps=1000", "algo.memory=3"),
    "num_envs": ("algo=vanilla", "algo.batch_steps=300", "env.num_envs=3"),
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


def records(directory: Path) -> dict[str, pd.DataFrame]:
    """Every topic of a finished run but ``/resume``, without the timing columns."""
    data = read_run(directory / METRICS_FILE)
    assert not data.salvaged, data.problem
    return {
        topic: df.drop(columns=[c for c in TIMING if c in df])
        for topic, df in data.tables.items()
        if topic != RESUME
    }


def assert_same_records(a: Path, b: Path) -> None:
    ra, rb = records(a), records(b)
    assert ra.keys() == rb.keys()
    for topic in ra:
        pd.testing.assert_frame_equal(ra[topic], rb[topic], obj=topic)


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
    summary = run(make_cfg(*args, "resume=true"), tmp_path / "cut", progress=False)
    assert summary.iterations == 6
    assert_same_records(tmp_path / "whole", tmp_path / "cut")
    resumes = read_run(tmp_path / "cut" / METRICS_FILE).tables[RESUME]
    assert resumes["iteration"].tolist() == [4]  # the checkpoint after iteration 3
    assert not (tmp_path / "cut" / CHECKPOINT_FILE).exists()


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
    run(make_cfg(*args, "resume=true"), tmp_path / "cut", progress=False)
    assert_same_records(tmp_path / "whole", tmp_path / "cut")
    assert RESUME not in read_run(tmp_path / "cut" / METRICS_FILE).tables


def test_resume_refuses_another_config_and_a_damaged_log_touching_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    args = ("iterations=4", "checkpoint_interval_s=0", "algo.batch_steps=200")
    with monkeypatch.context() as m:
        stop_at(m, 2)
        with pytest.raises(KeyboardInterrupt):
            run(make_cfg(*args), tmp_path / "cut", progress=False)
    files = {p.name: p.read_bytes() for p in (tmp_path / "cut").iterdir()}
    with pytest.raises(ConfigError, match=r"another config \(algo.delta=0.01 there, 0.02 now\)"):
        run(make_cfg(*args, "algo.delta=0.02", "resume=true"), tmp_path / "cut", progress=False)
    # what never changes a record may change
    cfg = make_cfg(*args, "checkpoint_interval_s=5", "progress_interval_s=1", "resume=true")
    log = tmp_path / "cut" / METRICS_FILE
    data = bytearray(log.read_bytes())
    data[data.find(b'"return_mean"')] ^= 0x04  # iteration 0's record (chunks are uncompressed)
    log.write_bytes(bytes(data))
    files[METRICS_FILE] = bytes(data)
    with pytest.raises(ConfigError, match="intact messages, its checkpoint covers"):
        run(cfg, tmp_path / "cut", progress=False)
    assert {p.name: p.read_bytes() for p in (tmp_path / "cut").iterdir()} == files


def test_checkpoints_are_taken_at_most_as_often_as_the_interval_says(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import hrl_trpo.run as run_module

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
