"""A refusal writes nothing: a refused command of ``python -m hrl_trpo`` or of the
report ends in one ``<prog>: error: ...`` line naming the bad value, exits non-zero, prints no
traceback and leaves the directory it would have written exactly as it was, byte for byte, so
that the corrected command then runs there.

The CLIs run in this process (their ``main`` with its ``sys.argv``, as tests/test_cli_fuzz.py
runs them): a refusal takes a composition, an interpreter's start-up would take longer. One
case per kind also runs as a subprocess, the user's view of its exit and output.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from hrl_trpo.app import cli
from hrl_trpo.report import __main__ as report_cli
from tests import helpers
from tests.helpers import cli_env, in_process, tree

pytestmark = pytest.mark.slow  # the CLIs through Hydra, and a few tiny runs

TINY = ["iterations=1", "algo.batch_steps=60", "torch_threads=1"]
SEARCH = ["-m", "experiment=tune_wgppi", "hydra.sweeper.n_trials=1", "hydra.sweeper.n_jobs=1",
          "hydra.sweeper.seeds=1", "hydra.sweeper.fresh_seeds=0"]  # fmt: skip
"""A search of one trial of one seed, no fresh seeds: with :data:`TINY`, a few seconds."""


def assert_refused(status: int, out: str, err: str, prog: str, needle: str) -> None:
    """Exit status 2, stderr's last line one error line naming ``needle``, no traceback."""
    lines = [line for line in err.splitlines() if line.strip()]
    assert status == 2, (status, err[-2000:])
    assert lines and lines[-1].startswith(f"{prog}: error: "), err[-2000:]
    assert needle in lines[-1], lines[-1]
    assert "Traceback" not in out + err, err[-2000:]


