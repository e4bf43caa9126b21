"""What several test files share: the CLIs run in this process or as a subprocess, a run's
records compared with another's, a tree of files snapshotted."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pandas as pd
import pytest
import torch
from hydra.core.global_hydra import GlobalHydra

from hrl_trpo.app.errors import RUN_DIR_ENV, SWEEP_DIR_ENV, TRACEBACK_ENV
from hrl_trpo.logs import METRICS_FILE
from hrl_trpo.logs.mcaplog import read_run
from hrl_trpo.shared import RESUME, TIMING


def cli_env() -> dict[str, str]:
    """This process's environment without ``HYDRA_FULL_ERROR``: a subprocess's CLI sets it
    for itself, and a test's setting would show a traceback where the user sees one line."""
    return {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}


def cli(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    """``python -m hrl_trpo *args`` as a subprocess, its output captured."""
    return subprocess.run([sys.executable, "-m", "hrl_trpo", *args], capture_output=True,
                          text=True, env=cli_env(), timeout=timeout)  # fmt: skip


def in_process(
    main: Callable[[], None],
    prog: str,
    argv: list[str],
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> tuple[int, str, str]:
    """``python -m <prog> *argv`` in this process: its exit status, stdout and stderr. What the
    CLI sets for itself (environment variables, the SIGTERM handler, torch's threads) is put
    back after."""
    monkeypatch.setattr(sys, "argv", [prog, *argv])
    for name in ("HYDRA_FULL_ERROR", TRACEBACK_ENV, SWEEP_DIR_ENV, RUN_DIR_ENV):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("PYTHONWARNINGS", os.environ.get("PYTHONWARNINGS", ""))
    sigterm, threads = signal.getsignal(signal.SIGTERM), torch.get_num_threads()
    GlobalHydra.instance().clear()
    capsys.readouterr()
    try:
        main()
        status = 0
    except SystemExit as e:
        status = e.code if isinstance(e.code, int) else 1
    finally:
        signal.signal(signal.SIGTERM, sigterm)
        torch.set_num_threads(threads)
        GlobalHydra.instance().clear()
    out, err = capsys.readouterr()
    return status, out, err


def tree(root: Path) -> dict[str, object]:
    """Every path under ``root`` (not following symlinks): a file's bytes, a directory, a
    symlink's target."""
    found: dict[str, object] = {}
    for top, dirs, files in os.walk(root, followlinks=False):
        for name in dirs + files:
            path = Path(top) / name
            key = str(path.relative_to(root))
            if path.is_symlink():
                found[key] = ("symlink", os.readlink(path))
            elif path.is_dir():
                found[key] = "dir"
            else:
                found[key] = path.read_bytes()
    return found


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
    """Runs ``a`` and ``b`` logged the same records, timings aside."""
    ra, rb = records(a), records(b)
    assert ra.keys() == rb.keys()
    for topic in ra:
        pd.testing.assert_frame_equal(ra[topic], rb[topic], obj=topic, check_exact=True)
