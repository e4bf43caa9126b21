"""How the seed-group launchers cut a sweep into groups and compose their jobs' configs (the
launchers themselves run through the CLI in tests/test_cli.py)."""

from __future__ import annotations

import gc
import os
import pickle
import shutil
import subprocess
import sys
import time
from pathlib import Path

import joblib
import pytest
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf, open_dict

from hrl_trpo.app.cli import pool_workers
from hrl_trpo.app.hydra_adapter import Callbacks, start_job
from hrl_trpo.config import CONF_DIR, ConfigError
from hrl_trpo.sweeps.launch import (
    SweepComposer,
    check_launcher,
    keep_first,
    kept_firsts,
    seed_groups,
    start_worker_pool,
    stop_worker_pool,
    task_config,
    worker_pool,
)
from tests.helpers import cli_env


def sweep(algos: list[str], seeds: int) -> list[list[str]]:
    """Hydra's job order for ``algo=... seed=range(seeds)``: seed varies fastest."""
    return [[f"algo={a}", f"seed={s}", "iterations=5"] for a in algos for s in range(seeds)]


def test_jobs_differing_only_in_seed_and_algo_share_a_group_in_sweep_order() -> None:
    """8 jobs on 1 worker: one group holding both algorithms, numbered from the sweep's first
    job, in sweep order."""
    groups = seed_groups(sweep(["vanilla", "wgppi"], 4), first=10, workers=1, group_size=None)
    assert [[num for num, _ in g] for g in groups] == [list(range(10, 18))]
    assert [o for _, o in groups[0]] == sweep(["vanilla", "wgppi"], 4)


def test_default_size_cuts_every_family_into_one_group_per_worker_with_each_algo() -> None:
    """Fig. 3.1's layout, 3 envs x 2 algorithms x 50 seeds on 2 workers: 6 groups of 50, each
    env's 100 jobs on both workers at once, each group with 25 consecutive seeds of each
    algorithm; 3 workers cut 50 seeds into 17 + 16 + 17."""
    jobs = [
        [f"env={e}", f"algo={a}", f"seed={s}"]
        for e in ("cartpole", "cartpole_v1", "acrobot")
        for a in ("vanilla", "knn")
        for s in range(50)
    ]
    groups = seed_groups(jobs, first=0, workers=2, group_size=None)
    assert [len(g) for g in groups] == [50] * 6
    assert sorted(num for g in groups for num, _ in g) == list(range(300))
    for g in groups:
        assert len({o[0] for _, o in g}) == 1  # one env
        assert sorted(sum(o[1] == f"algo={a}" for _, o in g) for a in ("knn", "vanilla")) == [
            25,
            25,
        ]
        seeds = [int(o[2].split("=")[1]) for _, o in g]
        assert seeds[:25] == seeds[25:] and seeds[:25] in (list(range(25)), list(range(25, 50)))
    three = seed_groups(sweep(["vanilla"], 50), first=0, workers=3, group_size=None)
    assert [len(g) for g in three] == [17, 16, 17]
    assert [num for g in three for num, _ in g] == list(range(50))


def test_group_size_cuts_each_family_evenly() -> None:
    """7 seeds in groups of at most 3: 3 groups of 2-3 seeds, never 3 + 3 + 1; two algorithms
    of 7 seeds in groups of at most 5: 5 + 4 + 5; one seed of two algorithms on two workers:
    one seed each."""
    groups = seed_groups(sweep(["knn"], 7), first=0, workers=4, group_size=3)
    assert sorted(len(g) for g in groups) == [2, 2, 3]
    one = seed_groups(sweep(["knn"], 7), first=0, workers=4, group_size=100)
    assert [len(g) for g in one] == [7]
    two = seed_groups(sweep(["knn", "wgppi"], 7), first=0, workers=1, group_size=5)
    assert [len(g) for g in two] == [5, 4, 5]
    assert sorted(num for g in two for num, _ in g) == list(range(14))
    single = seed_groups(sweep(["knn", "wgppi"], 1), first=0, workers=2, group_size=None)
    assert [[num for num, _ in g] for g in single] == [[0], [1]]


