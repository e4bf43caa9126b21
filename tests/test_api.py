"""The Python API (hrl_trpo/api.py): ``train`` logs what the command line logs, ``sweep`` is the
command line's sweep, ``load`` reads both, bad input is a one-line ``UserError``, and the
example of docs/api.md (and the README's lines of it) runs as written."""

from __future__ import annotations

import logging
import os
import subprocess
import sys
from pathlib import Path

import pytest

import hrl_trpo
from hrl_trpo.api import _override
from hrl_trpo.logs.mcaplog import read_run
from hrl_trpo.shared import TIMING

ROOT = Path(__file__).resolve().parent.parent
TINY = ["iterations=2", "algo.batch_steps=60", "torch_threads=1"]


def test_import_loads_no_heavy_package_until_the_api_is_used() -> None:
    script = (
        "import sys, hrl_trpo\n"
        "heavy = ('torch', 'hydra', 'pandas', 'omegaconf', 'hrl_trpo.api')\n"
        "print(sorted(m for m in heavy if m in sys.modules))\n"
        "hrl_trpo.train\n"
        "print('hrl_trpo.api' in sys.modules, sorted(set(hrl_trpo.__all__) - set(dir(hrl_trpo))))"
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True)
    assert out.stdout.splitlines() == ["[]", "True []"]
    with pytest.raises(AttributeError, match="no attribute 'trian'"):
        hrl_trpo.trian  # noqa: B018


def test_train_returns_the_run_and_its_records(tmp_path) -> None:
    run = hrl_trpo.train(*TINY, out_dir=tmp_path / "r", progress=False, seed=4)
    assert run.log_path == tmp_path / "r" / "metrics.mcap" and run.log_path.is_file()
    assert run.summary.iterations == 2 and list(run.iterations["iteration"]) == [0, 1]
    assert run.summary.env_steps == run.iterations["env_steps"].iloc[-1] >= 120
    assert run.summary.episodes == len(run.episodes) > 0
    assert run.data.config["seed"] == 4 and run.data.overrides == [*TINY, "seed=4"]
    loaded = hrl_trpo.load(tmp_path / "r")
    assert list(loaded.runs["status"]) == ["ok"] and list(loaded.runs["seed"]) == [4]
    assert loaded.frame["return_mean"].tolist() == run.iterations["return_mean"].tolist()


