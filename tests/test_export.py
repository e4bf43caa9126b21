"""``hrl-trpo-export tensorboard`` (hrl_trpo/report/export.py): the event files of tiny runs,
read back with TensorBoard's own reader, hold each run's logged values at x = its env steps; bad
input is one line, exit status 2, and writes nothing."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

import hrl_trpo
from hrl_trpo.logs.mcaplog import read_run
from hrl_trpo.report.export import main

TINY = ["iterations=3", "algo.batch_steps=60", "torch_threads=1"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A sweep-like folder of two tiny runs: a flat one and a hierarchical one (list columns)."""
    root = tmp_path_factory.mktemp("export") / "runs"
    hrl_trpo.train(*TINY, out_dir=root / "0_seed=0", progress=False)
    hrl_trpo.train(*TINY, "algo=hier", out_dir=root / "1_algo=hier", progress=False, seed=1)
    return root


def logged_scalars(it: pd.DataFrame) -> dict[str, list[float]]:
    """The log's numeric and boolean columns, a list column as one per entry (``_0``, ...)."""
    out: dict[str, list[float]] = {}
    for column in it.columns.drop("iteration"):
        values = it[column].tolist()
        if isinstance(values[0], list):
            for i in range(len(values[0])):
                out[f"{column}_{i}"] = [float(v[i]) for v in values]
        elif isinstance(values[0], int | float | bool):
            out[column] = [float(v) for v in values] if column != "env_steps" else values
    return out


def read_events(event_dir: Path) -> EventAccumulator:
    events = EventAccumulator(str(event_dir), size_guidance={"scalars": 0, "tensors": 0})
    events.Reload()
    return events


def test_every_numeric_column_is_a_scalar_at_the_runs_env_steps(runs, tmp_path, capsys) -> None:
    out = tmp_path / "tb"
    main(["tensorboard", str(runs), "--out", str(out)])
    assert sorted(p.name for p in out.iterdir()) == ["0_seed=0", "1_algo=hier"]
    assert capsys.readouterr().out.splitlines()[-1].startswith("2 runs exported")
    for name in ("0_seed=0", "1_algo=hier"):
        logged = logged_scalars(read_run(runs / name / "metrics.mcap").iterations)
        steps = logged.pop("env_steps")
        events = read_events(out / name)
        assert set(events.Tags()["scalars"]) == set(logged)
        assert {"return_mean", "kl", "entropy", "accepted"} <= set(logged)
        for tag, values in logged.items():
            read = events.Scalars(tag)
            assert [e.step for e in read] == steps
            expected = np.asarray(values, dtype=np.float32)  # TensorBoard stores float32
            np.testing.assert_array_equal([e.value for e in read], expected)
        assert "config/text_summary" in events.Tags()["tensors"]
    hier = read_events(out / "1_algo=hier").Tags()["scalars"]
    assert {"option_usage_0", "option_usage_1"} <= set(hier)  # a list column, one per entry


def test_exporting_again_replaces_the_event_files(runs, tmp_path) -> None:
    out = tmp_path / "tb"
    for _ in range(2):
        main(["tensorboard", str(runs / "0_seed=0"), "--out", str(out)])
    files = list((out / "0_seed=0").iterdir())
    assert len(files) == 1  # a run given alone is named by its own directory
    assert len(read_events(out / "0_seed=0").Scalars("return_mean")) == 3


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["{tmp}/nowhere"], "does not exist"),
        (["{tmp}/empty"], "holds no run"),
        (["{runs}", "--out", "{runs}/0_seed=0/tb"], "inside the run"),
        (["{runs}", "--out", "{runs}"], "inside the run"),
        (["{runs}", "--out", "{tmp}/afile"], "is a file, not a directory"),
        (["{runs}", "--out", "{tmp}/afile/tb"], "cannot be made: "),
        (["{tmp}/damaged"], "has an /iteration record to export"),
    ],
)
def test_bad_input_is_one_line_and_writes_nothing(runs, tmp_path, capsys, args, needle) -> None:
    (tmp_path / "empty").mkdir()
    (tmp_path / "afile").write_text("a file\n")
    damaged = tmp_path / "damaged" / "0_seed=0"
    damaged.mkdir(parents=True)
    for name in ("metrics.mcap", "done.json"):
        (damaged / name).write_bytes(b"garbage")
    before = sorted(runs.rglob("*"))
    argv = [a.format(tmp=tmp_path, runs=runs) for a in args]
    out = [] if "--out" in argv else ["--out", str(tmp_path / "tb")]
    with pytest.raises(SystemExit) as stopped:
        main(["tensorboard", *argv, *out])
    assert stopped.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("hrl-trpo-export: error: ")
    assert needle in err
    assert sorted(runs.rglob("*")) == before and not (tmp_path / "tb").exists()


@pytest.mark.slow
def test_the_module_runs_as_the_console_script(runs, tmp_path) -> None:
    command = [sys.executable, "-m", "hrl_trpo.report.export", "tensorboard", str(runs)]
    done = subprocess.run(
        [*command, "--out", str(tmp_path / "tb")], capture_output=True, text=True, check=True
    )
    assert done.stdout.splitlines()[-1].endswith(f"tensorboard --logdir {tmp_path / 'tb'}")
    assert len(list((tmp_path / "tb" / "1_algo=hier").glob("events.out.tfevents.*"))) == 1
