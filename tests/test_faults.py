"""Faults from outside a run: its log deleted while it runs, a full disk, the sweep's main
process killed, the sweep's resource tracker killed. Each ends in one line naming what failed,
never as a run marked done, and leaves what ``resume=true`` continues to the records of an
uninterrupted run."""

from __future__ import annotations

import errno
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

import hrl_trpo.logs.mcaplog as mcaplog
import hrl_trpo.logs.recorder as recorder
from hrl_trpo.app.run import run, run_group
from hrl_trpo.config import CONF_DIR
from hrl_trpo.logs import DONE_FILE, METRICS_FILE
from hrl_trpo.logs.checkpoint import CHECKPOINT_FILE, inspect_run
from hrl_trpo.logs.files import WriteError
from tests.helpers import assert_same_records, cli, cli_env

ARGS = ("iterations=8", "checkpoint_interval_s=0", "algo.batch_steps=300")
WITHIN_S = 20.0
"""What "within seconds" means here: generous, for a loaded machine."""


def make_cfg(*overrides: str):
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose("config", overrides=list(overrides))


def at_iteration(monkeypatch: pytest.MonkeyPatch, iteration: int, act: Callable) -> list[int]:
    """``act(recorder)`` just before a run records ``iteration``; returns the iterations
    recorded (so a test sees where the run stopped)."""
    real = recorder.Recorder.record
    seen: list[int] = []

    def record(self, it, batch, metrics):
        if it == iteration:
            act(self)
        seen.append(it)
        real(self, it, batch, metrics)

    monkeypatch.setattr(recorder.Recorder, "record", record)
    return seen


# --- a log deleted mid-run --------------------------------------------------------------------


