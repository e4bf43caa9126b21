"""``hydra/launcher=groups_slurm`` on a real Slurm cluster (``tools/slurm_cluster.sh`` starts a
one-node one; ``.ci/run`` does so before the tests): the seeds run as Slurm array tasks and log
exactly what they log under the local launcher; a killed task and a preempted one (requeued
by Slurm) both end in the records of an uninterrupted run, through ``resume=true``.

Skipped where no cluster answers ``sinfo``.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path

import pandas as pd
import pytest
import yaml

from hrl_trpo.logs.mcaplog import read_run
from hrl_trpo.shared import RESUME
from tests import helpers
from tests.helpers import cli_env


def _default_partition() -> str | None:
    """The cluster's default partition when a node of it is up, else None."""
    if shutil.which("sinfo") is None or shutil.which("sbatch") is None:
        return None
    try:
        out = subprocess.run(["sinfo", "-h", "-o", "%P %T"], capture_output=True, text=True,
                             timeout=20).stdout  # fmt: skip
    except subprocess.TimeoutExpired:
        return None
    for line in out.splitlines():
        name, state = line.split()
        if name.endswith("*") and state.rstrip("*~#") in {"idle", "mixed", "allocated"}:
            return name.rstrip("*")
    return None


PARTITION = _default_partition()

pytestmark = [
    pytest.mark.slow,
    pytest.mark.slurm,
    pytest.mark.skipif(
        PARTITION is None,
        reason="no Slurm cluster with a node up answers sinfo (tools/slurm_cluster.sh starts one)",
    ),
]

TINY = ["iterations=2", "algo.batch_steps=60", "torch_threads=1"]
SLURM = [
    "hydra/launcher=groups_slurm",
    f"hydra.launcher.partition={PARTITION}",
    "hydra.launcher.cpus_per_task=1",
    "hydra.launcher.timeout_min=60",  # long: a preempted task is not taken for a timed-out one
]


def cli(*args: str) -> subprocess.CompletedProcess:
    """``python -m hrl_trpo *args``, given ten minutes: a queued task waits for a node."""
    return helpers.cli(*args, timeout=600)


def runs(sweep: Path) -> dict[int, Path]:
    """The sweep's job directories by job number."""
    return {
        int(p.name.split("_")[0]): p for p in sweep.iterdir() if p.is_dir() and p.name[0] != "."
    }


def assert_same_runs(sweep: Path, reference: Path) -> None:
    """Every job of ``sweep`` logged, to the last bit, what the same job of ``reference`` did
    (timings aside), and wrote the same objective."""
    ours, theirs = runs(sweep), runs(reference)
    assert ours.keys() == theirs.keys()
    for num in ours:
        a, b = helpers.records(ours[num]), helpers.records(theirs[num])
        assert a.keys() == b.keys()
        for topic in a:
            pd.testing.assert_frame_equal(a[topic], b[topic], check_exact=True, obj=topic)
        objectives = [
            json.loads((d / "objective.json").read_text()) for d in (ours[num], theirs[num])
        ]
        assert objectives[0] == objectives[1]


def slurm_job(sweep: Path) -> str:
    """The Slurm array job of the sweep's tasks, named by submitit's folders ``<job>_<task>``."""
    (job,) = {p.name.split("_")[0] for p in (sweep / ".submitit").glob("*_*") if p.is_dir()}
    return job


def scontrol(task: str) -> dict[str, str]:
    """``scontrol show job``'s fields of one task."""
    out = subprocess.run(["scontrol", "-o", "show", "job", task], capture_output=True,
                         text=True, check=True, timeout=30).stdout  # fmt: skip
    return dict(field.split("=", 1) for field in out.split() if "=" in field)


def wait_for(what: str, ready: Callable[[], bool], timeout: float = 300) -> None:
    end = time.monotonic() + timeout
    while not ready():
        assert time.monotonic() < end, f"still waiting for {what} after {timeout}s"
        time.sleep(0.5)


@pytest.fixture
def cancel_left_over() -> Iterator[list[Path]]:
    """Sweeps whose Slurm jobs are cancelled after the test, however it ended."""
    sweeps: list[Path] = []
    yield sweeps
    for sweep in sweeps:
        if (sweep / ".submitit").is_dir():
            jobs = {p.name.split("_")[0] for p in (sweep / ".submitit").iterdir() if p.is_dir()}
            subprocess.run(["scancel", *jobs], capture_output=True, timeout=30)


def test_a_sweep_runs_as_slurm_tasks_and_logs_what_it_logs_locally(
    tmp_path: Path, cancel_left_over: list[Path]
) -> None:
    sweep, local = tmp_path / "slurm", tmp_path / "local"
    cancel_left_over.append(sweep)
    proc = cli("-m", *TINY, "seed=0,1", *SLURM, f"hydra.sweep.dir={sweep}")
    assert proc.returncode == 0, proc.stderr
    assert "sacct" not in proc.stdout + proc.stderr  # job states polled without warnings
    job = slurm_job(sweep)
    for num, run in runs(sweep).items():
        assert (run / "metrics.mcap").is_file() and (run / "done.json").is_file()
        hydra = yaml.safe_load((run / ".hydra" / "hydra.yaml").read_text())["hydra"]
        assert hydra["job"]["id"] == f"{job}_{num}"  # one array task per seed group (of one)
        task = f"{job}_{num}"
        assert scontrol(task)["Partition"] == PARTITION
        # its result read, the task ends as its process exits
        wait_for(f"{task} COMPLETED", lambda t=task: scontrol(t)["JobState"] == "COMPLETED", 60)
    assert cli("-m", *TINY, "seed=0,1", f"hydra.sweep.dir={local}").returncode == 0
    assert_same_runs(sweep, local)


