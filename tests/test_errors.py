"""Hydra's flags anywhere on the command line, and one-line errors for conflicting modes."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from hrl_trpo.app.errors import (
    INTERRUPTED,
    RUN_DIR_ENV,
    SWEEP_DIR_ENV,
    TRACKER_WARNINGS,
    check_flags,
    flags_first,
    interrupted,
    quiet_worker_cleanup,
)


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (
            ["algo=wgppi", "env=cartpole", "-m", "seed=range(50)"],
            ["-m", "algo=wgppi", "env=cartpole", "seed=range(50)"],
        ),
        (["algo=knn", "--cfg", "job", "seed=1"], ["--cfg", "job", "algo=knn", "seed=1"]),
        (["seed=1", "-c", "hydra", "--resolve"], ["-c", "hydra", "--resolve", "seed=1"]),
        (["seed=1", "--info"], ["--info", "seed=1"]),
        (["seed=1", "--info", "defaults", "x=2"], ["--info", "defaults", "seed=1", "x=2"]),
        (["seed=1", "--info", "x=2"], ["--info", "seed=1", "x=2"]),
        (["-cn", "report", "a=1", "-p", "algo"], ["-cn", "report", "-p", "algo", "a=1"]),
        (["a=1", "--nonsense", "b=2"], ["--nonsense", "a=1", "b=2"]),
        (["-m"], ["-m"]),
        ([], []),
    ],
)
def test_flags_move_before_the_overrides_with_their_values(argv, expected) -> None:
    assert flags_first(argv) == expected


@pytest.mark.parametrize(
    "argv",
    [
        ["algo=knn", "--cfg", "job", "seed=1"],
        ["--cfg=hydra", "--resolve"],
        ["seed=1", "--info", "x=2"],
        ["--info", "defaults"],
        ["-cdconf", "-cn", "report", "a=1", "-p", "algo"],
        ["--multi", "seed=0,1"],
        ["-m", "~seed", "+foo=1"],
    ],
)
def test_hydras_flags_pass_the_check_as_its_parser_reads_them(argv) -> None:
    check_flags("prog", argv)


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["a=1", "--nonsense", "b=2"], "unknown option '--nonsense'"),
        (["-m", "--bogus=3"], "unknown option '--bogus=3'"),
        (["-bogus"], "unknown option '-bogus'"),
        (["--cfg", "jobb"], "--cfg 'jobb' is invalid: one of job, hydra, all"),
        (["--cfg=jobb"], "--cfg 'jobb' is invalid"),
        (["seed=1", "--info", "bogus"], "--info 'bogus' is invalid: one of all, config"),
    ],
)
def test_an_unknown_option_or_choice_is_one_line(argv, needle, capsys) -> None:
    """Not argparse's usage text under another program's name: one line, exit status 2."""
    with pytest.raises(SystemExit) as exit_:
        check_flags("prog", argv)
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and err.count("\n") == 1, err
    assert err.startswith("prog: error: ") and needle in err, err


def test_the_interrupt_line_names_the_directory_to_go_on_in(monkeypatch) -> None:
    """The default directories are named by the time: the same command without one would start
    anew, so the line names the claimed directory (a sweep's before a run's)."""
    for name in (SWEEP_DIR_ENV, RUN_DIR_ENV):
        monkeypatch.delenv(name, raising=False)
    assert interrupted() == INTERRUPTED
    monkeypatch.setenv(RUN_DIR_ENV, "runs/r1")
    assert "the same command with hydra.run.dir=runs/r1 resume=true goes on" in interrupted()
    monkeypatch.setenv(SWEEP_DIR_ENV, "runs/s1")
    assert "the same command with hydra.sweep.dir=runs/s1 resume=true goes on" in interrupted()


@pytest.mark.parametrize(
    ("module", "args", "prog"),
    [
        ("hrl_trpo.sweeps.status", ["runs", "--bogus"], "hrl-trpo-status"),
        ("hrl_trpo.report.export", ["tensorboard", "runs", "--bogus"], "hrl-trpo-export"),
        ("hrl_trpo.report.search", ["runs", "--bogus"], "hrl_trpo.report.search"),
    ],
)
def test_a_small_tools_usage_mistake_is_one_line(module: str, args: list, prog: str) -> None:
    """An unknown option to the argparse tools: one line naming it and where the usage is,
    exit status 2, not the usage and then the error."""
    proc = subprocess.run([sys.executable, "-m", module, *args], capture_output=True,
                          text=True, timeout=120)  # fmt: skip
    assert proc.returncode == 2 and proc.stdout == ""
    (line,) = proc.stderr.splitlines()
    assert line.startswith(f"{prog}: error: ") and "--bogus" in line, line
    assert line.endswith(f"(`{prog} --help` gives the usage)"), line


def test_override_order_is_kept() -> None:
    """Later overrides win in Hydra, so their relative order must not change."""
    argv = ["seed=1", "-m", "seed=2", "algo=knn", "seed=3"]
    assert [a for a in flags_first(argv) if a != "-m"] == ["seed=1", "seed=2", "algo=knn", "seed=3"]


@pytest.mark.parametrize("given", [None, "", "error::DeprecationWarning"])
def test_the_resource_tracker_filter_joins_the_users_warnings_once(monkeypatch, given) -> None:
    if given is None:
        monkeypatch.delenv("PYTHONWARNINGS", raising=False)
    else:
        monkeypatch.setenv("PYTHONWARNINGS", given)
    quiet_worker_cleanup()
    quiet_worker_cleanup()
    expected = [given, *TRACKER_WARNINGS] if given else list(TRACKER_WARNINGS)
    assert os.environ["PYTHONWARNINGS"].split(",") == expected


@pytest.mark.parametrize(
    "tracker",
    ["joblib.externals.loky.backend.resource_tracker", "multiprocessing.resource_tracker"],
)
def test_the_resource_tracker_filter_silences_only_the_trackers_warnings(tracker) -> None:
    """A child started with it: the tracker module's warning is not shown, the same text from
    elsewhere is, and the filter itself is valid (no "Invalid -W option")."""
    code = (
        f"import warnings, {tracker} as rt\n"
        "exec(compile('import warnings; warnings.warn(\"resource_tracker: a: b\")', rt.__file__,"
        " 'exec'), vars(rt))\n"
        "warnings.warn('resource_tracker: elsewhere')\n"
    )
    env = {**os.environ, "PYTHONWARNINGS": ",".join(TRACKER_WARNINGS)}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert proc.returncode == 0, proc.stderr
    assert "resource_tracker: elsewhere" in proc.stderr
    assert "a: b" not in proc.stderr and "Invalid" not in proc.stderr


@pytest.mark.slow
@pytest.mark.parametrize(
    ("override", "needle"),
    [
        ("env.id=FrozenLake-v1", "env.id='FrozenLake-v1' cannot be learned here"),
        ("env.id=nosuchmod:X-v0", "env.id='nosuchmod:X-v0' cannot be made: No module named"),
        ("+env.kwargs.render_mode=human", "fails on its first step"),
        ("algo.leave_one_out=7", "algo.leave_one_out=7 is invalid: must be true or false"),
        ("progress_interval_s=-1", "progress_interval_s=-1.0 is invalid"),
        ("progress_interval_s=nan", "progress_interval_s=nan is invalid"),
        ("env.num_envs=3000000", "env.num_envs=3000000 is invalid: 3000000 sub-envs with"),
        ("objective=${nosuch}", "objective=${nosuch} is invalid"),
    ],
)
def test_the_probes_mistakes_end_in_one_line_and_write_nothing(tmp_path, override, needle):
    """Each mistake a probe found ending in a traceback or silently accepted: exit status 2,
    one line naming the value, and no run directory."""
    if override.startswith("+env.kwargs.render") and _has("pygame"):
        pytest.skip("pygame is installed: render_mode=human would open a window")
    algo = ["algo=knn"] if "leave_one_out" in override else []
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
    proc = subprocess.run(
        [sys.executable, "-m", "hrl_trpo", *algo, override, f"hydra.run.dir={tmp_path / 'r'}"],
        capture_output=True, text=True, env=env, timeout=240,
    )  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().splitlines() == [proc.stderr.strip()]
    assert proc.stderr.startswith("hrl_trpo: error: ") and needle in proc.stderr
    assert not (tmp_path / "r").exists()


def _has(module: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(module) is not None