def assert_refused_writes_nothing(
    root: Path,
    main: Callable[[], None],
    prog: str,
    argv: list[str],
    needle: str,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """``prog *argv``, run in process from ``root``, is refused (:func:`assert_refused`) and
    leaves every path under ``root`` as it was."""
    monkeypatch.chdir(root)
    before = tree(root)
    status, out, err = in_process(main, prog, argv, monkeypatch, capsys)
    assert_refused(status, out, err, prog, needle)
    assert tree(root) == before


def params(space: str) -> str:
    return f"hydra.sweeper.params={{{space}}}"


RUNS = [
    ("plus_key", ["+foo=1", *TINY, "hydra.run.dir={D}"], "foo is not a known key"),
    ("empty_run_dir", ["hydra.run.dir=", *TINY], "hydra.run.dir='' is empty"),
    ("blank_run_dir", ["hydra.run.dir=' '", *TINY], "hydra.run.dir=' ' is empty"),
    ("empty_sweep_dir", ["-m", "seed=0", "hydra.sweep.dir=", *TINY], "hydra.sweep.dir='' is"),
    ("empty_subdir", ["-m", "seed=0", "hydra.sweep.dir={D}", "hydra.sweep.subdir=", *TINY],
     "hydra.sweep.subdir='' is empty"),
    ("sweep_bad_int", ["-m", "seed=a,b", "hydra.sweep.dir={D}", *TINY], "seed=a"),
    ("sweep_bad_choice", ["-m", "algo=vanilla,trop", "hydra.sweep.dir={D}", *TINY], "algo/trop"),
    ("sweep_bad_value", ["-m", "algo.delta=0.01,-1", "hydra.sweep.dir={D}", *TINY],
     "algo.delta=-1.0 is invalid"),
    ("sweep_bool_typed", ["-m", "seed=0,1", "algo=knn", "algo.leave_one_out=7",
                          "hydra.sweep.dir={D}", *TINY], "algo.leave_one_out=7 is invalid"),
    ("sweep_bad_env", ["-m", "seed=0,1", "env.id=NoSuchEnv-v0", "hydra.sweep.dir={D}", *TINY],
     "env.id='NoSuchEnv-v0' cannot be made"),
    ("sweep_unlearnable_env", ["-m", "seed=0,1", "env.id=FrozenLake-v1",
                               "hydra.sweep.dir={D}", *TINY],
     "env.id='FrozenLake-v1' cannot be learned here: only flat Box observations"),
    ("sweep_no_room", ["-m", "seed=0,1", "env.num_envs=3000000", "hydra.sweep.dir={D}", *TINY],
     "env.num_envs=3000000 is invalid: 3000000 sub-envs"),
    ("unknown_option", ["--bogus", *TINY, "hydra.run.dir={D}"], "unknown option '--bogus'"),
    ("sweep_without_m", ["seed=0,1", *TINY, "hydra.run.dir={D}"],
     "Ambiguous value for argument 'seed=0,1': add -m to sweep over it"),
    ("run_dir_is_a_file", [*TINY, "hydra.run.dir={D}/notes.txt"],
     "notes.txt' is a file, not a directory"),
    ("sweep_dir_is_a_file", ["-m", "seed=0,1", *TINY, "hydra.sweep.dir={D}/notes.txt"],
     "notes.txt' is a file, not a directory"),
    ("huge_batch", ["iterations=1", "algo.batch_steps=1000000000000", "hydra.run.dir={D}"],
     "algo.batch_steps=1000000000000 is invalid: its batches may need"),
    ("sweep_huge_batch", ["-m", "seed=0,1", "iterations=1",
                          "algo.batch_steps=99999999999999999999", "hydra.sweep.dir={D}"],
     "algo.batch_steps=99999999999999999999 is invalid: its batches may need"),
    ("sweep_distance_of_gaussians", ["-m", "seed=0,1", "algo=wgppi", "algo.distance=wasserstein2",
                                     "hydra.sweep.dir={D}", *TINY],
     "algo.distance='wasserstein2' needs continuous actions"),
    ("sweep_plus_key", ["-m", "seed=0,1", "+foo=1", "hydra.sweep.dir={D}", *TINY],
     "foo is not a known key"),
    ("sweep_empty_range", ["-m", "seed=range(5,1)", "hydra.sweep.dir={D}", *TINY],
     "seed=range(5,1) sweeps no value"),
    ("sweep_zero_step", ["-m", "seed=range(0,3,0)", "hydra.sweep.dir={D}", *TINY],
     "seed=range(0,3,0) cannot be expanded"),
    ("sweep_empty_glob", ["-m", "seed=glob(*)", "hydra.sweep.dir={D}", *TINY],
     "seed=glob(*) sweeps no value"),
    ("sweep_batch_size", ["-m", "seed=0,1", "hydra.sweeper.max_batch_size=0",
                          "hydra.sweep.dir={D}", *TINY], "hydra.sweeper.max_batch_size=0"),
    ("sweep_no_workers", ["-m", "seed=0,1", "hydra.launcher.n_jobs=0", "hydra.sweep.dir={D}",
                          *TINY], "hydra.launcher.n_jobs=0 is invalid"),
    ("joblib_no_workers", ["-m", "seed=0,1", "hydra/launcher=joblib", "hydra.launcher.n_jobs=0",
                           "hydra.sweep.dir={D}", *TINY], "hydra.launcher.n_jobs=0 is invalid"),
    ("search_trials", [*SEARCH, "hydra.sweeper.n_trials=0", "hydra.sweep.dir={D}", *TINY],
     "hydra.sweeper.n_trials=0 is invalid"),
    ("search_seeds", [*SEARCH, "hydra.sweeper.seeds=0", "hydra.sweep.dir={D}", *TINY],
     "hydra.sweeper.seeds=0 is invalid"),
    ("search_interval", [*SEARCH, params('algo.delta: "interval(1,0)"'), "hydra.sweep.dir={D}",
                         *TINY], "algo.delta='interval(1,0)': needs low < high"),
    ("search_storage", [*SEARCH, "hydra.sweeper.storage=notaurl", "hydra.sweep.dir={D}", *TINY],
     "hydra.sweeper.storage='notaurl' cannot be opened"),
    ("search_unknown", [*SEARCH, "+hydra.sweeper.bogus=1", "hydra.sweep.dir={D}", *TINY],
     "hydra.sweeper.bogus is not a key of the search sweeper"),
    ("search_sampler", [*SEARCH, "hydra.sweeper.sampler_seed=-1", "hydra.sweep.dir={D}", *TINY],
     "hydra.sweeper.sampler_seed=-1 is invalid"),
    ("search_log_zero", [*SEARCH, params('algo.delta: "tag(log, interval(0,1))"'),
                         "hydra.sweep.dir={D}", *TINY], "a log scale needs low > 0"),
    ("search_seed_space", [*SEARCH, "+hydra.sweeper.params.seed='range(0,3)'",
                           "hydra.sweep.dir={D}", *TINY], "hydra.sweeper.params.seed="),
    ("search_dotted_entry", [*SEARCH, "hydra.sweeper.params.algo.delta=interval(0.1,0.2)",
                             "hydra.sweep.dir={D}", *TINY],
     "give it as a dict, merged into the preset's space: "
     "'hydra.sweeper.params={algo.delta: \"interval(0.1,0.2)\"}'"),
    ("search_dotted_entry_quoted", [*SEARCH, "hydra.sweeper.params.algo.beta='choice(5,50)'",
                                    "hydra.sweep.dir={D}", *TINY],
     "'hydra.sweeper.params={algo.beta: \"choice(5,50)\"}'"),
    ("search_study_name", [*SEARCH, "hydra.sweeper.study_name=", "hydra.sweep.dir={D}", *TINY],
     "hydra.sweeper.study_name='' is invalid"),
]  # fmt: skip
"""``(case, argv, what the error line names)``; ``{D}`` is the directory the command names
(it holds a file of earlier work), the others write into the current directory."""


def target(tmp_path: Path) -> Path:
    """The directory a case names, holding earlier work; the cwd is ``tmp_path`` too."""
    directory = tmp_path / "D"
    directory.mkdir()
    (directory / "notes.txt").write_text("earlier work\n")
    (tmp_path / "keep.txt").write_text("in the current directory\n")
    return directory


def argv_of(argv: list[str], directory: Path) -> list[str]:
    return [a.replace("{D}", str(directory)) for a in argv]


@pytest.mark.parametrize(("case", "argv", "needle"), RUNS, ids=[c for c, _, _ in RUNS])
def test_a_refused_command_writes_nothing(
    case: str,
    argv: list[str],
    needle: str,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    directory = target(tmp_path)
    assert_refused_writes_nothing(tmp_path, cli.main, "hrl_trpo", argv_of(argv, directory),
                                  needle, monkeypatch, capsys)  # fmt: skip


CORRECTED = [
    ("plus_key", ["+foo=1", *TINY, "hydra.run.dir={D}"], [*TINY, "hydra.run.dir={D}"], 1),
    ("sweep_bad_int", ["-m", "seed=a,b", "hydra.sweep.dir={D}", *TINY],
     ["-m", "seed=0,1", "hydra.sweep.dir={D}", *TINY, "hydra/launcher=basic"], 2),
    ("sweep_bad_choice_resumed", ["-m", "algo=vanilla,trop", "hydra.sweep.dir={D}", *TINY],
     ["-m", "algo=vanilla", "resume=true", "hydra.sweep.dir={D}", *TINY], 1),
    ("search_trials", [*SEARCH, "hydra.sweeper.n_trials=0", "hydra.sweep.dir={D}", *TINY],
     [*SEARCH, "hydra.sweep.dir={D}", *TINY], 1),
]  # fmt: skip
"""``(case, refused argv, corrected argv, runs the corrected command logs)``; the grid's
corrected sweep runs on Hydra's one-by-one launcher in this process (no worker to start)."""


@pytest.mark.parametrize(("case", "bad", "good", "runs"), CORRECTED, ids=[c[0] for c in CORRECTED])
def test_the_corrected_command_then_runs_into_the_same_directory(
    case: str,
    bad: list[str],
    good: list[str],
    runs: int,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    directory = target(tmp_path)
    monkeypatch.chdir(tmp_path)
    status, _, _ = in_process(cli.main, "hrl_trpo", argv_of(bad, directory), monkeypatch, capsys)
    assert status == 2
    status, _, err = in_process(cli.main, "hrl_trpo", argv_of(good, directory),
                                monkeypatch, capsys)  # fmt: skip
    assert status == 0, err[-3000:]
    assert len(list(directory.rglob("done.json"))) == runs
    assert (directory / "notes.txt").read_text() == "earlier work\n"


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One finished run of one iteration: what the reports below report."""
    run_dir = tmp_path_factory.mktemp("tiny") / "run"
    proc = helpers.cli(*TINY, f"hydra.run.dir={run_dir}", timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return run_dir


@pytest.fixture
def reports(tmp_path: Path, tiny_run: Path) -> Path:
    """A cwd with a sweep directory (one finished run: a report would be written),
    ``reports/`` holding a symlink to a directory outside it, and a symlink beside them to the
    same directory."""
    shutil.copytree(tiny_run, tmp_path / "sweep" / "run")
    (tmp_path / "outside").mkdir()
    (tmp_path / "outside" / "precious.txt").write_text("not the report's\n")
    (tmp_path / "reports").mkdir()
    (tmp_path / "reports" / "link").symlink_to(tmp_path / "outside")
    (tmp_path / "elsewhere").symlink_to(tmp_path / "outside")
    return tmp_path


REPORT = [
    ("symlink_name", ["name=link"], "name='link' leads outside 'reports'"),
    ("symlink_below_name", ["name=link/x"], "name='link/x' leads outside 'reports'"),
    ("named_through_symlink", ["out_dir=elsewhere/x"], "goes through the symlink"),
    ("named_symlink_in_reports", ["out_dir=reports/link"], "goes through the symlink"),
    ("absolute_through_symlink", ["out_dir={cwd}/elsewhere"], "goes through the symlink"),
    ("threshold_nan", ["threshold=nan"], "threshold=nan is invalid"),
    ("thresholds_inf", ["thresholds.CartPole-v0=inf"], "thresholds.CartPole-v0=inf is invalid"),
]
"""``(case, report overrides, what the error line names)``, after ``sweep``."""


@pytest.mark.parametrize(("case", "args", "needle"), REPORT, ids=[c for c, _, _ in REPORT])
def test_a_refused_report_writes_nothing(
    case: str,
    args: list[str],
    needle: str,
    reports: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    argv = ["sweep", *(a.replace("{cwd}", str(reports)) for a in args)]
    assert_refused_writes_nothing(reports, report_cli.main, "hrl_trpo.report", argv, needle,
                                  monkeypatch, capsys)  # fmt: skip


def test_a_report_of_a_file_is_refused_as_one(
    reports: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    assert_refused_writes_nothing(reports, report_cli.main, "hrl_trpo.report",
                                  ["outside/precious.txt"],
                                  "sweep_dirs='outside/precious.txt' is invalid: a file, not a",
                                  monkeypatch, capsys)  # fmt: skip


def test_a_report_under_reports_and_a_named_out_dir_still_write(
    reports: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The refusals above stop only what leaves ``reports/`` or goes through a symlink: a
    report of a tiny run goes to ``reports/<name>``, or to an ``out_dir`` named outright."""
    monkeypatch.chdir(reports)
    for args, out in ((["name=fine"], "reports/fine"), (["out_dir=mine"], "mine")):
        status, _, err = in_process(report_cli.main, "hrl_trpo.report", ["sweep", *args],
                                    monkeypatch, capsys)  # fmt: skip
        assert status == 0, err[-3000:]
        assert (reports / out / "report.md").is_file()
    assert sorted(p.name for p in (reports / "outside").iterdir()) == ["precious.txt"]


def test_refusals_as_a_user_sees_them(tmp_path: Path) -> None:
    """As subprocesses: a sweep, a search and a report refused, each in one line of stderr
    (and nothing on stdout), exit status 2, nothing written."""
    directory = target(tmp_path)
    before = tree(tmp_path)
    for module, argv, needle in [
        ("hrl_trpo", ["-m", "seed=a,b", f"hydra.sweep.dir={directory}", *TINY], "seed=a"),
        ("hrl_trpo", [*SEARCH, "+hydra.sweeper.bogus=1", f"hydra.sweep.dir={directory}"],
         "hydra.sweeper.bogus"),
        ("hrl_trpo.report", [str(directory), "threshold=nan"], "threshold=nan"),
    ]:  # fmt: skip
        proc = subprocess.run([sys.executable, "-m", module, *argv], capture_output=True,
                              text=True, env=cli_env(), cwd=tmp_path, timeout=240)  # fmt: skip
        assert proc.returncode == 2, proc.stderr[-2000:]
        (line,) = proc.stderr.strip().splitlines()
        assert line.startswith(f"{module}: error: ") and needle in line, line
        assert proc.stdout == ""
    assert tree(tmp_path) == before


@pytest.mark.parametrize("name", [".hydra/config.yaml", ".hydra/overrides.yaml", "hrl_trpo.log"])
def test_resume_refuses_a_symlink_where_the_run_writes(tmp_path: Path, tiny_run: Path, name: str):
    """A finished run's directory with a file Hydra or the run writes replaced by a symbolic
    link to someone else's file: ``resume=true`` refuses in one line naming it, and the file
    the link points to is left as it was."""
    run_dir = tmp_path / "run"
    shutil.copytree(tiny_run, run_dir)
    victim = tmp_path / "victim.txt"
    victim.write_text("precious\n")
    (run_dir / name).unlink()
    (run_dir / name).symlink_to(victim)
    proc = helpers.cli(*TINY, f"hydra.run.dir={run_dir}", "resume=true", timeout=240)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr[-2000:]
    assert "symbolic link" in lines[0] and name in lines[0]
    assert victim.read_text() == "precious\n"


def test_a_search_refuses_a_study_file_that_is_not_a_database(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Going on with the search in a directory whose ``study.db`` is damaged: refused before the
    directory is claimed; the search's report refuses it too. Both in one line, nothing written."""
    from hrl_trpo.report import search as search_report

    directory = target(tmp_path)
    (directory / "study.db").write_text("garbage\n")
    argv = [*SEARCH, f"hydra.sweep.dir={directory}", *TINY]
    assert_refused_writes_nothing(tmp_path, cli.main, "hrl_trpo", argv,
                                  "study.db cannot be opened: file is not a database",
                                  monkeypatch, capsys)  # fmt: skip
    before = tree(tmp_path)
    with pytest.raises(SystemExit) as stopped:
        search_report.main([str(directory)])
    err = capsys.readouterr().err
    assert stopped.value.code == 2 and err.count("\n") == 1
    assert "study.db' cannot be read: file is not a database" in err
    assert tree(tmp_path) == before