def test_train_writes_to_the_clis_run_dir_by_default(tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    run = hrl_trpo.train(*TINY, progress=False)
    assert run.out_dir.parts[0] == "runs" and len(run.out_dir.parts) == 3
    assert (tmp_path / run.log_path).is_file()
    other = hrl_trpo.train(*TINY, "hydra.run.dir=elsewhere", progress=False)
    assert other.out_dir == Path("elsewhere") and other.data.overrides == TINY


def test_progress_lines_are_printed_when_asked(tmp_path, capsys, monkeypatch) -> None:
    """Where logging is unconfigured (a notebook), ``progress=True`` prints the run's progress
    lines and its ``done`` line on stdout, for the call only; ``progress=False`` prints none."""
    monkeypatch.setattr(logging.getLogger(), "handlers", [])  # no handler, as in a notebook
    hrl_trpo.train(*TINY, out_dir=tmp_path / "quiet", progress=False)
    assert capsys.readouterr().out == ""
    hrl_trpo.train(*TINY, out_dir=tmp_path / "loud")
    lines = capsys.readouterr().out.splitlines()
    assert [line.split()[:2] for line in lines[:2]] == [["iter", "1/2"], ["iter", "2/2"]]
    assert lines[2].startswith("done ") and lines[2].endswith(str(tmp_path / "loud"))
    logging.getLogger("hrl_trpo").warning("probe")  # the console handler is gone again
    assert "probe" not in capsys.readouterr().out


@pytest.mark.parametrize(
    ("overrides", "settings", "message"),
    [
        (["algo.dleta=0.1"], {}, "has no key 'dleta'; did you mean algo.delta?"),
        (["iterations=abc"], {}, "Value 'abc' of type 'str' could not be converted to Integer"),
        (["algo=nope"], {}, "Could not find 'algo/nope' (available: centred,"),
        ([], {"algo.delta": -1}, "algo.delta=-1.0 is invalid: must be finite and > 0"),
        (["experiment=fig3_2"], {}, "run it with hrl_trpo.sweep('experiment=fig3_2')"),
        (["seed=0,1"], {}, "'seed=0,1': a list of values is a sweep"),
        ([3], {}, "an override is a string such as 'algo=knn'; got 3"),
    ],
)
def test_bad_input_to_train_is_one_line_naming_it(
    tmp_path, overrides: list, settings: dict, message: str
) -> None:
    with pytest.raises(hrl_trpo.UserError) as caught:
        hrl_trpo.train(*overrides, out_dir=tmp_path / "r", progress=False, **settings)
    text = str(caught.value)
    assert message in text and "\n" not in text
    assert not (tmp_path / "r").exists()


def test_a_used_directory_is_refused_and_kept(tmp_path) -> None:
    first = hrl_trpo.train(*TINY, out_dir=tmp_path, progress=False)
    before = first.log_path.read_bytes()
    with pytest.raises(hrl_trpo.UserError, match="already exists"):
        hrl_trpo.train(*TINY, out_dir=tmp_path, progress=False, seed=1)
    assert first.log_path.read_bytes() == before


def test_keyword_settings_are_overrides() -> None:
    assert _override("iterations", 5) == "iterations=5"
    assert _override("resume", True) == "resume=true"
    assert _override("checkpoint_interval_s", None) == "checkpoint_interval_s=null"
    assert _override("policy.hidden", [32, 32]) == "policy.hidden=[32,32]"
    assert _override("algo.delta", 0.01) == "algo.delta=0.01"


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"seeds": 0}, "seeds=0 is invalid: must be >= 1"),
        ({"seeds": []}, "seeds=[] is invalid"),
        ({"seeds": ["a"]}, "seeds=['a'] is invalid"),
        ({"seeds": 2.5}, "seeds=2.5 is invalid"),
        ({"seeds": 2, "seed": 3}, "seeds=2 and a seed= override both given"),
        ({"workers": 0}, "workers=0 is invalid"),
        ({"out_dir": "a", "hydra.sweep.dir": "b"}, "out_dir='a' and 'hydra.sweep.dir=b' both"),
    ],
)
def test_bad_arguments_to_sweep_are_refused_before_it_starts(
    tmp_path, monkeypatch, kwargs: dict, message: str
) -> None:
    monkeypatch.chdir(tmp_path)
    overrides = [f"{k}={v}" for k, v in kwargs.items() if "." in k]
    kwargs = {k: v for k, v in kwargs.items() if "." not in k}
    with pytest.raises(hrl_trpo.UserError) as caught:
        hrl_trpo.sweep(*overrides, progress=False, **kwargs)
    assert message in str(caught.value)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("dirs", "kwargs", "message"),
    [
        (("nowhere",), {}, "sweep dir 'nowhere' does not exist or is not a directory"),
        ((), {}, "load() needs a run or sweep directory"),
        ((3,), {}, "a directory is a str or Path; got 3"),
        ((".",), {"incomplete": "maybe"}, "incomplete='maybe' is invalid: one of exclude,"),
    ],
)
def test_bad_input_to_load_is_one_line_naming_it(
    tmp_path, monkeypatch, dirs: tuple, kwargs: dict, message: str
) -> None:
    monkeypatch.chdir(tmp_path)
    with pytest.raises(hrl_trpo.UserError) as caught:
        hrl_trpo.load(*dirs, **kwargs)
    assert message in str(caught.value)


