"""The command line, through a subprocess: runs, sweeps on every launcher, presets, bad input."""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hrl_trpo.app.cli import CONF_DIR, mode_needs_composing
from hrl_trpo.app.errors import INTERRUPTED
from hrl_trpo.logs.mcaplog import read_run

pytestmark = pytest.mark.slow  # subprocesses: `pytest -m "not slow"` skips them

TINY = ["iterations=2", "algo.batch_steps=60", "torch_threads=1"]


def cli_env() -> dict[str, str]:
    """This environment without ``HYDRA_FULL_ERROR``: the CLI's errors as a user sees them."""
    return {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}


def cli(*args: str, cwd: Path | None = None, timeout: float = 240) -> subprocess.CompletedProcess:
    env = cli_env()
    return subprocess.run(
        [sys.executable, "-m", "hrl_trpo", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        env=env,
        timeout=timeout,
    )


def test_a_sweep_prints_each_groups_progress_and_ends_on_what_to_run_next(tmp_path: Path) -> None:
    """Two seed groups, a progress line at most every 0.2 s: each group names itself while it
    trains, and the sweep's last line counts its jobs and gives the report's command."""
    proc = cli("-m", "seed=range(4)", "iterations=40", "algo.batch_steps=500",
               "progress_interval_s=0.2", f"hydra.sweep.dir={tmp_path / 's'}")  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    text = proc.stdout + proc.stderr
    for group in ("group 0", "group 1"):
        assert re.search(rf"{group}: \d+/80 iterations, [0-2]/2 runs finished, \d+s, ", text)
    last, where = text.strip().splitlines()[-1], re.escape(str(tmp_path / "s"))
    assert re.search(rf"sweep: 4 jobs finished in \d+s -> {where}; report them: "
                     rf"hrl-trpo-report {where}$", last)  # fmt: skip


def done_lines(proc: subprocess.CompletedProcess) -> list[str]:
    return [
        ln for ln in (proc.stdout + proc.stderr).splitlines() if "][hrl_trpo][INFO] - done" in ln
    ]


def job_dirs(sweep: Path) -> list[Path]:
    return sorted(p.parent for p in sweep.glob("*/metrics.mcap"))


def test_single_run_writes_log_and_hydra_config(tmp_path) -> None:
    proc = cli(*TINY, f"hydra.run.dir={tmp_path}")
    assert proc.returncode == 0, proc.stderr
    assert len(done_lines(proc)) == 1
    assert (tmp_path / ".hydra" / "config.yaml").exists()
    assert len(read_run(tmp_path / "metrics.mcap").iterations) == 2


FROZEN_RUN = """\
import atexit, gc, sys
import hrl_trpo.app.callbacks as callbacks
import hrl_trpo.lazy as lazy

def loaded(real=callbacks.load_training):
    real()
    print("imported", gc.get_freeze_count(), lazy.torch_loaded(), flush=True)

callbacks.load_training = loaded
atexit.register(lambda: print("exiting", gc.get_freeze_count(), len(gc.get_objects()), flush=True))
sys.argv = ["hrl_trpo", *sys.argv[1:]]
from hrl_trpo.app.cli import main
main()
"""


def test_a_single_runs_process_freezes_its_imports_and_exits_past_the_collection(
    tmp_path: Path,
) -> None:
    """A single run imports the learners with the collector paused, then frozen (as a sweep's
    worker does), and exits with every object frozen, so the interpreter's shutdown collection
    walks none: and its log and files are whole all the same. The default run's linear softmax
    steps in closed form, so torch is not imported at all (:mod:`hrl_trpo.lazy`)."""
    proc = subprocess.run([sys.executable, "-c", FROZEN_RUN, *TINY, f"hydra.run.dir={tmp_path}"],
                          capture_output=True, text=True, env=cli_env(), timeout=240)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    imported = re.search(r"^imported (\d+) False$", proc.stdout, re.M)
    exiting = re.search(r"^exiting (\d+) (\d+)$", proc.stdout, re.M)
    assert imported and exiting, proc.stdout
    assert int(imported[1]) > 50_000  # numpy's, numba's, gymnasium's and Hydra's, frozen
    assert int(exiting[1]) > int(imported[1]) and int(exiting[2]) < 1000  # nothing left to walk
    assert len(read_run(tmp_path / "metrics.mcap").iterations) == 2
    done = json.loads((tmp_path / "done.json").read_text())
    assert (done["ended"], done["iterations"]) == ("finished", 2)
    log = (tmp_path / "metrics.mcap").read_bytes()
    assert done["log"]["sha256"] == hashlib.sha256(log).hexdigest()
    assert "done " in (tmp_path / "hrl_trpo.log").read_text()


LAUNCHERS = ["groups", "basic", "joblib", "submitit_local", "groups_submitit_local"]


@pytest.mark.parametrize("launcher", LAUNCHERS)
def test_two_seed_multirun_on_each_launcher(tmp_path, launcher: str) -> None:
    """``groups`` is the default of ``-m``; every launcher gives each seed its own directory."""
    extra = [] if launcher == "groups" else [f"hydra/launcher={launcher}"]
    proc = cli("-m", *TINY, "seed=0,1", f"hydra.sweep.dir={tmp_path}", *extra)
    assert proc.returncode == 0, proc.stderr
    dirs = job_dirs(tmp_path)
    assert [d.name.split("_", 1)[0] for d in dirs] == ["0", "1"]
    assert "seed=0" in dirs[0].name and "seed=1" in dirs[1].name
    seeds = [read_run(d / "metrics.mcap").metadata["run"]["seed"] for d in dirs]
    assert seeds == ["0", "1"]
    assert (dirs[0] / ".hydra" / "overrides.yaml").read_text().count("seed=0") == 1
    if "submitit" not in launcher:  # submitit jobs log to .submitit/<job>/ instead
        assert len(done_lines(proc)) == 2


PROBE = """
import json, os
from hydra.core.hydra_config import HydraConfig
from hydra.experimental.callback import Callback

class Probe(Callback):
    def _note(self, when, config, **more):
        out = HydraConfig.get().runtime.output_dir
        line = {"when": when, "seed": config.seed, "logged": os.path.exists(out + "/metrics.mcap")}
        with open(os.environ["PROBE_FILE"], "a") as f:
            f.write(json.dumps({**line, **more}) + "\\n")

    def on_job_start(self, config, **kwargs):
        self._note("start", config)

    def on_job_end(self, config, job_return, **kwargs):
        self._note("end", config, status=job_return.status.name)
"""


@pytest.mark.parametrize("launcher", ["groups", "joblib", "groups_submitit_local"])
def test_job_callbacks_see_each_job_start_before_and_end_after_its_training(
    tmp_path, launcher: str
) -> None:
    """A user's Hydra callback (``+hydra.callbacks.x``) on a seed-group launcher, as on Hydra's
    own: ``on_job_start`` before the job has a log, ``on_job_end`` after, with its status and
    config, for every job."""
    (tmp_path / "probe.py").write_text(PROBE)
    notes = tmp_path / "notes.jsonl"
    env = cli_env()
    env.update(PYTHONPATH=str(tmp_path), PROBE_FILE=str(notes))
    proc = subprocess.run(
        [sys.executable, "-m", "hrl_trpo", "-m", *TINY, "seed=0,1",
         f"hydra/launcher={launcher}", "+hydra.callbacks.probe._target_=probe.Probe",
         f"hydra.sweep.dir={tmp_path / 'sweep'}"],
        capture_output=True, text=True, env=env, timeout=240,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    seen = sorted(
        (n["seed"], n["when"], n["logged"], n.get("status"))
        for n in map(json.loads, notes.read_text().splitlines())
    )
    assert seen == [
        (0, "end", True, "COMPLETED"),
        (0, "start", False, None),
        (1, "end", True, "COMPLETED"),
        (1, "start", False, None),
    ]


def _children(pid: int) -> dict[int, str]:
    """The processes whose parent is ``pid``: their command lines."""
    out = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            if int(fields[1]) == pid:
                cmd = (stat.parent / "cmdline").read_bytes().replace(b"\0", b" ").decode()
                out[int(stat.parent.name)] = cmd
        except (OSError, IndexError, ValueError):  # gone meanwhile
            continue
    return out


@pytest.mark.parametrize("launcher", ["groups", "joblib"])
def test_a_worker_killed_mid_sweep_ends_it_in_one_line_that_says_how_to_finish(
    tmp_path, launcher: str
) -> None:
    """kill -9 of a worker (as the OOM killer does), on the seed-group launcher and on Hydra's
    joblib one: the sweep ends at once with exit status 1 and one line naming the signal and
    the status command, no traceback; the jobs' records so far are kept and the status command
    prints how to finish the sweep."""
    sweep = tmp_path / "sweep"
    env = cli_env()
    proc = subprocess.Popen(
        [sys.executable, "-m", "hrl_trpo", "-m", "iterations=5000", "algo.batch_steps=100",
         "seed=0,1", f"hydra/launcher={launcher}", f"hydra.sweep.dir={sweep}"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while len(list(sweep.glob("*/metrics.mcap"))) < 2 and time.monotonic() < deadline:
            time.sleep(0.2)
        workers = [p for p, cmd in _children(proc.pid).items() if "LokyProcess" in cmd]
        assert workers, _children(proc.pid)
        os.kill(workers[0], signal.SIGKILL)
        _, stderr = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 1, stderr
    assert "Traceback" not in stderr
    assert "resource_tracker" not in stderr  # loky's cleanup of the dead worker, silenced
    assert stderr.strip().splitlines()[-1] == (
        "hrl_trpo: error: a worker process died (exit codes {SIGKILL(-9)}: killed, or out of "
        "memory); every finished iteration is kept, and "
        f"`hrl-trpo-status {sweep}` prints the command that finishes the sweep"
    )
    status = subprocess.run([sys.executable, "-m", "hrl_trpo.sweeps.status", str(sweep)],
                            capture_output=True, text=True, timeout=120)  # fmt: skip
    assert status.returncode == 0, status.stderr
    assert status.stdout.splitlines()[0] == f"sweep {sweep}: 2 jobs: 2 partial"
    assert status.stdout.strip().endswith(f"resume=true hydra.sweep.dir={sweep}")


def test_seed_groups_log_what_the_one_by_one_launcher_logs(tmp_path) -> None:
    """Three seeds as one group (``hydra.launcher.group_size=3``) and one by one (``basic``):
    the same records, seed by seed, timings aside."""
    args = ("-m", "iterations=3", "algo.batch_steps=300", "seed=0,1,2")
    grouped = cli(*args, "hydra.launcher.group_size=3", f"hydra.sweep.dir={tmp_path / 'g'}")
    single = cli(*args, "hydra/launcher=basic", f"hydra.sweep.dir={tmp_path / 'b'}")
    assert grouped.returncode == 0 and single.returncode == 0, grouped.stderr + single.stderr
    assert "as 1 seed groups" in grouped.stderr + grouped.stdout
    timing = ["wall_time", "sample_seconds", "update_seconds"]
    for g, b in zip(job_dirs(tmp_path / "g"), job_dirs(tmp_path / "b"), strict=True):
        assert g.name == b.name
        ours, theirs = read_run(g / "metrics.mcap"), read_run(b / "metrics.mcap")
        assert ours.iterations.drop(columns=timing).equals(theirs.iterations.drop(columns=timing))
        assert ours.episodes.equals(theirs.episodes)


def test_sweeps_started_in_the_same_second_do_not_share_a_directory(tmp_path) -> None:
    env = cli_env()
    cmd = [sys.executable, "-m", "hrl_trpo", "-m", *TINY, "seed=0"]
    procs = [
        subprocess.Popen(
            cmd, cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
        )
        for _ in range(2)
    ]
    for p in procs:
        assert p.wait(timeout=240) == 0, p.stderr.read()
    sweeps = sorted((tmp_path / "runs" / "multirun").glob("*/*"))
    assert len(sweeps) == 2 and all(len(job_dirs(s)) == 1 for s in sweeps)


def test_the_card_command_as_written_with_m_after_the_overrides(tmp_path) -> None:
    """``python -m hrl_trpo algo=wgppi env=cartpole -m 'seed=range(50)'`` (at tiny scale)."""
    proc = cli(
        "algo=wgppi", "env=cartpole", "-m", "seed=range(2)", "iterations=1",
        "algo.batch_steps=100", f"hydra.sweep.dir={tmp_path}",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert len(done_lines(proc)) == 2
    assert sorted(p.name for p in tmp_path.glob("*/metrics.mcap")) == ["metrics.mcap"] * 2
    cfg = cli("algo=knn", "--cfg", "job", "algo.k=7")
    assert cfg.returncode == 0 and "k: 7" in cfg.stdout and "name: knn" in cfg.stdout
    both = cli("seed=1", "-m", "--cfg", "job")
    assert both.returncode == 2
    assert both.stderr.strip().splitlines() == [
        "hrl_trpo: error: -m and --cfg cannot be combined: give one run mode or --cfg/--info"
    ]


def test_no_config_sets_hydra_mode() -> None:
    """What lets start-up skip Hydra's composition for the mode
    (``hrl_trpo.app.cli.mode_needs_composing``):
    no config file has a ``mode:`` key, and neither the primary config nor any experiment preset
    composes to a ``hydra.mode``."""
    from hydra import compose, initialize_config_dir

    for path in CONF_DIR.rglob("*.yaml"):  # no file of any group, at any package
        assert not re.search(r"^\s*mode\s*:", path.read_text(), re.M), path
    presets = [None, *sorted(p.stem for p in (CONF_DIR / "experiment").glob("*.yaml"))]
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        for name in presets:
            overrides = [] if name is None else [f"experiment={name}"]
            cfg = compose("config", overrides=overrides, return_hydra_config=True)
            assert cfg.hydra.mode is None, name


def test_the_mode_is_composed_only_when_the_command_line_may_set_it(monkeypatch) -> None:
    monkeypatch.setattr(sys, "argv", ["hrl_trpo", "-m", "seed=0,1"])
    assert not mode_needs_composing(["seed=0,1", "experiment=fig3_1"])
    assert mode_needs_composing(["hydra.mode=MULTIRUN"])
    assert mode_needs_composing(["+hydra.searchpath=[file://x]"])
    for flag in (["--config-dir=elsewhere"], ["-cd", "elsewhere"], ["-cdelsewhere"], ["-cn", "x"]):
        monkeypatch.setattr(sys, "argv", ["hrl_trpo", *flag, "seed=1"])
        assert mode_needs_composing(["seed=1"]), flag
    monkeypatch.setattr(sys, "argv", ["hrl_trpo", "-c", "job", "seed=1"])  # --cfg: no config
    assert not mode_needs_composing(["seed=1"])


def test_hydra_mode_on_the_command_line_still_sweeps(tmp_path) -> None:
    """``hydra.mode=MULTIRUN`` without ``-m``: Hydra composes for the mode, and sweeps."""
    proc = cli("hydra.mode=MULTIRUN", *TINY, "seed=0,1", f"hydra.sweep.dir={tmp_path}")
    assert proc.returncode == 0, proc.stderr
    assert [d.name.split("_", 1)[0] for d in job_dirs(tmp_path)] == ["0", "1"]


@pytest.mark.parametrize("name", sorted(p.stem for p in (CONF_DIR / "experiment").glob("*.yaml")))
def test_every_experiment_preset_runs_at_tiny_scale(tmp_path, name: str) -> None:
    """``algo.batch_steps`` is not a key of Alg. 4 (``record_steps``): presets sweeping it keep
    their batches (at most 1000 steps)."""
    mixed = "hier_wgppi" in (CONF_DIR / "experiment" / f"{name}.yaml").read_text()
    tiny = [a for a in TINY if not (mixed and a.startswith("algo.batch_steps"))]
    seeds = ["seed=0"]
    if name.startswith("tune_"):  # a search: one trial of one seed, one fresh seed
        seeds = [f"hydra.sweeper.{k}=1" for k in ("n_trials", "seeds", "fresh_seeds")]
    proc = cli(
        "-m",
        f"experiment={name}",
        *tiny,
        *seeds,
        "env.max_episode_steps=30",
        f"hydra.sweep.dir={tmp_path}",
    )
    assert proc.returncode == 0, proc.stderr
    launched = [ln for ln in proc.stdout.splitlines() if "\t#" in ln and " : " in ln]
    assert launched and len(job_dirs(tmp_path)) == len(launched)


BAD_INPUT = [
    ("algo=nope", "algo/nope"),
    ("env=nope", "env/nope"),
    ("algo.delta=0", "algo.delta=0.0"),
    ("algo.delta=-0.5", "algo.delta=-0.5"),
    ("algo.batch_steps=-3", "algo.batch_steps=-3"),
    ("algo.gamma=1.5", "algo.gamma=1.5"),
    ("algo.gamma=0", "algo.gamma=0.0"),
    ("env.id=NoSuchEnv-v0", "NoSuchEnv-v0"),
    ("algo.dleta=0.1", "dleta"),
    ("algo.delta=big", "big"),
    ("seed=[", "seed=["),
    ("algo.k=5", "Could not override 'algo.k'"),  # vanilla has no baseline
    ("algo.name=knn", "algo.name='knn' does not match the chosen algo=vanilla"),
]


@pytest.mark.parametrize(("override", "needle"), BAD_INPUT)
def test_bad_input_exits_with_one_clear_line(tmp_path, override: str, needle: str) -> None:
    (tmp_path / "keep.txt").write_text("earlier work")
    proc = cli(*TINY, override, f"hydra.run.dir={tmp_path}")
    assert proc.returncode == 2
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("hrl_trpo: error: ") and needle in last, proc.stderr
    assert "Traceback" not in proc.stderr
    assert (tmp_path / "keep.txt").read_text() == "earlier work"
    assert not (tmp_path / "metrics.mcap").exists()


@pytest.mark.parametrize(
    ("preset", "swept"), [("fig3_2", "algo=vanilla,wgppi seed=range(50)"), ("tune_knn", "algo.k=")]
)
def test_a_sweep_preset_without_m_is_refused_and_writes_nothing(
    tmp_path, preset: str, swept: str
) -> None:
    """Run from an empty directory with the default output directories (tune_knn's is
    runs/search/tune_knn): one line naming the preset and -m, exit 2, the directory empty."""
    proc = cli(f"experiment={preset}", *TINY, cwd=tmp_path)
    assert proc.returncode == 2
    (line,) = proc.stderr.strip().splitlines()
    assert line.startswith(f"hrl_trpo: error: experiment={preset} defines a sweep ({swept}")
    assert f"add -m to run it, e.g. python -m hrl_trpo -m experiment={preset};" in line
    assert list(tmp_path.iterdir()) == []
    shown = cli(f"experiment={preset}", "--cfg", "job", cwd=tmp_path)  # showing it is no run
    assert shown.returncode == 0 and "iterations:" in shown.stdout, shown.stderr


@pytest.mark.parametrize(
    ("override", "hint", "keys"),
    [
        (
            "algo.dleta=0.1",
            "did you mean algo.delta?",
            "Its keys: name, gamma, advantage_norm, delta,",
        ),
        ("env.mx_episode_steps=3", "did you mean env.max_episode_steps?", "Its keys: id,"),
        ("delta=0.1", "did you mean algo.delta?", "Its keys: algo, env,"),
        ("algo.k=5", "has no key 'k'; its keys:", "its keys: name, gamma, advantage_norm, delta,"),
    ],
)
def test_a_mistyped_key_names_the_nearest_keys(tmp_path, override: str, hint: str, keys: str):
    proc = cli(*TINY, override, f"hydra.run.dir={tmp_path / 'run'}")
    assert proc.returncode == 2
    (line,) = proc.stderr.strip().splitlines()
    key = override.split("=")[0]
    assert line.startswith(f"hrl_trpo: error: Could not override '{key}': "), line
    assert hint in line and keys in line, line
    assert not (tmp_path / "run").exists()


def test_unwritable_output_directory(tmp_path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    proc = cli(*TINY, f"hydra.run.dir={blocker}/run")
    assert proc.returncode == 2
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("hrl_trpo: error: ") and str(blocker) in last
    assert blocker.read_text() == "not a directory"


def files_of(directory: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(directory)): p.read_bytes() for p in directory.rglob("*") if p.is_file()
    }


def test_rerun_into_a_finished_run_directory_touches_none_of_its_files(tmp_path) -> None:
    assert cli(*TINY, f"hydra.run.dir={tmp_path}").returncode == 0
    before = files_of(tmp_path)
    assert {"metrics.mcap", ".hydra/config.yaml", ".hydra/overrides.yaml"} <= set(before)
    proc = cli(*TINY, "seed=5", f"hydra.run.dir={tmp_path}")
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [
        f"hrl_trpo: error: hydra.run.dir={str(tmp_path)!r} already holds a run: pick a new "
        "hydra.run.dir, or add resume=true to continue it; nothing in it was touched"
    ]
    assert files_of(tmp_path) == before


def test_two_runs_started_together_into_one_directory_leave_the_winners_files(tmp_path) -> None:
    def start(seed: int) -> subprocess.Popen:
        args = [
            sys.executable,
            "-m",
            "hrl_trpo",
            *TINY,
            f"seed={seed}",
            f"hydra.run.dir={tmp_path}",
        ]
        return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    procs = [start(1), start(2)]
    results = [(p.wait(timeout=240), p.stderr.read()) for p in procs]
    codes = sorted(code for code, _ in results)
    assert codes == [0, 2]
    (loser,) = [err for code, err in results if code == 2]
    assert "nothing in it was touched" in loser.splitlines()[-1]
    (winner,) = [s for s, (code, _) in zip((1, 2), results, strict=True) if code == 0]
    assert f"seed={winner}" in (tmp_path / ".hydra" / "overrides.yaml").read_text()
    assert read_run(tmp_path / "metrics.mcap").metadata["run"]["seed"] == str(winner)


def test_an_invalid_value_writes_nothing(tmp_path) -> None:
    run_dir, sweep_dir = tmp_path / "run", tmp_path / "sweep"
    assert cli(*TINY, "algo.delta=-1", f"hydra.run.dir={run_dir}").returncode == 2
    assert not run_dir.exists()
    proc = cli("-m", *TINY, "algo.delta=0.01,-1", f"hydra.sweep.dir={sweep_dir}")
    assert proc.returncode == 2 and "algo.delta=-1.0 is invalid" in proc.stderr.splitlines()[-1]
    assert not sweep_dir.exists()  # one invalid job: the sweep starts none of its jobs


def test_a_bad_group_size_claims_no_sweep_directory(tmp_path) -> None:
    """Refused before the sweep directory is claimed: the corrected command runs into it."""
    sweep = tmp_path / "sweep"
    bad = cli("-m", *TINY, "seed=0,1", "hydra.launcher.group_size=0", f"hydra.sweep.dir={sweep}")
    assert bad.returncode == 2
    assert bad.stderr.strip().splitlines() == [
        "hrl_trpo: error: hydra.launcher.group_size=0 is invalid: must be >= 1"
    ]
    assert not sweep.exists() or not any(sweep.iterdir())
    good = cli("-m", *TINY, "seed=0,1", "hydra.launcher.group_size=1", f"hydra.sweep.dir={sweep}")
    assert good.returncode == 0, good.stderr
    assert len(job_dirs(sweep)) == 2


def test_a_second_sweep_into_one_sweep_directory_is_refused(tmp_path) -> None:
    assert cli("-m", *TINY, "seed=0", f"hydra.sweep.dir={tmp_path}").returncode == 0
    before = files_of(tmp_path)
    proc = cli("-m", *TINY, "seed=1", f"hydra.sweep.dir={tmp_path}")
    assert proc.returncode == 2 and "already holds a sweep" in proc.stderr.splitlines()[-1]
    assert files_of(tmp_path) == before


def test_full_error_env_var_still_gives_the_traceback(tmp_path) -> None:
    env = {**os.environ, "HYDRA_FULL_ERROR": "1"}
    proc = subprocess.run(
        [sys.executable, "-m", "hrl_trpo", *TINY, "algo.delta=-1", f"hydra.run.dir={tmp_path}"],
        capture_output=True,
        text=True,
        env=env,
    )
    assert proc.returncode != 0 and "Traceback" in proc.stderr


def test_help_shows_the_real_choices_sweeps_and_the_report() -> None:
    proc = cli("algo=wgppi", "--help")
    assert proc.returncode == 0 and "_schema" not in proc.stdout
    for text in ("python -m hrl_trpo -m seed='range(50)'", "python -m hrl_trpo.report",
                 "groups (the default of -m)", "name: wgppi", "on_fault: fail"):  # fmt: skip
        assert text in proc.stdout, text


def test_sigterm_stops_a_sweep_and_every_worker_in_one_line(tmp_path) -> None:
    args = ["-m", "iterations=400", "seed=range(4)", f"hydra.sweep.dir={tmp_path}"]
    proc = subprocess.Popen([sys.executable, "-m", "hrl_trpo", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)  # fmt: skip
    deadline = time.monotonic() + 120
    while not list(tmp_path.glob("*/metrics.mcap")) and time.monotonic() < deadline:
        time.sleep(0.2)
    time.sleep(1.0)
    proc.terminate()
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130
    named = INTERRUPTED.replace("resume=true", f"hydra.sweep.dir={tmp_path} resume=true")
    assert err.strip().splitlines()[-1] == f"hrl_trpo: error: {named}"

    def session() -> list[str]:  # the sweep's processes: it leads its own session
        ps = subprocess.run(["ps", "-eo", "sid="], capture_output=True, text=True).stdout
        return [sid for sid in ps.split() if sid == str(proc.pid)]

    deadline = time.monotonic() + 15  # the workers are terminated, not waited for
    while session() and time.monotonic() < deadline:
        time.sleep(0.2)
    assert session() == [], "a worker of the sweep outlived it"


def test_a_sweep_names_every_failed_job_and_records_its_error(tmp_path) -> None:
    faulty = ["env.id=FaultyCartPole-v1", "+env.kwargs={p: 0.3}", "env.max_episode_steps=30"]
    proc = cli("-m", *TINY, *faulty, "seed=range(4)", "env.on_fault=fail",
               f"hydra.sweep.dir={tmp_path}")  # fmt: skip
    assert proc.returncode == 2
    failed = sorted(p.parent.name for p in tmp_path.glob("*/error.txt"))
    assert failed, "p = 0.3 over 2 iterations of 60 steps fails some seed"
    lines = (proc.stdout + proc.stderr).splitlines()
    (count,) = [line for line in lines if "jobs failed:" in line]
    assert count.endswith(f"{len(failed)} of 4 jobs failed:")
    for name in failed:
        seed = name.split("seed=")[1]
        assert any(f"seed={seed}" in line and "bad value in an episode" in line for line in lines)
        assert "RunFault" in (tmp_path / name / "error.txt").read_text()
    finished = [p for p in tmp_path.glob("*/metrics.mcap") if p.parent.name not in failed]
    assert len(finished) == 4 - len(failed)
    assert all(not read_run(p).salvaged for p in finished)


def skipped_lines(proc: subprocess.CompletedProcess) -> list[str]:
    return [
        ln for ln in (proc.stdout + proc.stderr).splitlines() if "][hrl_trpo][INFO] - skipped" in ln
    ]


@pytest.mark.parametrize("launcher", ["groups", "basic"])
def test_resume_says_a_finished_job_was_not_re_run_and_trains_the_rest(
    tmp_path, launcher: str
) -> None:
    """``resume=true`` on a sweep whose job 0 finished and job 1 never started: job 0 says it
    was skipped (no ``done`` line, as if it had trained again) and keeps its log, job 1 trains."""
    extra = [] if launcher == "groups" else [f"hydra/launcher={launcher}"]
    args = ("-m", *TINY, "seed=0,1", f"hydra.sweep.dir={tmp_path}", *extra)
    assert cli(*args).returncode == 0
    first, second = job_dirs(tmp_path)
    before = (first / "metrics.mcap").read_bytes()
    shutil.rmtree(second)  # job 1 as if never started
    proc = cli(*args, "resume=true")
    assert proc.returncode == 0, proc.stderr
    (skipped,) = skipped_lines(proc)
    assert "seed=0" in skipped and "finished already, not re-run (2 iterations" in skipped
    assert skipped.endswith(f"-> {first}")
    (done,) = done_lines(proc)
    assert "seed=1" in done
    assert (first / "metrics.mcap").read_bytes() == before


def test_resume_of_a_finished_run_says_it_was_not_re_run(tmp_path) -> None:
    assert cli(*TINY, f"hydra.run.dir={tmp_path}").returncode == 0
    proc = cli(*TINY, "resume=true", f"hydra.run.dir={tmp_path}")
    assert proc.returncode == 0, proc.stderr
    assert done_lines(proc) == []
    (skipped,) = skipped_lines(proc)
    assert "finished already, not re-run (2 iterations" in skipped


def test_a_finished_sweep_extended_with_more_seeds_keeps_its_jobs(tmp_path) -> None:
    """``resume=true`` with more seeds: every finished job is kept where it is, log untouched,
    though the grid numbers its jobs anew; only the new seeds train. Other changes are refused."""
    args = ("-m", *TINY, "algo=vanilla,centred", f"hydra.sweep.dir={tmp_path}")
    assert cli(*args, "seed=range(2)").returncode == 0
    before = {d.name: (d / "metrics.mcap").read_bytes() for d in job_dirs(tmp_path)}
    assert len(before) == 4
    proc = cli(*args, "seed=range(3)", "resume=true")
    assert proc.returncode == 0, proc.stderr
    assert len(skipped_lines(proc)) == 4 and len(done_lines(proc)) == 2
    after = {d.name: (d / "metrics.mcap").read_bytes() for d in job_dirs(tmp_path)}
    assert len(after) == 6 and all(after[name] == log for name, log in before.items())
    status = cli_status(tmp_path)
    assert "6 jobs: 6 finished" in status
    fewer = cli(*args, "seed=range(1)", "resume=true")  # not an extension: seeds 1, 2 dropped
    assert fewer.returncode == 2 and "holds the sweep" in fewer.stderr
    other = cli("-m", *TINY, "algo=vanilla,knn", args[-1], "seed=range(3)", "resume=true")
    assert other.returncode == 2 and "holds the sweep" in other.stderr


def cli_status(sweep: Path) -> str:
    proc = subprocess.run(
        [sys.executable, "-m", "hrl_trpo.sweeps.status", str(sweep)],
        capture_output=True, text=True, env=cli_env(), timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    return proc.stdout