def test_a_log_deleted_mid_run_stops_the_run_naming_it_and_it_is_not_done(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "r"
    seen = at_iteration(monkeypatch, 3, lambda r: (out / METRICS_FILE).unlink())
    with pytest.raises(WriteError) as caught:
        run(make_cfg(*ARGS), out, progress=False)
    assert str(out / METRICS_FILE) in str(caught.value)
    assert "deleted" in str(caught.value) and "\n" not in str(caught.value)
    assert max(seen) == 3  # stopped at the iteration it lost its log, not trained on
    assert not (out / DONE_FILE).exists() and not (out / METRICS_FILE).exists()
    monkeypatch.undo()
    summary = run(make_cfg(*ARGS, "resume=true"), out, progress=False)  # starts it over
    assert summary.iterations == 8
    run(make_cfg(*ARGS), tmp_path / "whole", progress=False)
    assert_same_records(tmp_path / "whole", out)


def test_a_log_replaced_mid_run_is_left_alone_and_its_run_not_done(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "r"
    other = b"someone else's file"

    def replace(r) -> None:
        (out / "other").write_bytes(other)
        os.replace(out / "other", out / METRICS_FILE)

    at_iteration(monkeypatch, 2, replace)
    with pytest.raises(WriteError, match="deleted or replaced"):
        run(make_cfg(*ARGS), out, progress=False)
    assert (out / METRICS_FILE).read_bytes() == other
    assert not (out / DONE_FILE).exists()


def test_a_log_deleted_in_a_group_fails_the_group_leaving_the_others_resumable(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    dirs = [tmp_path / f"s{seed}" for seed in (0, 1)]
    cfgs = [make_cfg(*ARGS, f"seed={seed}") for seed in (0, 1)]
    at_iteration(monkeypatch, 4, lambda r: (dirs[0] / METRICS_FILE).unlink(missing_ok=True))
    with pytest.raises(WriteError, match="deleted"):
        run_group(cfgs, dirs)
    assert not any((d / DONE_FILE).exists() for d in dirs)
    assert inspect_run(dirs[1]).kind == "partial"
    monkeypatch.undo()
    again = run_group([make_cfg(*ARGS, f"seed={s}", "resume=true") for s in (0, 1)], dirs)
    assert [r.iterations for r in again] == [8, 8]
    for seed, d in enumerate(dirs):
        run(make_cfg(*ARGS, f"seed={seed}"), tmp_path / f"alone{seed}", progress=False)
        assert_same_records(tmp_path / f"alone{seed}", d)


KILL_SCRIPT = """
import os
import hrl_trpo.logs.recorder as recorder

real = recorder.Recorder.record

def record(self, it, batch, metrics):
    if it == 3:
        os.unlink(self.runlog.path)
    real(self, it, batch, metrics)

recorder.Recorder.record = record
from hrl_trpo.app.cli import main
main()
"""


@pytest.mark.slow
def test_the_command_whose_log_is_deleted_ends_in_one_line_naming_it(tmp_path: Path) -> None:
    script = tmp_path / "delete_log.py"
    script.write_text(KILL_SCRIPT)
    out = tmp_path / "r"
    proc = subprocess.run([sys.executable, str(script), *ARGS, f"hydra.run.dir={out}"],
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    assert proc.returncode != 0
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("hrl_trpo: error: ") and str(out / METRICS_FILE) in lines[0]
    assert not [line for line in proc.stdout.splitlines() if " - done " in line]
    assert not (out / DONE_FILE).exists()


# --- a full disk --------------------------------------------------------------------------------


def no_space_after(monkeypatch: pytest.MonkeyPatch, armed: Callable[[], bool]) -> None:
    """The log's writes fail once ``armed()``: half the bytes reach the file, then ENOSPC."""
    real = mcaplog._Sink.write

    def write(self, data):
        if armed():
            real(self, bytes(data)[: len(data) // 2])
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(self, data)

    monkeypatch.setattr(mcaplog._Sink, "write", write)


@pytest.mark.parametrize("when", ["mid_run", "closing"])
def test_a_full_disk_names_the_log_and_leaves_a_run_that_resumes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, when: str
) -> None:
    """The disk fills as an iteration's chunk is written, or as the finished run writes its
    tables: the error names the log, the log is cut back to its last whole iteration (never
    left looking closed), and ``resume=true`` goes on to the uninterrupted records."""
    out = tmp_path / "r"
    state = {"mid_run": False, "closing": False}
    at_iteration(monkeypatch, 5, lambda r: state.update(mid_run=True))
    real_close = mcaplog.RunLog.close

    def close(self) -> None:
        state["closing"] = True
        real_close(self)

    monkeypatch.setattr(mcaplog.RunLog, "close", close)
    no_space_after(monkeypatch, lambda: state[when])
    with pytest.raises(WriteError) as caught:
        run(make_cfg(*ARGS), out, progress=False)
    message = str(caught.value)
    assert str(out / METRICS_FILE) in message and "No space left on device" in message
    assert "resume=true" in message
    assert not (out / DONE_FILE).exists()
    found = inspect_run(out)
    assert found.kind == "partial", found.detail
    assert found.iterations == (8 if when == "closing" else 5)
    monkeypatch.undo()
    run(make_cfg(*ARGS, "resume=true"), out, progress=False)
    run(make_cfg(*ARGS), tmp_path / "whole", progress=False)
    assert_same_records(tmp_path / "whole", out)


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="writes to /dev/full")
def test_a_full_disk_at_a_checkpoint_names_it_and_keeps_the_last_one(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The checkpoint's temporary file is ``/dev/full`` (ENOSPC at its first write): the last
    checkpoint stays, no temporary file is left, and the run resumes from it."""
    out = tmp_path / "r"
    real = tempfile.mkstemp
    state = {"full": False}

    def mkstemp(*args, **kwargs):
        fd, name = real(*args, **kwargs)
        if state["full"] and Path(name).name.startswith(f".{CHECKPOINT_FILE}."):
            os.close(fd)
            fd = os.open("/dev/full", os.O_WRONLY)
        return fd, name

    at_iteration(monkeypatch, 4, lambda r: state.update(full=True))
    monkeypatch.setattr(tempfile, "mkstemp", mkstemp)
    with pytest.raises(WriteError) as caught:
        run(make_cfg(*ARGS), out, progress=False)
    assert str(out / CHECKPOINT_FILE) in str(caught.value)
    assert [p.name for p in out.iterdir() if p.name.endswith(".tmp")] == []
    found = inspect_run(out)
    assert (found.kind, found.checkpoint) == ("partial", 3)
    monkeypatch.undo()
    run(make_cfg(*ARGS, "resume=true"), out, progress=False)
    run(make_cfg(*ARGS), tmp_path / "whole", progress=False)
    assert_same_records(tmp_path / "whole", out)


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Path]:
    """A real file system of 64 KiB (tmpfs), which a run fills; skipped where none can be
    mounted (not root)."""
    where = tmp_path / "disk"
    where.mkdir()
    mount = shutil.which("mount")
    if os.geteuid() != 0 or mount is None:
        pytest.skip("mounting a tmpfs needs root")
    made = subprocess.run([mount, "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(where)],
                          capture_output=True, text=True)  # fmt: skip
    if made.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs: {made.stderr.strip()}")
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], capture_output=True)


@pytest.mark.slow
def test_a_run_on_a_full_disk_ends_in_one_line_and_resumes_once_there_is_room(
    tmp_path: Path, small_disk: Path
) -> None:
    args = ("iterations=60", "checkpoint_interval_s=0", "algo.batch_steps=500")
    out = small_disk / "r"
    proc = cli(*args, f"hydra.run.dir={out}")
    assert proc.returncode != 0
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    assert str(out) in lines[0] and "No space left on device" in lines[0], lines[0]
    found = inspect_run(out)
    assert found.kind == "partial" and 0 < found.iterations < 60, found
    assert not (out / DONE_FILE).exists()
    made = subprocess.run(["mount", "-o", "remount,size=4m", str(small_disk)], capture_output=True)
    assert made.returncode == 0, made.stderr
    proc = cli(*args, "resume=true", f"hydra.run.dir={out}")
    assert proc.returncode == 0, proc.stderr
    run(make_cfg(*args), tmp_path / "whole", progress=False)
    assert_same_records(tmp_path / "whole", out)


@pytest.mark.slow
def test_a_sweep_on_a_full_disk_ends_in_one_error_line_and_resumes_once_there_is_room(
    tmp_path: Path, small_disk: Path
) -> None:
    """Two jobs fill the disk: each fails naming the file it could not write, the sweep ends in
    one ``hrl_trpo: error:`` line (no traceback), and with room ``resume=true`` finishes both
    jobs with the records of the same sweep run on a disk with room."""
    args = ("-m", "iterations=60", "checkpoint_interval_s=0", "algo.batch_steps=500", "seed=0,1")
    out = small_disk / "s"
    proc = cli(*args, f"hydra.sweep.dir={out}")
    assert proc.returncode != 0 and "Traceback" not in proc.stderr, proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("hrl_trpo: error: cannot write ") and str(out) in last, last
    assert "No space left on device" in last and "resume=true" in last
    assert not list(out.rglob(DONE_FILE))
    made = subprocess.run(["mount", "-o", "remount,size=8m", str(small_disk)], capture_output=True)
    assert made.returncode == 0, made.stderr
    proc = cli(*args, "resume=true", f"hydra.sweep.dir={out}")
    assert proc.returncode == 0, proc.stderr
    assert cli(*args, f"hydra.sweep.dir={tmp_path / 'room'}").returncode == 0
    for job in sorted(p.name for p in out.iterdir() if p.is_dir()):
        assert_same_records(tmp_path / "room" / job, out / job)


# --- the sweep's main process killed ----------------------------------------------------------


def children(pid: int) -> list[int]:
    """The processes whose parent is ``pid``."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                found.append(int(entry.name))
    return found


def running(pid: int) -> bool:
    """Whether ``pid`` is a process that has not exited (a zombie has)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def wait_for(condition: Callable[[], bool], seconds: float, what: str) -> None:
    deadline = time.monotonic() + seconds
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"not within {seconds:.0f}s: {what}")
        time.sleep(0.1)


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
def test_killing_a_sweeps_main_process_stops_its_workers_and_the_sweep_resumes(
    tmp_path: Path,
) -> None:
    """Killed while a group is mid-run: every worker (and resource tracker) it started is
    gone within seconds, and the sweep resumes to the records of each seed run alone."""
    args = ("iterations=60", "checkpoint_interval_s=0", "algo.batch_steps=500")
    sweep = tmp_path / f"sweep-{uuid.uuid4().hex[:6]}"
    command = ["-m", "seed=0,1", *args, "hydra.launcher.n_jobs=2"]
    main = subprocess.Popen([sys.executable, "-m", "hrl_trpo", *command,
                             f"hydra.sweep.dir={sweep}"], env=cli_env(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    try:
        wait_for(lambda: any(sweep.glob(f"*/{CHECKPOINT_FILE}")), 240, "a group mid-run")
        workers = children(main.pid)
        assert workers
        main.send_signal(signal.SIGKILL)
        main.wait(timeout=WITHIN_S)
        wait_for(lambda: not any(running(p) for p in workers), WITHIN_S, "workers stopped")
    finally:
        main.kill()
        main.wait()
    assert not any(running(p) for p in workers)
    proc = cli(*command, "resume=true", f"hydra.sweep.dir={sweep}")
    assert proc.returncode == 0, proc.stderr
    jobs = sorted((p for p in sweep.iterdir() if p.is_dir()), key=lambda p: p.name)
    assert len(jobs) == 2
    for seed, directory in enumerate(jobs):
        run(make_cfg(*args, f"seed={seed}"), tmp_path / f"alone{seed}", progress=False)
        assert_same_records(tmp_path / f"alone{seed}", directory)


# --- the sweep's resource tracker killed --------------------------------------------------------


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
def test_a_killed_resource_tracker_is_one_line_and_the_sweep_finishes(tmp_path: Path) -> None:
    """joblib's resource tracker killed as soon as the sweep's pool has one: the sweep
    finishes every job, exit 0, with one warning line and no traceback (the tracker loky
    starts again knew none of the resources the main process then tells it to forget)."""
    args = ("iterations=20", "checkpoint_interval_s=0", "algo.batch_steps=500")
    sweep = tmp_path / "sweep"
    main = subprocess.Popen([sys.executable, "-m", "hrl_trpo", "-m", "seed=0,1,2,3", *args,
                             "hydra.launcher.n_jobs=2", f"hydra.sweep.dir={sweep}"], env=cli_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        trackers: list[int] = []

        def tracker() -> bool:
            trackers[:] = [p for p in children(main.pid) if "loky" in cmdline(p)
                           and "resource_tracker" in cmdline(p)]  # fmt: skip
            return bool(trackers)

        wait_for(tracker, 240, "the pool's resource tracker running")
        os.kill(trackers[0], signal.SIGKILL)
        stdout, stderr = main.communicate(timeout=300)
    finally:
        main.kill()
        main.wait()
    assert main.returncode == 0, stderr
    assert "Traceback" not in stderr and "KeyError" not in stderr, stderr
    said = [line for line in (stdout + stderr).splitlines() if "resource tracker" in line]
    assert len(said) <= 1, said
    assert len(list(sweep.glob(f"*/{DONE_FILE}"))) == 4