def test_other_overrides_split_groups_and_seed_and_algo_forms_are_recognised() -> None:
    jobs = [
        ["algo=knn", "seed=0"],
        ["algo=knn", "+seed=1"],
        ["algo=knn", "env=acrobot", "seed=2"],
        ["algo=vanilla", "algo.delta=0.1", "seed=3"],
        ["env=acrobot", "+algo.k=5", "~seed"],
        ["algo=knn", "iterations=3", "seed=5"],
    ]
    groups = seed_groups(jobs, first=0, workers=1, group_size=10)
    assert [[num for num, _ in g] for g in groups] == [[0, 1, 3], [2, 4], [5]]


def test_a_group_size_below_one_is_refused() -> None:
    with pytest.raises(ConfigError) as bad:
        seed_groups(sweep(["knn"], 3), first=0, workers=2, group_size=0)
    assert str(bad.value) == "hydra.launcher.group_size=0 is invalid: must be >= 1"


@pytest.mark.parametrize("n_jobs", [0, -2, 1.5, "2"])
def test_a_launcher_n_jobs_other_than_minus_one_or_positive_is_refused(n_jobs) -> None:
    with pytest.raises(ConfigError, match=f"hydra.launcher.n_jobs={n_jobs} is invalid"):
        check_launcher(OmegaConf.create({"n_jobs": n_jobs, "group_size": None}))


@pytest.mark.parametrize("settings", [{"n_jobs": -1}, {"n_jobs": 3, "group_size": 2}, {}])
def test_the_launchers_settings_that_run(settings) -> None:
    check_launcher(OmegaConf.create(settings))  # no n_jobs: a submitit launcher's settings


@pytest.mark.parametrize(
    ("argv", "started"),
    [
        (["-m", "seed=range(50)"], True),
        (["algo=wgppi", "--multirun", "experiment=fig3_2"], True),
        (["seed=0"], False),  # a single run
        (["-m", "seed=range(5)", "hydra/launcher=joblib"], False),
        (["-m", "seed=range(5)", "hydra.launcher.n_jobs=1"], False),
        (["-m", "hydra/sweeper=search"], False),
        (["-m", "seed=range(5)", "--cfg", "job"], False),
        (["-m", "seed=range(5)", "--config-dir=elsewhere"], False),
    ],
)
def test_a_sweeps_workers_start_first_only_where_the_command_line_says_their_number(
    argv: list[str], started: bool
) -> None:
    workers = joblib.cpu_count()
    assert pool_workers(argv) == (workers if started and workers > 1 else None)