@pytest.mark.slow
def test_train_logs_what_the_command_line_logs(tmp_path) -> None:
    """The same overrides through ``train`` and ``python -m hrl_trpo``: the same config, the
    same overrides attached, the same records bit for bit (timings aside)."""
    args = [*TINY, "algo=knn", "seed=2"]
    ours = hrl_trpo.train(*args, out_dir=tmp_path / "api", progress=False).data
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
    cli = subprocess.run(
        [sys.executable, "-m", "hrl_trpo", *args, f"hydra.run.dir={tmp_path / 'cli'}"],
        capture_output=True, text=True, env=env, timeout=240,
    )  # fmt: skip
    assert cli.returncode == 0, cli.stderr
    theirs = read_run(tmp_path / "cli" / "metrics.mcap")
    assert ours.config == theirs.config and ours.overrides == theirs.overrides == args
    assert ours.iterations.drop(columns=list(TIMING)).equals(
        theirs.iterations.drop(columns=list(TIMING))
    )
    assert ours.episodes.equals(theirs.episodes)


@pytest.mark.slow
def test_sweep_is_the_command_lines_sweep(tmp_path, capsys) -> None:
    """Two seeds through the CLI's seed-group launcher: its directory (``multirun.yaml``, one
    job directory per seed), its lines echoed, and each seed's records those of ``train``."""
    swept = hrl_trpo.sweep(*TINY, seeds=[0, 3], out_dir=tmp_path / "s", workers=1)
    assert "Launching 2 jobs" in capsys.readouterr().out
    assert (tmp_path / "s" / "multirun.yaml").is_file()
    assert sorted(swept.runs["seed"]) == [0, 3] and set(swept.runs["status"]) == {"ok"}
    alone = hrl_trpo.train(*TINY, out_dir=tmp_path / "alone", progress=False, seed=3)
    seed3 = swept.frame[swept.frame["seed"] == 3].reset_index(drop=True)
    assert seed3["return_mean"].tolist() == alone.iterations["return_mean"].tolist()
    assert seed3["env_steps"].tolist() == alone.iterations["env_steps"].tolist()
    with pytest.raises(hrl_trpo.UserError) as caught:
        hrl_trpo.sweep("algo.dleta=1", seeds=2, out_dir=tmp_path / "bad", progress=False)
    assert "has no key 'dleta'; did you mean algo.delta?" in str(caught.value)
    assert not (tmp_path / "bad" / "multirun.yaml").exists()


def python_block(text: str, after: str) -> str:
    """The first python block of ``text`` after the line ``after``."""
    return text.split(f"{after}\n", 1)[1].split("```python\n", 1)[1].split("```", 1)[0]


@pytest.mark.slow
def test_the_docs_example_runs_as_written(tmp_path, monkeypatch, capsys) -> None:
    example = python_block((ROOT / "docs" / "api.md").read_text(), "## Example")
    monkeypatch.chdir(tmp_path)
    exec(compile(example, "docs/api.md", "exec"), {})
    printed = capsys.readouterr().out
    assert "has no key 'dleta'; did you mean algo.delta?" in printed
    assert (tmp_path / "runs" / "api" / "knn" / "metrics.mcap").is_file()
    assert len(list((tmp_path / "runs" / "api" / "sweep").glob("*/metrics.mcap"))) == 4


def test_the_readmes_example_is_the_docs_example() -> None:
    """Every line of the README's API example is a line of docs/api.md's, which runs."""
    readme = python_block((ROOT / "README.md").read_text(), "## Python API")
    example = python_block((ROOT / "docs" / "api.md").read_text(), "## Example")
    lines = {line.strip() for line in example.splitlines()}
    code = [line.strip() for line in readme.splitlines() if line.strip()]
    assert len(code) >= 2 and any("hrl_trpo.train(" in line for line in code)
    for line in code:
        assert line.split("  #")[0].strip() in {x.split("  #")[0].strip() for x in lines}, line
