"""reproduce.sh end to end at the smoke scale: every figure's sweep and report."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # subprocesses: `pytest -m "not slow"` skips them

ROOT = Path(__file__).resolve().parent.parent
FIGURES = ["fig2_3", "fig3_1", "fig3_2", "fig3_3", "fig3_4", "fig4_2", "puddle"]


def reproduce(tmp_path: Path, *args: str, **env: str) -> subprocess.CompletedProcess:
    environ = {
        **os.environ,
        "RUNS": str(tmp_path / "runs"),
        "REPORTS": str(tmp_path / "rep"),
        "PYTHON": sys.executable,
        "JOBS": "2",
        **env,
    }
    environ.pop("HYDRA_FULL_ERROR", None)
    return subprocess.run(
        ["bash", str(ROOT / "reproduce.sh"), *args],
        cwd=ROOT,
        env=environ,
        capture_output=True,
        text=True,
        timeout=1200,
    )


def test_smoke_profile_regenerates_every_figure(tmp_path: Path) -> None:
    proc = reproduce(tmp_path, "smoke")
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    for i, fig in enumerate(FIGURES, 1):
        assert f"[{i}/{len(FIGURES)}] {fig} done" in proc.stdout
        report = tmp_path / "rep" / "smoke" / fig / "report.md"
        assert report.is_file() and report.read_text().startswith(f"# Report `smoke/{fig}`")
        assert list(report.parent.glob("*.png")) and list(report.parent.glob("*.pdf"))
    arm = tmp_path / "runs" / "smoke" / "fig2_3.algo.gamma-0.9999"  # its split claim's arm
    assert len(list(arm.glob("*/metrics.mcap"))) == 2
    (split,) = json.loads((tmp_path / "rep" / "smoke" / "fig2_3" / "claims.json").read_text())[
        "tests"
    ]
    assert (split["variant"], split["reference"]) == (
        "vanilla [algo.gamma=0.9999]",
        "vanilla [algo.gamma=0.99]",
    )
    assert "remain" in proc.stdout and "smoke finished" in proc.stdout
    assert "beyond" not in proc.stdout  # the beyond target is never part of the default


def test_the_beyond_target_runs_its_presets_and_reports_their_claims(tmp_path: Path) -> None:
    proc = reproduce(tmp_path, "smoke", "beyond_ppo")
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    for i, fig in enumerate(["beyond_ppo_knn", "beyond_ppo_wgppi"], 1):
        assert f"[{i}/2] {fig} done" in proc.stdout
        assert len(list((tmp_path / "runs" / "smoke" / fig).glob("*/metrics.mcap"))) == 12
        claims = json.loads((tmp_path / "rep" / "smoke" / fig / "claims.json").read_text())
        assert {t["env"] for t in claims["tests"]} == {"CartPole-v0", "CartPole-v1", "Acrobot-v1"}
        assert "helps PPO" in claims["tests"][0]["claim"]


@pytest.mark.parametrize("figure", ["fig9_9", "../config", "fig3_1/"])
def test_unknown_figure_is_refused_before_anything_runs(tmp_path: Path, figure: str) -> None:
    proc = reproduce(tmp_path, "quick", figure)
    assert proc.returncode == 2 and f"unknown figure '{figure}'" in proc.stderr
    assert not (tmp_path / "runs").exists()


@pytest.mark.parametrize("flag", ["--help", "-h"])
def test_help_prints_the_usage_and_runs_nothing(tmp_path: Path, flag: str) -> None:
    proc = reproduce(tmp_path, flag)
    assert proc.returncode == 0 and proc.stderr == ""
    lines = proc.stdout.splitlines()
    assert lines[0].startswith("Reproduce the thesis's experiments")
    assert "  ./reproduce.sh [PROFILE] [FIGURE ...]" in lines
    assert any(line.startswith("PROFILE  full") for line in lines)
    assert not any(line.startswith("#") or "set -euo" in line for line in lines)
    assert not (tmp_path / "runs").exists() and not (tmp_path / "rep").exists()


def test_an_unknown_option_is_refused_in_one_line(tmp_path: Path) -> None:
    proc = reproduce(tmp_path, "--quick")
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.splitlines() == [
        "reproduce.sh: unknown option '--quick' (./reproduce.sh --help gives the usage)"
    ]
    assert not (tmp_path / "runs").exists()


@pytest.mark.parametrize("extra", ["algo.delta=-1", "algo.nonsense=1"])
def test_a_refused_sweep_stops_the_script_in_one_line(tmp_path: Path, extra: str) -> None:
    """A bad ``EXTRA`` is the sweep's refusal, exit status 2: its one line, nothing written."""
    proc = reproduce(tmp_path, "smoke", "fig3_2", "fig4_2", EXTRA=extra)
    assert proc.returncode == 2
    (line,) = proc.stderr.splitlines()
    assert line.startswith("hrl_trpo: error:") and extra.split("=")[0] in line
    assert "fig4_2" not in proc.stdout and not (tmp_path / "runs" / "smoke" / "fig3_2").exists()