def test_a_slurm_task_trains_a_seed_group_of_two_as_the_seeds_train_locally(
    tmp_path: Path, cancel_left_over: list[Path]
) -> None:
    """Four seeds in groups of two: two array tasks, each training its two seeds together in
    one process (their hydra.job.id the task's), every record as the same sweep's locally."""
    sweep, local = tmp_path / "slurm", tmp_path / "local"
    cancel_left_over.append(sweep)
    seeds = ["seed=0,1,2,3", "hydra.launcher.group_size=2"]
    proc = cli("-m", *TINY, *seeds, *SLURM, f"hydra.sweep.dir={sweep}")
    assert proc.returncode == 0, proc.stderr
    job = slurm_job(sweep)
    ids = {}
    for num, run in runs(sweep).items():
        assert (run / "done.json").is_file()
        ids[num] = yaml.safe_load((run / ".hydra" / "hydra.yaml").read_text())["hydra"]["job"]["id"]
    assert sorted(Counter(ids.values()).values()) == [2, 2], ids  # two tasks of two runs each
    assert all(i.startswith(f"{job}_") for i in ids.values()), ids
    assert cli("-m", *TINY, *seeds, f"hydra.sweep.dir={local}").returncode == 0
    assert_same_runs(sweep, local)


# long enough that a kill after the first checkpoint lands mid-run on a fast, idle machine too
LONG = ["iterations=2000", "algo.batch_steps=60", "torch_threads=1", "checkpoint_interval_s=0"]


def test_a_killed_and_a_preempted_task_end_in_the_records_of_an_uninterrupted_sweep(
    tmp_path: Path, cancel_left_over: list[Path]
) -> None:
    """After its first checkpoint, seed 0's task is killed (``scancel --signal=KILL``: a plain
    ``scancel`` is the same once ``KillWait`` has passed, submitit letting SIGTERM pass): the
    sweep ends in one line naming it and ``resume=true``, which finishes it. Seed 1's task is
    preempted (SIGUSR2, as Slurm signals it): Slurm requeues it and it goes on from its
    checkpoint by itself. Both log what the seeds log uninterrupted on the local launcher."""
    sweep = tmp_path / "slurm"
    cancel_left_over.append(sweep)
    args = ["-m", *LONG, "seed=0,1", *SLURM, f"hydra.sweep.dir={sweep}"]
    proc = subprocess.Popen([sys.executable, "-m", "hrl_trpo", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=cli_env())  # fmt: skip
    try:
        wait_for("task 0's first checkpoint", lambda: len(list(sweep.glob("0_*/checkpoint.ckpt"))))
        job = slurm_job(sweep)
        subprocess.run(["scancel", "--signal=KILL", f"{job}_0"], check=True, timeout=30)
        wait_for("task 1's first checkpoint", lambda: len(list(sweep.glob("1_*/checkpoint.ckpt"))))
        subprocess.run(["scancel", "--signal=USR2", f"{job}_1"], check=True, timeout=30)
        # a requeued job waits two minutes before it is eligible again: once it is back in
        # the queue, start it now
        requeued = {"Restarts": "1", "JobState": "PENDING"}
        wait_for("the requeue", lambda: requeued.items() <= scontrol(f"{job}_1").items())
        subprocess.run(["scontrol", "update", f"JobId={job}_1", "StartTime=now"], check=True,
                       timeout=30)  # fmt: skip
        _, stderr = proc.communicate(timeout=300)
    finally:
        proc.kill()
    assert proc.returncode == 2, stderr
    assert stderr.strip().splitlines()[-1] == (
        f"hrl_trpo: error: Slurm job {job}_0 stopped (ended without a result: CANCELLED): every "
        f"finished iteration is kept; the same command with hydra.sweep.dir={sweep} resume=true "
        "goes on from the last checkpoint"
    )
    cut, preempted = runs(sweep)[0], runs(sweep)[1]
    assert not (cut / "done.json").exists(), "task 0 finished before it was killed"
    assert (preempted / "done.json").is_file()
    assert len(read_run(preempted / "metrics.mcap").tables[RESUME]) == 1
    finished = (preempted / "metrics.mcap").read_bytes()
    again = cli(*args, "resume=true")
    assert again.returncode == 0, again.stderr
    assert len(read_run(cut / "metrics.mcap").tables[RESUME]) == 1
    assert (preempted / "metrics.mcap").read_bytes() == finished  # finished: not re-run
    local = tmp_path / "local"
    assert cli("-m", *LONG, "seed=0,1", f"hydra.sweep.dir={local}").returncode == 0
    assert_same_runs(sweep, local)