def _gone(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ", 1)[1].startswith("Z")  # exited, not yet reaped
    except FileNotFoundError:
        return True


def test_a_started_pool_is_the_launchs_with_training_loaded_and_stopping_kills_it() -> None:
    """The pool started before a sweep is composed is the one its launch takes (the same
    settings); each worker imported the training and froze what it loaded as it started; once
    stopped, its workers are gone."""
    start_worker_pool(2)
    pool = worker_pool(2)
    try:
        assert worker_pool(2) is pool
        pids = {pool.submit(os.getpid).result() for _ in range(8)}  # the workers that ran them
        assert pids and os.getpid() not in pids
        frozen = [pool.submit(gc.get_freeze_count).result() for _ in range(4)]
        assert min(frozen) > 10_000  # torch's and the learners' objects, frozen
    finally:
        stop_worker_pool()
    deadline = time.monotonic() + 60
    while not all(_gone(pid) for pid in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert all(_gone(pid) for pid in pids)


def test_the_failure_summary_names_every_failed_job() -> None:
    from hydra.core.utils import JobReturn, JobStatus

    from hrl_trpo.sweeps.launch import failure_summary

    ok = JobReturn(overrides=["seed=0"], status=JobStatus.COMPLETED, _return_value=1.0)
    bad = [
        JobReturn(overrides=[f"seed={s}"], status=JobStatus.FAILED, _return_value=error)
        for s, error in ((1, ValueError("first line\nsecond")), (2, KeyboardInterrupt()))
    ]
    assert failure_summary([ok]) == []
    assert failure_summary([ok, *bad]) == [
        "2 of 3 jobs failed:",
        "  seed=1: first line",
        "  seed=2: KeyboardInterrupt",
    ]


def test_a_sweep_ends_on_one_line_with_what_to_run_next() -> None:
    from hydra.core.utils import JobReturn, JobStatus

    from hrl_trpo.sweeps.launch import closing_line

    ok = [JobReturn(overrides=[f"seed={s}"], status=JobStatus.COMPLETED) for s in range(3)]
    bad = JobReturn(overrides=["seed=3"], status=JobStatus.FAILED, _return_value=ValueError("x"))
    assert closing_line(ok, 12.4, "runs/my sweep") == (
        "sweep: 3 jobs finished in 12s -> runs/my sweep; report them: "
        "hrl-trpo-report 'runs/my sweep'"
    )
    assert closing_line([*ok, bad], 61.0, "runs/s") == (
        "sweep: 3 of 4 jobs finished in 61s, 1 failed -> runs/s; what to resume: "
        "hrl-trpo-status runs/s"
    )


@pytest.fixture
def loader_and_master():
    """Hydra's config loader and a multirun's master config, as a sweeper holds them."""
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.types import RunMode

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        loader = GlobalHydra.instance().config_loader()
        master = loader.load_configuration("config", ["experiment=fig3_2"], RunMode.MULTIRUN)
        str(master.hydra.sweep.dir)  # resolved once, with its ${now:} and ${uid:}, as Hydra does
        yield loader, master


@pytest.mark.parametrize(
    "template",
    [
        ["experiment=fig3_2", "algo={algo}", "seed={seed}"],
        ["seed={seed}", "algo={algo}", "algo.delta=0.02", "iterations=7"],
        ["algo={algo}", "env=acrobot", "policy.init_scale=0.1", "seed={seed}", "resume=true"],
    ],
)
def test_a_family_composed_once_gives_every_job_hydras_own_config(
    loader_and_master, template: list[str]
) -> None:
    """Jobs of two families, their seeds in any order: the composer's config of each job, every
    key of it (hydra's node too: task overrides, override_dirname, choices), equals Hydra's
    ``load_sweep_config``, and the sweep's directory resolves to the master's (its cache); its
    task (made from the family's first) equals :func:`task_config` of Hydra's, schema and
    struct flag too."""
    loader, master = loader_and_master
    compose = SweepComposer(loader, master)
    for algo in ("vanilla", "wgppi"):
        for seed in (0, 7, 3, 12):
            overrides = [o.format(algo=algo, seed=seed) for o in template]
            ours, hydras = compose(overrides), loader.load_sweep_config(master, overrides)
            assert OmegaConf.to_container(ours) == OmegaConf.to_container(hydras)
            assert ours.seed == seed and ours.hydra.job.override_dirname == (
                hydras.hydra.job.override_dirname
            )
            assert ours.hydra.sweep.dir == hydras.hydra.sweep.dir == master.hydra.sweep.dir
            task, hydras_task = compose.task(ours, overrides), task_config(hydras)
            assert OmegaConf.to_container(task) == OmegaConf.to_container(hydras_task)
            assert OmegaConf.get_type(task) is OmegaConf.get_type(hydras_task)
            assert OmegaConf.is_struct(task) and task.seed == seed and "hydra" not in task
            OmegaConf.set_readonly(ours, True)  # as Hydra's run_job leaves a job's config
            OmegaConf.set_readonly(task, True)  # a job's task is its own, not its family's
    assert len(compose._first) == len(compose._tasks) == 2  # one composition per family


def test_a_family_the_checks_composed_reaches_its_workers_and_is_not_composed_again(
    loader_and_master, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The launching process keeps each family's first config as its checks composed it
    (:func:`keep_first`); a worker given them (pickled, as the pool sends them) composes none of
    its jobs, and each job's config is every key Hydra's ``load_sweep_config`` gives. They are
    handed out only for the very master config they were composed from."""
    loader, master = loader_and_master
    for algo in ("vanilla", "wgppi"):
        job = [f"algo={algo}", "iterations=7", "seed=0"]
        keep_first(master, job, loader.load_sweep_config(master, job))
    jobs = [(k, ["algo=wgppi", "iterations=7", f"seed={k}"]) for k in (5, 9)]
    firsts = kept_firsts(master, jobs)
    assert list(firsts) == [("algo=wgppi", "iterations=7")]  # only the group's own families
    assert kept_firsts(master.copy(), jobs) == {}  # another master: composed anew
    hydras = {k: loader.load_sweep_config(master, overrides) for k, overrides in jobs}

    def not_again(*args: object) -> None:
        raise AssertionError("a kept family was composed again")

    monkeypatch.setattr(loader, "load_sweep_config", not_again)
    compose = SweepComposer(loader, master, pickle.loads(pickle.dumps(firsts)))
    for k, overrides in jobs:
        ours = compose(overrides)
        assert OmegaConf.to_container(ours) == OmegaConf.to_container(hydras[k])
        assert OmegaConf.to_yaml(ours) == OmegaConf.to_yaml(hydras[k])  # the .hydra/ files' text
        assert ours.hydra.sweep.dir == master.hydra.sweep.dir and ours.seed == k


def test_a_bad_seed_of_a_family_fails_as_hydra_fails_it(loader_and_master) -> None:
    loader, master = loader_and_master
    compose = SweepComposer(loader, master)
    compose(["algo=vanilla", "seed=1"])
    with pytest.raises(ConfigCompositionException) as ours:
        compose(["algo=vanilla", "seed=abc"])
    with pytest.raises(ConfigCompositionException) as hydras:
        loader.load_sweep_config(master, ["algo=vanilla", "seed=abc"])
    assert str(ours.value) == str(hydras.value)


def test_checking_a_batch_raises_what_composing_raises_and_changes_no_config(
    loader_and_master,
) -> None:
    """``check`` (the sweeper's test of a batch before launching) applies a family's other seeds
    to a scratch copy: the same error as Hydra's for a bad one, and the family's first config,
    from which the jobs are composed, untouched."""
    loader, master = loader_and_master
    compose = SweepComposer(loader, master)
    for seed in (4, 0, 9):
        compose.check(["algo=knn", f"seed={seed}"])
    assert compose(["algo=knn", "seed=2"]).seed == 2
    assert compose._first[("algo=knn",)][0].seed == 4  # the family's first, as composed
    with pytest.raises(ConfigCompositionException) as ours:
        compose.check(["algo=knn", "seed=1.5"])
    with pytest.raises(ConfigCompositionException) as hydras:
        loader.load_sweep_config(master, ["algo=knn", "seed=1.5"])
    assert str(ours.value) == str(hydras.value)
    with pytest.raises(ConfigCompositionException):  # a new family is composed in full
        compose.check(["algo=knn", "algo.delta=abc", "seed=0"])


def _job_config(loader, master, tmp_path: Path, extra: list[str]):
    cfg = loader.load_sweep_config(master, ["algo=wgppi", "seed=3", *extra])
    with open_dict(cfg):
        cfg.hydra.sweep.dir = str(tmp_path / "sweep")
        cfg.hydra.job.id, cfg.hydra.job.num = "job_7", 7
    return cfg, task_config(cfg)


@pytest.mark.parametrize(
    "extra",
    [[], ["hydra.job.chdir=true"], ["hydra.output_subdir=null"], ["hydra.output_subdir=meta"]],
)
def test_starting_a_job_writes_and_returns_what_hydras_run_job_does(
    loader_and_master, tmp_path: Path, extra: list[str]
) -> None:
    """:func:`start_job` against Hydra's ``run_job`` on the same job: the same directory and
    files, byte for byte, and the same return (its task and hydra configs key for key, their
    schema and struct flag, working directory, task name, status), the cwd left as it was."""
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.utils import JobStatus, run_job
    from hydra.types import HydraContext

    loader, master = loader_and_master
    context = HydraContext(config_loader=loader, callbacks=Callbacks(master))
    assert GlobalHydra.instance().is_initialized()
    sweep = tmp_path / "sweep"

    def made() -> dict[str, bytes]:
        return {str(f.relative_to(sweep)): f.read_bytes() for f in sweep.rglob("*") if f.is_file()}

    cwd = Path.cwd()
    cfg, task = _job_config(loader, master, tmp_path, extra)
    ours = start_job(context, lambda c: None, cfg, task)
    assert Path.cwd() == cwd
    our_files = made()
    shutil.rmtree(sweep)
    cfg, _ = _job_config(loader, master, tmp_path, extra)
    theirs = run_job(
        task_function=lambda c: None,
        config=cfg,
        job_dir_key="hydra.sweep.dir",
        job_subdir_key="hydra.sweep.subdir",
        hydra_context=context,
        configure_logging=False,
    )
    assert our_files == made()
    assert ("hydra.yaml" in " ".join(our_files)) == ("hydra.output_subdir=null" not in extra)
    assert ours.status == theirs.status == JobStatus.COMPLETED
    for field in ("overrides", "working_dir", "task_name"):
        assert getattr(ours, field) == getattr(theirs, field), field
    for field in ("cfg", "hydra_cfg"):
        a, b = getattr(ours, field), getattr(theirs, field)
        assert OmegaConf.to_container(a) == OmegaConf.to_container(b), field
        assert OmegaConf.get_type(a) is OmegaConf.get_type(b), field
        assert OmegaConf.is_struct(a) == OmegaConf.is_struct(b), field
    assert ours.hydra_cfg.hydra.runtime.output_dir == str(sweep / cfg.hydra.sweep.subdir)


def test_the_queue_watcher_never_reads_a_task_that_has_not_ended_as_done() -> None:
    """``squeue``'s states of a task still alive (starting again after a requeue, suspended,
    signalled) read as not done, as submitit's own states do; ended ones and a task ``squeue``
    no longer lists read as done."""
    from hydra_plugins.hrl_trpo_launcher._slurm_queue import GONE, NOT_ENDED, QueueWatcher

    watcher = QueueWatcher(delay_s=60)
    alive = ["PENDING", "RUNNING", "REQUEUED", "COMPLETING", "PREEMPTED", *NOT_ENDED]
    ended = ["COMPLETED", "CANCELLED", "FAILED", "TIMEOUT", "OUT_OF_MEMORY", "NODE_FAIL"]
    lines = [f"7_{k}|{state}" for k, state in enumerate(alive + ended)]
    watcher._registered = {f"7_{k}" for k in range(len(lines) + 1)}
    watcher._info_dict = watcher.read_info("\n".join(lines))
    watcher._last_status_check = float("inf")  # read what is set, call nothing
    done = {k: watcher.is_done(f"7_{k}", mode="cache") for k in range(len(lines) + 1)}
    assert [done[k] for k in range(len(alive))] == [False] * len(alive)
    assert all(done[k] for k in range(len(alive), len(lines)))
    assert watcher.get_state(f"7_{len(lines)}", mode="cache") == GONE and done[len(lines)]


@pytest.mark.slow
def test_a_refused_slurm_submission_is_one_line_naming_how_to_submit_again(tmp_path) -> None:
    """sbatch failing (no controller, here an sbatch that says so) ends the sweep in one line
    with its reason, nothing run, and the command that submits the sweep again; that command
    is taken."""
    fake = tmp_path / "bin"
    fake.mkdir()
    (fake / "sbatch").write_text(
        "#!/bin/sh\necho 'sbatch: error: Batch job submission failed: Unable to contact slurm "
        "controller (connect failure)' >&2\nexit 1\n"
    )
    (fake / "sbatch").chmod(0o755)
    env = {**cli_env(), "PATH": f"{fake}{os.pathsep}{os.environ['PATH']}"}
    sweep = tmp_path / "s"
    args = ["-m", "seed=0", "iterations=1", "algo.batch_steps=60", "hydra/launcher=slurm",
            "hydra.launcher.partition=cpu", f"hydra.sweep.dir={sweep}"]  # fmt: skip
    for extra in ([], ["resume=true"]):
        proc = subprocess.run([sys.executable, "-m", "hrl_trpo", *args, *extra],
                              capture_output=True, text=True, env=env, timeout=240)  # fmt: skip
        assert proc.returncode == 2, proc.stderr[-3000:]
        (line,) = proc.stderr.strip().splitlines()
        assert line.startswith("hrl_trpo: error: Slurm refused the submission (sbatch: error: ")
        assert line.endswith(f"the same command with hydra.sweep.dir={sweep} resume=true "
                             "submits the sweep")  # fmt: skip
        assert not list(sweep.rglob("metrics.mcap"))
