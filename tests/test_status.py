"""``hrl-trpo-status``: its help, what it lists for a search directory, and a finished run whose
log's end is damaged."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import optuna
import pytest
from omegaconf import OmegaConf

from hrl_trpo.logs import DONE_FILE, METRICS_FILE
from hrl_trpo.sweeps import status
from hrl_trpo.sweeps.search import STUDY_FILE, search_space
from hrl_trpo.sweeps.status import job_dirs
from tests.helpers import cli


def test_help_shows_the_whole_description(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as stop:
        status.main(["--help"])
    assert stop.value.code == 0
    shown = " ".join(capsys.readouterr().out.split())
    for paragraph in (status.__doc__ or "").replace("``", "").split("\n\n"):
        assert " ".join(paragraph.split()) in shown
    assert "job by job, and the command that resumes it." in shown


SEARCH = ("-m", "experiment=tune_wgppi", "iterations=2", "algo.batch_steps=100",
          "hydra.sweeper.n_trials=2", "hydra.sweeper.n_jobs=2", "hydra.sweeper.seeds=2",
          "hydra.sweeper.fresh_seeds=1")  # fmt: skip


@pytest.fixture(scope="module")
def search(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished tiny search: trials 0 and 1 of 2 seeds each (jobs 0-3), the baseline and the
    best on fresh seed 1000 (jobs 900000 and 1000000 + ...)."""
    sweep = tmp_path_factory.mktemp("status") / "search"
    proc = cli(*SEARCH, f"hydra.sweep.dir={sweep}", timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return sweep


def status_of(directory: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hrl_trpo.sweeps.status", str(directory)],
                          capture_output=True, text=True, timeout=120)  # fmt: skip


def study_of(sweep: Path) -> optuna.Study:
    return optuna.load_study(study_name="search", storage=f"sqlite:///{sweep / STUDY_FILE}")


def overrides(trial: optuna.trial.FrozenTrial) -> str:
    """A trial's parameters as its jobs' overrides (as hrl_trpo.sweeps.search writes them)."""
    return " ".join(
        f"{k}={v!r}" if isinstance(v, float) else f"{k}={v}" for k, v in trial.params.items()
    )


@pytest.mark.slow
def test_a_search_lists_its_trials_with_their_params_values_and_jobs(search, tmp_path) -> None:
    """Job 2 killed mid-run (its log cut, no done.json), job 3 never started, and a trial
    asked but never told (trial 2, as a search stopped while its jobs ran leaves it): each
    trial with its state, parameters and value, its seeds' jobs with theirs, then the fresh
    seeds' jobs and the command that continues the search."""
    sweep = tmp_path / "search"
    shutil.copytree(search, sweep)
    dirs = job_dirs(sweep)
    log = dirs[2] / "metrics.mcap"  # as a kill leaves it: cut before its tables, no done.json
    log.write_bytes(log.read_bytes()[: log.read_bytes().find(b"PAR1") // 2])
    (dirs[2] / DONE_FILE).unlink()
    shutil.rmtree(dirs[3])
    study = study_of(sweep)
    space = {
        k: str(v) for k, v in OmegaConf.load(sweep / "multirun.yaml").hydra.sweeper.params.items()
    }
    study.ask(search_space(space))
    trials = study.trials
    proc = status_of(sweep)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[0] == (
        f"search {sweep}: study 'search', objective auc (maximize): 3 trials: 2 complete, "
        "1 unfinished; 8 jobs: 4 finished, 1 partial, 3 never started"
    )
    assert lines[1].split() == ["job", "state", "iterations", "checkpoint", "directory"]
    for t in trials[:2]:
        assert f"  trial {t.number}: complete, auc = {t.value:.6g}: {overrides(t)}" in lines
    assert f"  trial 2: unfinished: {overrides(trials[2])}" in lines
    rows = {line.split()[0]: line.split() for line in lines if line[:9].strip().isdigit()}
    assert rows["0"][1:3] == ["finished", "2/2"] and rows["0"][4] == dirs[0].name
    assert rows["1"][1:3] == ["finished", "2/2"]
    assert rows["2"][1] == "partial"
    assert rows["3"][1:4] == ["never", "started", "0/2"] and rows["3"][-1] == "-"
    assert rows["4"][1:3] == ["never", "started"] and rows["5"][1:3] == ["never", "started"]
    fresh = study.user_attrs["fresh"]
    for num in (*fresh["baseline_jobs"], *fresh["best_jobs"]):
        assert rows[str(num)][1:3] == ["finished", "2/2"]
    assert f"  best (trial {fresh['trial']}) on fresh seed 1000" in lines
    assert lines[-1].strip() == (
        "python -m hrl_trpo -m experiment=tune_wgppi iterations=2 algo.batch_steps=100 "
        "hydra.sweeper.n_trials=2 hydra.sweeper.n_jobs=2 hydra.sweeper.seeds=2 "
        f"hydra.sweeper.fresh_seeds=1 hydra.sweep.dir={sweep}"
    )
    assert "Traceback" not in proc.stderr


@pytest.mark.slow
def test_a_search_whose_study_cannot_be_read_lists_its_job_directories(search, tmp_path) -> None:
    sweep = tmp_path / "search"
    shutil.copytree(search, sweep)
    (sweep / STUDY_FILE).unlink()
    proc = status_of(sweep)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[0] == (
        f"search {sweep}: its study cannot be read ({sweep / STUDY_FILE} does not exist); "
        "6 jobs: 6 finished"
    )
    assert "  job directories" in lines
    assert not (sweep / STUDY_FILE).exists()  # reading it made none
    (sweep / STUDY_FILE).write_bytes(b"not a database")
    proc = status_of(sweep)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith(f"search {sweep}: its study cannot be read (")
    assert (sweep / STUDY_FILE).read_bytes() == b"not a database"
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ("hydra: [unclosed\n", " cannot be read: "),
        (  # another sweeper's search space, which Hydra's basic sweeper cannot expand
            "hydra:\n  sweeper:\n    params:\n      algo.delta: interval(0, 1)\n"
            "  overrides:\n    task: []\n",
            ": cannot list its jobs: BasicSweeper does not support sweep type : INTERVAL_SWEEP",
        ),
    ],
)
def test_a_multirun_yaml_it_cannot_list_is_one_error_line(tmp_path, text: str, reason: str) -> None:
    (tmp_path / "multirun.yaml").write_text(text)
    proc = status_of(tmp_path)
    assert proc.returncode == 2
    (line,) = proc.stderr.splitlines()
    assert line.startswith(f"hrl-trpo-status: error: {str(tmp_path / 'multirun.yaml')!r}{reason}")


@pytest.mark.parametrize("cut", [1, 8, 200], ids=["1_byte", "its_magic", "its_summary"])
def test_a_finished_run_whose_log_lost_its_end_is_listed_damaged(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], cut: int
) -> None:
    """Not partial, with no command to resume it (resume=true refuses it): damaged, its
    iterations on record, and what is wrong with it."""
    from hydra import compose, initialize_config_dir

    from hrl_trpo.app.run import run
    from hrl_trpo.config import CONF_DIR

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose("config", overrides=["iterations=2", "algo.batch_steps=100"])
    run(cfg, tmp_path, progress=False)
    log = tmp_path / METRICS_FILE
    log.write_bytes(log.read_bytes()[:-cut])
    status.main([str(tmp_path)])
    lines = capsys.readouterr().out.splitlines()
    row = lines[2].split()
    assert row[1] == "damaged" and row[2].startswith("2/"), lines
    assert METRICS_FILE in lines[3] and "resume it:" not in lines, lines
