"""``python -m hrl_trpo.report`` on a tiny real sweep of ``python -m hrl_trpo``, and its errors."""

from __future__ import annotations

import dataclasses
import re
import subprocess
import sys
from pathlib import Path

import pytest

from hrl_trpo.report.build import make_report
from hrl_trpo.report.config import ReportConfig

pytestmark = pytest.mark.slow  # subprocesses: `pytest -m "not slow"` skips them


def run(args: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", *args], cwd=cwd, capture_output=True, text=True, timeout=300
    )


@pytest.fixture(scope="module")
def real_sweep(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two seeds of vanilla TRPO on CartPole-v0, 3 iterations of >= 200 steps."""
    root = tmp_path_factory.mktemp("real")
    sweep = root / "sweep"
    args = ["hrl_trpo", "-m", "seed=0,1", "iterations=3", "algo.batch_steps=200"]
    done = run([*args, f"hydra.sweep.dir={sweep}"], root)
    assert done.returncode == 0, done.stderr
    return sweep


def test_cli_writes_the_report_of_a_real_sweep(real_sweep: Path, tmp_path: Path) -> None:
    done = run(
        ["hrl_trpo.report", f"sweep_dirs=[{real_sweep}]", "name=tiny", "export=csv"], tmp_path
    )
    assert done.returncode == 0, done.stderr
    out = tmp_path / "reports" / "tiny"
    text = (out / "report.md").read_text()
    for stem in ("runs_return_vs_iteration", "runs_return_vs_env_steps"):
        for suffix in (".png", ".pdf"):
            assert (out / (stem + suffix)).stat().st_size > 1000
        assert f"]({stem}.png)" in text
    assert "python -m hrl_trpo -m seed=0,1 iterations=3 algo.batch_steps=200" in text
    # run counts as the report gives them: per method, per config, over the whole report
    assert "Runs per method: vanilla: 2." in text
    assert "<summary>vanilla on CartPole-v0: seeds 0-1 (resolved config" in text
    assert re.search(
        r"^2 runs found under `[^`]+`; 2 used in the curves and statistics, 0 left", text, re.M
    )
    assert re.search(r"^\| vanilla \| 2 \| ", text, re.M)  # the summary table's runs column
    # both runs ran one torch: one version, not split into "<version> (<n> runs)"
    assert re.search(r"^\| torch \| 2\.[^|()]* \|$", text, re.M), text
    assert (out / "iterations.csv").is_file() and (out / "runs.csv").is_file()
    assert not (tmp_path / "runs").exists() and not (out / ".hydra").exists()


def test_figures_of_a_real_sweep(real_sweep: Path, tmp_path: Path, caplog) -> None:
    with caplog.at_level("INFO", logger="hrl_trpo.report"):
        report = make_report(ReportConfig(sweep_dirs=str(real_sweep)), tmp_path)
    said = [r.getMessage() for r in caplog.records]  # a long report shows its stages as it goes
    assert said[0] == f"reading the runs under {real_sweep}"
    (result,) = report.results
    assert f"{result.spec.key}: statistics and figures" in said
    assert result.seeds == {"vanilla": 2} and result.envs == ["CartPole-v0"]
    for fig in result.figures.values():
        assert [len(ax.get_lines()) for ax in fig.axes] == [1]
    (panel,) = result.panels
    assert panel.length == 3 and len(panel.per_run) == 2


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("sweep_dirs=[/no/such/dir]", "sweep_dirs='/no/such/dir' is invalid: no such directory"),
        ("sweep_dir=x", "'sweep_dir' is not a key of the report: did you mean sweep_dirs"),
        ("nmae=x", "did you mean name?"),
        ("thresholds.MyEnv-v0=400", "thresholds has no entry 'MyEnv-v0': add one with +thresholds"),
    ],
)
def test_cli_user_mistakes_give_one_line(override: str, message: str, tmp_path: Path) -> None:
    done = run(["hrl_trpo.report", override], tmp_path)
    assert done.returncode != 0
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hrl_trpo.report: error:"), done.stderr
    assert message in lines[0]
    assert not (tmp_path / "reports").exists()


def test_directories_on_the_command_line_are_the_sweep_dirs(
    real_sweep: Path, tmp_path: Path
) -> None:
    """``hrl_trpo.report DIR...``: a sweep root and a job directory (its name holds ``=`` and
    ``,``) beside overrides, as ``sweep_dirs=[...]``; a missing one is named in one line."""
    job = next(p for p in real_sweep.iterdir() if p.name.startswith("0_"))
    assert "=" in job.name
    done = run(["hrl_trpo.report", str(real_sweep), "name=both"], tmp_path)
    assert done.returncode == 0, done.stderr
    text = (tmp_path / "reports" / "both" / "report.md").read_text()
    assert "Runs per method: vanilla: 2." in text
    done = run(["hrl_trpo.report", "name=one", str(job)], tmp_path)
    assert done.returncode == 0, done.stderr
    one = (tmp_path / "reports" / "one" / "report.md").read_text()
    assert "Runs per method: vanilla: 1." in one
    for args, message in [
        (["no/such/dir"], "sweep_dirs='no/such/dir' is invalid: no such directory"),
        ([str(real_sweep), f"sweep_dirs=[{real_sweep}]"], "both name sweeps: give one of them"),
    ]:
        done = run(["hrl_trpo.report", *args, "name=bad"], tmp_path)
        lines = done.stderr.strip().splitlines()
        assert done.returncode == 2 and len(lines) == 1, done.stderr
        assert lines[0].startswith("hrl_trpo.report: error:") and message in lines[0]
    assert not (tmp_path / "reports" / "bad").exists()


def test_help_is_written_for_users(tmp_path: Path) -> None:
    """What the report does, its usage, every key of the schema with its default, examples;
    none of Hydra's internal ``*_schema`` entries; nothing written."""
    done = run(["hrl_trpo.report", "--help"], tmp_path)
    assert done.returncode == 0, done.stderr
    out = done.stdout
    assert out.startswith("usage: hrl-trpo-report DIR... [key=value ...]")
    assert "_schema" not in out and "Examples:" in out and "powered by Hydra" not in out
    for f in dataclasses.fields(ReportConfig):
        assert re.search(rf"^  {f.name}=\S", out, re.M), f.name
    for default in ("name=report", "band=sd", "smooth=0", "sweep_dirs=(required)",
                    "return_bounds={CartPole-v0: [0.0, 200.0]"):  # fmt: skip
        assert default in out, default
    assert max(len(line) for line in out.splitlines()) <= 100
    assert run(["hrl_trpo.report", "figure=fig3_1", "-h"], tmp_path).stdout == out
    assert list(tmp_path.iterdir()) == []