def test_a_refused_sweep_puts_back_the_one_it_moved_aside(tmp_path: Path) -> None:
    assert reproduce(tmp_path, "smoke", "fig3_2").returncode == 0
    sweep = tmp_path / "runs" / "smoke" / "fig3_2"
    logs = {p: p.read_bytes() for p in sweep.glob("*/metrics.mcap")}
    proc = reproduce(tmp_path, "smoke", "fig3_2", EXTRA="algo.dleta=1")
    assert proc.returncode == 2 and "algo.dleta" in proc.stderr
    assert "is back where it was" in proc.stdout
    assert {p: p.read_bytes() for p in sweep.glob("*/metrics.mcap")} == logs
    assert not list(sweep.parent.glob("fig3_2.old.*"))


def test_a_failing_job_stops_the_script_with_its_message(tmp_path: Path) -> None:
    """A job that fails as it runs (a bad value in an episode) is not a refusal: exit status
    1, the sweep's runs kept, the next figure not started."""
    faulty = "env.id=FaultyCartPole-v1 +env.kwargs={p:0.3} env.on_fault=fail"
    proc = reproduce(tmp_path, "smoke", "fig3_2", "fig4_2", EXTRA=faulty)
    assert proc.returncode == 1, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "fig3_2 failed" in proc.stderr and "fig4_2" not in proc.stdout
    assert (tmp_path / "runs" / "smoke" / "fig3_2").is_dir()


def test_an_undecided_claim_gets_seeds_up_to_the_next_look_and_stops_at_the_cap(
    tmp_path: Path,
) -> None:
    """Fig. 3.2 at its 50 seeds (tiny runs) with alpha = 1e-12: at the first look no outcome of
    50 pairs can reach its level, so the claim is undecided whatever the runs give; seeds 50-99
    run as their own sweep, the report is made over both at the last look, and the script stops
    there (100 seeds is the cap)."""
    tiny = "iterations=2 algo.batch_steps=60 env.max_episode_steps=30"
    proc = reproduce(tmp_path, "full", "fig3_2", EXTRA=tiny, REPORT_EXTRA="alpha=1e-12")
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert proc.stdout.count("a claim is undecided") == 1
    assert "fig3_2: a claim is undecided at 50 seeds; adding seeds 50-99" in proc.stdout
    block = tmp_path / "runs" / "full" / "fig3_2.seeds50-99"
    assert len(list(block.glob("*/metrics.mcap"))) == 100  # wgppi and vanilla, 50 seeds each
    seeds = {p.parent.name.rsplit("seed=", 1)[1] for p in block.glob("*/metrics.mcap")}
    assert seeds == {str(s) for s in range(50, 100)}
    (test,) = json.loads((tmp_path / "rep" / "full" / "fig3_2" / "claims.json").read_text())[
        "tests"
    ]
    assert (test["seeds"], test["look"], test["next_seeds"]) == (100, 1, None)
    assert test["looks"] == [50, 100] and test["alpha"] < 1e-12


def test_resume_keeps_a_finished_sweep_and_a_new_run_moves_it_aside(tmp_path: Path) -> None:
    assert reproduce(tmp_path, "smoke", "fig3_2").returncode == 0
    sweep = tmp_path / "runs" / "smoke" / "fig3_2"
    logs = {p: p.read_bytes() for p in sweep.glob("*/metrics.mcap")}
    assert len(logs) == 4  # vanilla and wgppi, 2 seeds each
    proc = reproduce(tmp_path, "smoke", "fig3_2", RESUME="1")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "exists; resuming it (RESUME=1)" in proc.stdout
    assert {p: p.read_bytes() for p in sweep.glob("*/metrics.mcap")} == logs  # none re-run
    assert reproduce(tmp_path, "smoke", "fig3_2").returncode == 0
    assert len(list(sweep.parent.glob("fig3_2.old.*"))) == 1
