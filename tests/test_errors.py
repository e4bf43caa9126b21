"""Hydra's flags anywhere on the command line, and one-line errors for conflicting modes."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from hrl_trpo.app.errors import TRACKER_WARNINGS, flags_first, quiet_worker_cleanup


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
