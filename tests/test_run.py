"""End-to-end runs in-process: determinism, learning, metadata, and output-directory safety."""

from __future__ import annotations

import importlib.util
import logging
import os
import re
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
import torch
from hydra import compose, initialize_config_dir

from hrl_trpo.app.cli import CONF_DIR
from hrl_trpo.app.run import METRICS_FILE, env_seeds, run, run_group
from hrl_trpo.core.policies import LinearSoftmax
from hrl_trpo.envs.sampler import sample_episodes
from hrl_trpo.logs.mcaplog import read_run
from hrl_trpo.shared import TIMING, RunFault, UserError
from tests.helpers import assert_same_records

ITERATION_FIELDS = {
    "iteration",
    "env_steps",
    "episodes",
    "return_mean",
    "return_std",
    "return_min",
    "return_max",
    "surrogate_before",
    "surrogate_after",
    "kl",
    "step_size",
    "backtracks",
    "accepted",
    "grad_norm",
    "entropy",
    "wall_time",
}


def make_cfg(*overrides: str):
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose("config", overrides=list(overrides))


def run_records(tmp_path, name: str, *overrides: str):
    run(make_cfg(*overrides), tmp_path / name, progress=False)
    return read_run(tmp_path / name / METRICS_FILE)


def test_same_seed_logs_identical_records_and_seeds_differ(tmp_path) -> None:
    args = ("iterations=4", "algo.batch_steps=400", "env=acrobot")
    a = run_records(tmp_path, "a", "seed=7", *args)
    b = run_records(tmp_path, "b", "seed=7", *args)
    c = run_records(tmp_path, "c", "seed=8", *args)
    pd.testing.assert_frame_equal(
        a.iterations.drop(columns=list(TIMING)), b.iterations.drop(columns=list(TIMING))
    )
    pd.testing.assert_frame_equal(a.episodes, b.episodes)
    assert not a.episodes["return"].equals(c.episodes["return"])


@pytest.mark.parametrize("env", ["acrobot", "cartpole_v1"])
def test_sub_envs_are_seeded_from_the_run_seed(tmp_path, env: str) -> None:
    """``env.num_envs=4`` (the array backend): the same seed logs the same records, another seed
    others; the batches keep the quota with whole episodes, and differ from one env's."""
    args = ("iterations=3", "algo.batch_steps=600", f"env={env}")
    a = run_records(tmp_path, "a", "seed=3", "env.num_envs=4", *args)
    b = run_records(tmp_path, "b", "seed=3", "env.num_envs=4", *args)
    c = run_records(tmp_path, "c", "seed=4", "env.num_envs=4", *args)
    one = run_records(tmp_path, "one", "seed=3", *args)
    pd.testing.assert_frame_equal(
        a.iterations.drop(columns=list(TIMING)), b.iterations.drop(columns=list(TIMING))
    )
    pd.testing.assert_frame_equal(a.episodes, b.episodes)
    for other in (c, one):  # Acrobot's first returns are all -500: compare the gradients
        assert not a.iterations["grad_norm"].equals(other.iterations["grad_norm"])
    for _, it in a.iterations.iterrows():
        lengths = a.episodes.loc[a.episodes["iteration"] == it["iteration"], "length"]
        assert it["batch_steps"] == lengths.sum() >= 600 > lengths.sum() - lengths.iloc[-1]


def test_sub_env_seeds_keep_the_first_one() -> None:
    """Sub-env 0 keeps the seed a one-env run has; the others are distinct."""
    first = env_seeds(np.random.SeedSequence(5).spawn(3)[0], 1)
    many = env_seeds(np.random.SeedSequence(5).spawn(3)[0], 8)
    assert many[0] == first[0] and len(set(many)) == 8


def test_gaussian_policy_run_is_deterministic(tmp_path) -> None:
    args = ("iterations=2", "algo.batch_steps=300", "env=swimmer", "env.max_episode_steps=100")
    a = run_records(tmp_path, "a", "seed=1", *args)
    b = run_records(tmp_path, "b", "seed=1", *args)
    pd.testing.assert_frame_equal(
        a.iterations.drop(columns=list(TIMING)), b.iterations.drop(columns=list(TIMING))
    )


def test_log_holds_the_interface_fields_metadata_and_config(tmp_path) -> None:
    data = run_records(tmp_path, "r", "iterations=3", "algo.batch_steps=300", "seed=3")
    it, ep = data.iterations, data.episodes
    assert set(it.columns) >= ITERATION_FIELDS
    assert {"env_steps", "return", "length", "iteration"} <= set(ep.columns)
    assert list(it["iteration"]) == [0, 1, 2]
    assert (it["batch_steps"] >= 300).all()
    assert it["env_steps"].iloc[-1] == ep["length"].sum() == ep["env_steps"].iloc[-1]
    assert it["episodes"].iloc[-1] == len(ep)
    first = ep[ep["iteration"] == 0]["return"]
    assert it["return_mean"].iloc[0] == pytest.approx(first.mean())
    assert it["return_std"].iloc[0] == pytest.approx(first.std(ddof=0))
    assert (it.loc[it["accepted"], "kl"] <= 0.01).all()
    meta = data.metadata["run"]
    assert (meta["algo"], meta["env"], meta["seed"]) == ("vanilla", "CartPole-v0", "3")
    assert meta["version.torch"].startswith("2.") and meta["git_commit"]
    assert data.config["algo"]["batch_steps"] == 300 and data.config["seed"] == 3
    assert not data.salvaged


def test_existing_log_is_never_overwritten(tmp_path) -> None:
    cfg = make_cfg("iterations=1", "algo.batch_steps=100")
    run(cfg, tmp_path, progress=False)
    before = (tmp_path / METRICS_FILE).read_bytes()
    with pytest.raises(UserError, match="already exists"):
        run(cfg, tmp_path, progress=False)
    assert (tmp_path / METRICS_FILE).read_bytes() == before


def test_bad_values_fail_before_anything_is_written(tmp_path) -> None:
    for override in ("algo.delta=-1", "env.id=Nope-v9", "algo.gamma=2"):
        with pytest.raises(UserError):
            run(make_cfg(override), tmp_path / "x", progress=False)
    assert not (tmp_path / "x" / METRICS_FILE).exists()


@pytest.mark.slow
def test_vanilla_trpo_learns_cartpole_v0(tmp_path) -> None:
    """Batch 5000, delta 0.01 reaches a mean batch return >= 190 within 30 iterations.

    Measured: seeds 0-2 reach 190 at iterations 19-23 (of 30) and all end at 200.
    """
    first_hit = []
    for seed in range(3):
        it = run_records(tmp_path, f"s{seed}", f"seed={seed}", "iterations=30").iterations
        hits = np.flatnonzero(it["return_mean"].to_numpy() >= 190)
        assert hits.size, f"seed {seed} never reached 190: best {it['return_mean'].max():.1f}"
        first_hit.append(int(hits[0]))
    assert max(first_hit) < 30


GROUPED = [
    ("algo=vanilla", "env=cartpole", "algo.batch_steps=300"),
    ("algo=wgppi", "env=cartpole_v1", "algo.memory=3"),
    ("algo=knn", "env=acrobot", "algo.batch_steps=400"),
    ("algo=hier", "env=cartpole", "algo.outer_steps=2"),
    ("algo=hier_wgppi", "env=cartpole", "algo.record_steps=150"),
    ("algo=vanilla", "env=swimmer", "env.max_episode_steps=50", "algo.batch_steps=120"),
    ("algo=vanilla", "env=cartpole", "env.num_envs=3", "algo.batch_steps=400"),
    ("algo=knn", "env=puddle", "algo.batch_steps=300"),
    ("algo=hier", "env=puddle", "algo.outer_steps=2"),
]


@pytest.mark.parametrize("overrides", GROUPED, ids=lambda o: " ".join(o))
def test_seeds_trained_together_log_what_they_log_alone(tmp_path, overrides) -> None:
    """Four seeds in one group (one vector env: the array backends for CartPole, Acrobot,
    Swimmer and the puddle world) log, seed by seed, every record they log alone (timings
    aside), bit for bit."""
    args = ("iterations=4", *overrides)
    seeds = [3, 0, 7, 1]
    cfgs = [make_cfg(f"seed={s}", *args) for s in seeds]
    results = run_group(cfgs, [tmp_path / f"g{s}" for s in seeds])
    assert all(not isinstance(r, BaseException) for r in results), results
    for s in seeds:
        alone = run_records(tmp_path, f"a{s}", f"seed={s}", *args)
        grouped = read_run(tmp_path / f"g{s}" / METRICS_FILE)
        for topic, table in alone.tables.items():
            drop = [c for c in TIMING if c in table]
            pd.testing.assert_frame_equal(
                grouped.tables[topic].drop(columns=drop), table.drop(columns=drop), obj=topic
            )
        assert grouped.config["seed"] == s


MIXED = [
    (0, "algo=vanilla", "algo.batch_steps=300"),
    (1, "algo=knn", "algo.batch_steps=200"),
    (2, "algo=wgppi", "algo.memory=3", "algo.batch_steps=300"),
    (3, "algo=vanilla", "algo.batch_steps=300"),
    (0, "algo=hier", "algo.outer_steps=2"),
    (1, "algo=hier", "algo.outer_steps=2"),
    (0, "algo=hier_wgppi", "algo.record_steps=150"),
    (5, "algo=hier_wgppi_control", "algo.record_steps=150"),
    (0, "algo=vanilla", "algo.batch_steps=300", "env=acrobot"),
    (1, "algo=knn", "algo.batch_steps=300", "env=acrobot"),
    (2, "algo=vanilla", "algo.batch_steps=300", "iterations=2"),
]


def test_runs_of_several_algorithms_trained_together_log_what_they_log_alone(tmp_path) -> None:
    """One group of flat, Alg. 3 and Alg. 4 runs on CartPole (one vector env, the stacked
    actors of each kind, updates of one kind together), with Acrobot runs and a run of other
    length that train in turn: each logs, bit for bit, what it logs alone (timings aside)."""
    cfgs = [make_cfg(f"seed={seed}", "iterations=3", *rest) for seed, *rest in MIXED]
    results = run_group(cfgs, [tmp_path / f"g{k}" for k in range(len(MIXED))])
    assert [r.iterations for r in results] == [3] * 10 + [2]
    for k, (seed, *rest) in enumerate(MIXED):
        alone = run_records(tmp_path, f"a{k}", f"seed={seed}", "iterations=3", *rest)
        grouped = read_run(tmp_path / f"g{k}" / METRICS_FILE)
        for topic, table in alone.tables.items():
            drop = [c for c in TIMING if c in table]
            pd.testing.assert_frame_equal(
                grouped.tables[topic].drop(columns=drop), table.drop(columns=drop), obj=topic
            )


def test_a_run_that_cannot_start_leaves_the_group_going(tmp_path) -> None:
    """A seed whose directory already holds a log gets its error, the others train."""
    args = ("iterations=2", "algo.batch_steps=200")
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / METRICS_FILE).write_bytes(b"someone's log")
    cfgs = [make_cfg(f"seed={s}", *args) for s in (0, 1, 2)]
    results = run_group(cfgs, [tmp_path / d for d in "abc"])
    assert isinstance(results[1], UserError) and "already exists" in str(results[1])
    assert [r.iterations for r in (results[0], results[2])] == [2, 2]
    assert (tmp_path / "b" / METRICS_FILE).read_bytes() == b"someone's log"
    for configs, dirs in (([cfgs[0]], []), ([], [])):
        with pytest.raises(ValueError) as mismatch:
            run_group(configs, dirs)
        assert str(mismatch.value) == f"{len(configs)} configs for {len(dirs)} output directories"
    none = run_group([cfgs[1], cfgs[1]], [tmp_path / "b", tmp_path / "b"])  # none can start
    assert all(isinstance(r, UserError) for r in none)


def test_a_run_that_cannot_start_leaves_the_others_records_as_alone_with_sub_envs(
    tmp_path,
) -> None:
    """With ``env.num_envs=3`` a group whose middle seed cannot start (its directory holds a
    log) rebuilds its vector env for the runs that started: every sub-env of theirs keeps the
    seed it has alone, so each logs what it logs alone (timings aside)."""
    args = ("iterations=2", "algo.batch_steps=300", "env.num_envs=3")
    (tmp_path / "g1").mkdir()
    (tmp_path / "g1" / METRICS_FILE).write_bytes(b"someone's log")
    cfgs = [make_cfg(f"seed={s}", *args) for s in (0, 1, 2)]
    results = run_group(cfgs, [tmp_path / f"g{s}" for s in (0, 1, 2)])
    assert isinstance(results[1], UserError) and "already exists" in str(results[1])
    for s in (0, 2):
        assert not isinstance(results[s], BaseException), results[s]
        alone = run_records(tmp_path, f"a{s}", f"seed={s}", *args)
        grouped = read_run(tmp_path / f"g{s}" / METRICS_FILE)
        assert grouped.tables.keys() == alone.tables.keys()
        for topic, table in alone.tables.items():
            drop = [c for c in TIMING if c in table]
            pd.testing.assert_frame_equal(
                grouped.tables[topic].drop(columns=drop), table.drop(columns=drop), obj=topic
            )


def test_sub_env_seeds_are_the_same_however_often_they_are_asked_for() -> None:
    """:func:`env_seeds` spawns nothing from the sequence: asking again (a group rebuilding its
    vector env) gives the seeds of the first call, and those are the children a fresh
    sequence's ``spawn`` gives (the seeds runs always had)."""
    ss = np.random.SeedSequence(3).spawn(3)[0]
    fresh = np.random.SeedSequence(3).spawn(3)[0]
    spawned = [int(child.generate_state(1)[0]) for child in fresh.spawn(4)]
    first = env_seeds(ss, 5)
    assert first == [int(fresh.generate_state(1)[0]), *spawned]
    assert env_seeds(ss, 5) == first and env_seeds(ss, 2) == first[:2]
    assert ss.n_children_spawned == 0


def test_output_directory_errors_name_the_directory(tmp_path) -> None:
    """A nested new directory is made; an existing log, a path through a file and a read-only
    directory each give one error naming the path, and nothing is written."""
    cfg = make_cfg("iterations=1", "algo.batch_steps=50")
    nested = tmp_path / "a" / "b" / "c"
    run(cfg, nested, progress=False)
    assert (nested / METRICS_FILE).exists()
    with pytest.raises(UserError) as exists:
        run(cfg, nested, progress=False)
    assert str(exists.value) == (
        f"{str(nested / METRICS_FILE)!r} already exists: pick a new hydra.run.dir (the API's "
        "out_dir), nothing was overwritten"
    )
    (tmp_path / "file").write_text("x")
    with pytest.raises(UserError) as through_file:
        run(cfg, tmp_path / "file" / "run", progress=False)
    assert str(through_file.value).startswith(
        f"output directory {str(tmp_path / 'file' / 'run')!r} cannot be created: "
    )
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        if not os.access(locked, os.W_OK):  # root can write anyway
            with pytest.raises(UserError) as read_only:
                run(cfg, locked, progress=False)
            assert str(read_only.value) == f"output directory {str(locked)!r} is not writable"
    finally:
        locked.chmod(0o700)


def test_wasserstein_needs_continuous_actions(tmp_path) -> None:
    cfg = make_cfg("algo=wgppi", "algo.distance=wasserstein2", "iterations=1")
    with pytest.raises(UserError) as discrete:
        run(cfg, tmp_path / "w", progress=False)
    assert str(discrete.value) == (
        "algo.distance='wasserstein2' needs continuous actions; CartPole-v0 has Discrete(2)"
    )
    assert not (tmp_path / "w" / METRICS_FILE).exists()
    gaussian = ("algo=wgppi", "algo.distance=wasserstein2", "env=swimmer", "iterations=1")
    run(make_cfg(*gaussian, "env.max_episode_steps=20", "algo.batch_steps=20"), tmp_path / "s")


def test_a_run_is_seeded_as_documented(tmp_path) -> None:
    """The first batch of a zero-init vanilla run is what gymnasium's CartPole, seeded with the
    first word of the run's env stream (``SeedSequence(seed).spawn(3)[0]``) and reset once,
    plays with the softmax actor on the action stream (``spawn(3)[1]``)."""
    records = run_records(tmp_path, "r", "seed=11", "iterations=1", "algo.batch_steps=300")
    env_ss, act_ss, _ = np.random.SeedSequence(11).spawn(3)
    env = gym.make("CartPole-v0")
    env.reset(seed=env_seeds(env_ss, 1)[0])
    policy = LinearSoftmax(4, 2)
    theta = policy.init_params(torch.Generator())
    batch = sample_episodes(env, policy.actor(theta, np.random.default_rng(act_ss)), 300)
    assert list(records.episodes["length"]) == list(batch.lengths)


def test_progress_lines_for_a_single_run_only(tmp_path, caplog) -> None:
    """``run`` prints progress (first and last iteration at least); ``run_group`` does not by
    default (sweeps)."""
    args = ("iterations=2", "algo.batch_steps=50")
    with caplog.at_level(logging.INFO, logger="hrl_trpo"):
        run(make_cfg(*args), tmp_path / "one")
    assert [r.getMessage()[:9] for r in caplog.records] == ["iter 1/2 ", "iter 2/2 "]
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="hrl_trpo"):
        run_group([make_cfg(*args, "seed=1")], [tmp_path / "group"])
    assert caplog.records == []


def test_logged_config_is_resolved(tmp_path) -> None:
    """The run log holds the resolved config: Alg. 3's ``delta_sub: ${delta}`` as a number."""
    records = run_records(tmp_path, "h", "algo=hier", "iterations=1", "algo.delta=0.003")
    assert records.config["algo"]["delta_sub"] == 0.003


# -- numerical faults: an env that sometimes gives NaN or huge values -----------------------------

FAULT_ALGOS = ["vanilla", "knn", "linear", "mlp", "wgppi", "centred", "hier", "hier_wgppi"]


def faulty(algo: str, p: float, *more: str, where: str = "reward", value: str = "nan"):
    """Overrides for ``algo`` on FaultyCartPole-v1 at a small scale."""
    batch = () if algo == "hier_wgppi" else ("algo.batch_steps=150",)
    return (
        f"algo={algo}",
        "env.id=FaultyCartPole-v1",
        "env.max_episode_steps=60",
        f"+env.kwargs={{p: {p}, where: {where}, value: {value}}}",
        "iterations=3",
        *batch,
        *more,
    )


@pytest.mark.parametrize("algo", FAULT_ALGOS)
def test_a_faulty_episode_fails_the_run_in_one_line_and_keeps_its_records(tmp_path, algo) -> None:
    expect = r"^iteration \d: bad value in an episode: reward nan at step 2 "
    with pytest.raises(RunFault, match=expect):
        run(make_cfg(*faulty(algo, 0.2)), tmp_path / "r", progress=False)
    data = read_run(tmp_path / "r" / METRICS_FILE)
    (fault,) = data.tables["/fault"].to_dict("records")
    assert fault["action"] == "failed" and fault["detail"] == "reward nan at step 2"
    assert len(data.iterations) == fault["iteration"]  # every iteration before it, none after


@pytest.mark.parametrize("algo", FAULT_ALGOS)
def test_drop_replays_faulty_episodes_and_counts_them(tmp_path, algo) -> None:
    data = run_records(tmp_path, "r", *faulty(algo, 0.3, "env.on_fault=drop"))
    faults = data.tables["/fault"]
    assert len(faults) > 0 and (faults["action"] == "dropped").all()
    assert data.iterations["dropped_episodes"].sum() == len(faults)
    assert np.isfinite(data.tables["/episode"]["return"]).all()
    numbers = data.iterations.select_dtypes("number").drop(columns=["wgppi_min_distance",
        "wgppi_mean_distance", "baseline_explained_variance"], errors="ignore")  # fmt: skip
    assert np.isfinite(numbers.to_numpy()).all()
    if algo == "hier":  # M = 5 good episodes (Alg. 3 counts episodes)
        assert (data.iterations["batch_episodes"] == 5).all()
    else:  # the quota, with good episodes only
        assert (data.iterations["batch_steps"] >= 100).all()


@pytest.mark.parametrize("where,value", [("observation", "inf"), ("reward", "1e300")])
def test_infinite_observations_and_huge_rewards_are_faults_too(tmp_path, where, value) -> None:
    step = 3 if where == "observation" else 2  # the state after step 3 / step 3's reward
    expect = re.escape(f"an episode: {where} {float(value)!r} at step {step}")
    with pytest.raises(RunFault, match=expect):
        run(make_cfg(*faulty("knn", 0.5, where=where, value=value)), tmp_path / "r", False)
    data = run_records(tmp_path, "d", *faulty("knn", 0.5, "env.on_fault=drop", where=where,
                                              value=value))  # fmt: skip
    assert data.iterations["dropped_episodes"].sum() > 0


def test_an_env_that_gives_no_usable_episode_fails_under_drop_too(tmp_path) -> None:
    with pytest.raises(RunFault, match="101 episodes dropped in one iteration"):
        run(make_cfg(*faulty("vanilla", 1.0, "env.on_fault=drop")), tmp_path / "r", False)


def test_a_failing_seed_stops_alone_in_its_group(tmp_path) -> None:
    """Seeds that fail alone fail in the group at the same point; the others log what they log
    alone."""
    args = faulty("wgppi", 0.03, "iterations=4")
    cfgs = [make_cfg(*args, f"seed={s}") for s in range(5)]
    grouped = run_group(cfgs, [tmp_path / f"g{s}" for s in range(5)])
    failures = 0
    for s, result in enumerate(grouped):
        try:
            run(cfgs[s], tmp_path / f"a{s}", progress=False)
        except RunFault as alone:
            assert isinstance(result, RunFault) and str(result) == str(alone)
            failures += 1
        else:
            assert not isinstance(result, BaseException)
        g, a = (read_run(tmp_path / f"{k}{s}" / METRICS_FILE) for k in "ga")
        for topic in ("/episode", "/fault"):
            if topic in a.tables:
                pd.testing.assert_frame_equal(g.tables[topic], a.tables[topic])
        pd.testing.assert_frame_equal(*(x.iterations.drop(columns=list(TIMING)) for x in (g, a)))
    assert 0 < failures < 5


def test_the_cli_names_the_fault_in_one_line_with_exit_status_1(tmp_path) -> None:
    args = [f"hydra.run.dir={tmp_path / 'r'}", *faulty("vanilla", 1.0)]
    done = subprocess.run([sys.executable, "-m", "hrl_trpo", *args], capture_output=True,
                          text=True, timeout=120)  # fmt: skip
    assert done.returncode == 1
    assert done.stderr.strip().splitlines() == [
        "hrl_trpo: error: the run failed at iteration 0: bad value in an episode: reward nan at "
        "step 2 (env.on_fault=drop drops such episodes and plays others in their place) (its "
        "records so far are kept)"
    ]


def test_an_interrupted_run_leaves_its_log_as_a_killed_one(tmp_path, monkeypatch) -> None:
    """Ctrl-C (or SIGTERM, which the CLI turns into one) mid-run: the finished iterations are
    on disk, without the footer a finished run gets, so the log reads as salvaged, not clean."""
    from hrl_trpo.learners.flat import TRPOLearner

    real = TRPOLearner.update_together
    calls = []

    def update_then_stop(learners, batches, progress):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(learners, batches, progress)

    monkeypatch.setattr(TRPOLearner, "update_together", staticmethod(update_then_stop))
    with pytest.raises(KeyboardInterrupt):
        run(make_cfg("iterations=5", "algo.batch_steps=200"), tmp_path / "r", progress=False)
    with pytest.warns(UserWarning, match="salvaged 2 iterations"):
        data = read_run(tmp_path / "r" / METRICS_FILE)
    assert data.salvaged and data.problem.startswith("no footer")


@pytest.mark.parametrize(
    ("overrides", "needle"),
    [
        (["env.id=FrozenLake-v1"], "env.id='FrozenLake-v1' cannot be learned here: only flat Box"),
        (["env.id=Blackjack-v1", "env.max_episode_steps=20"], "env.id='Blackjack-v1' cannot be"),
        (["env.id=nosuchmod:X-v0"], "env.id='nosuchmod:X-v0' cannot be made: No module named"),
        (["env.id=FaultyCartPole-v1", "+env.kwargs.p=abc"], "p='abc': expected a probability"),
        (["env.id=FaultyCartPole-v1", "+env.kwargs.at=0"], "at=0: expected a step number"),
        (["env.id=FaultyCartPole-v1", "+env.kwargs.value=x"], "value='x': expected a number"),
        (["algo=knn", "algo.leave_one_out=7"], "algo.leave_one_out=7 is invalid"),
    ],
)
def test_preflight_refuses_what_no_run_can_use_in_one_line(overrides, needle) -> None:
    """Envs no policy takes, modules that cannot be imported, kwargs the env cannot use, a bool
    key given a number: one line naming the value, before anything is written."""
    from hrl_trpo.app.run import preflight

    with pytest.raises(UserError, match=re.escape(needle)) as refused:
        preflight(make_cfg(*overrides), overrides=overrides)
    assert "\n" not in str(refused.value)


def test_an_env_that_fails_on_its_first_step_is_refused_before_the_run(tmp_path) -> None:
    """``render_mode=human`` without pygame renders at the first reset and fails there: refused
    with the env's own reason, and the run writes nothing."""
    from hrl_trpo.app.run import preflight

    if importlib.util.find_spec("pygame") is not None:
        pytest.skip("pygame is installed: render_mode=human would open a window")
    cfg = make_cfg("+env.kwargs.render_mode=human")
    with pytest.raises(UserError, match=r"fails on its first step: DependencyNotInstalled"):
        preflight(cfg)
    with pytest.raises(UserError):
        run(cfg, tmp_path / "x", progress=False)
    assert not (tmp_path / "x").exists()


def test_sub_envs_beyond_the_memory_are_refused_before_any_is_built() -> None:
    """The estimate is at least the env and a whole episode's tape per sub-env; a count past
    the available memory is refused naming it, one within it passes."""
    from hrl_trpo.app.room import SUBENV_BYTES
    from hrl_trpo.app.run import check_resources, memory_needed
    from hrl_trpo.learners.base import env_policy

    cfg = make_cfg("env.num_envs=3000000")
    env = gym.make("CartPole-v0")
    policy = env_policy(cfg, env)
    envs, policies = memory_needed(cfg, env, policy)
    assert envs >= 3_000_000 * (SUBENV_BYTES + 200 * 6 * 8) and policies < 2**20
    with pytest.raises(UserError, match=r"env.num_envs=3000000 is invalid: .* GiB available"):
        check_resources(cfg, env, policy, available=envs - 1)
    check_resources(cfg, env, policy, available=envs)
    check_resources(make_cfg("env.num_envs=1000"), env, policy, available=2**30)
    env.close()


@pytest.mark.parametrize(
    ("overrides", "needle"),
    [
        (["algo.batch_steps=99999999999999999999"], "algo.batch_steps=99999999999999999999"),
        (["algo=wgppi", "algo.memory=9223372036854775807"],
         "algo.batch_steps=100 with algo.memory=9223372036854775807"),
    ],
)  # fmt: skip
def test_batches_beyond_the_memory_are_refused_before_any_is_sampled(overrides, needle) -> None:
    """Past int64 or past the machine, a batch size (and WGPPI's memory of batches) is refused
    naming the keys that size it, where sampling would raise or never end."""
    from hrl_trpo.app.run import preflight

    with pytest.raises(UserError, match=rf"{re.escape(needle)} is invalid: its batches may need"):
        preflight(make_cfg(*overrides))


def test_the_thesis_batches_fit_in_a_gibibyte() -> None:
    """The room check refuses no preset's batches: Fig. 3.2's WGPPI (memory 50, batches of
    5000) and Fig. 2.3's Swimmer batch each need well under a GiB."""
    from hrl_trpo.app.room import batch_memory, check_batch_room

    for overrides, env_id in [
        (["algo=wgppi", "algo.batch_steps=5000", "algo.memory=50"], "CartPole-v0"),
        (["algo=vanilla", "algo.batch_steps=10000"], "Swimmer-v5"),
    ]:
        cfg, env = make_cfg(*overrides), gym.make(env_id)
        keys, needed = batch_memory(cfg.algo, env)
        assert keys[0] == "batch_steps" and 0 < needed < 2**30 // 8, (overrides, needed)
        check_batch_room(cfg.algo, env, available=2**30)
        env.close()


@pytest.mark.parametrize(
    ("overrides", "needle"),
    [
        (["env=swimmer", "policy.hidden_units=1000000000"], "policy.hidden_units=1000000000"),
        (["algo=hier", "algo.options=100000000"], "algo.options=100000000"),
    ],
)
def test_a_policy_beyond_the_memory_is_refused_before_it_is_built(overrides, needle) -> None:
    """Parameters of every policy (K sub-policies and the gating network) times the vectors a
    step holds: past the available memory, refused naming the keys that size them."""
    from hrl_trpo.app.run import preflight

    with pytest.raises(UserError, match=rf"the policy is too large: .*{re.escape(needle)}"):
        preflight(make_cfg(*overrides))


def test_more_torch_threads_than_cores_are_refused() -> None:
    """``torch_threads=1000000`` crashes torch: a count past this process's cores is refused."""
    from hrl_trpo.app.run import preflight

    cores = len(os.sched_getaffinity(0))
    with pytest.raises(UserError, match=rf"torch_threads={cores + 1} is invalid: .* {cores} cores"):
        preflight(make_cfg(f"torch_threads={cores + 1}"))
    preflight(make_cfg(f"torch_threads={cores}"))


@pytest.mark.parametrize(
    ("override", "status", "key"),
    [
        ("algo.delta=1e308", "line_search_failed", "algo.delta=1e+308"),
        ("policy.init_scale=1e300", "zero_gradient", "policy.init_scale=1e+300"),
    ],
)
def test_a_run_whose_first_steps_all_fail_says_so_and_names_the_key(
    tmp_path, caplog, override: str, status: str, key: str
) -> None:
    """Every step of the first iterations rejected: one warning naming the reason and the key;
    a run that takes its steps says nothing."""
    with caplog.at_level(logging.WARNING, logger="hrl_trpo"):
        run(make_cfg("iterations=4", "algo.batch_steps=60", override), tmp_path / "bad",
            progress=False)  # fmt: skip
        warned = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
        assert len(warned) == 1 and "\n" not in warned[0]
        assert f"its first 3 iterations was rejected (step_status {status})" in warned[0]
        assert key in warned[0] and key in warned[0] and str(tmp_path / "bad") in warned[0]
        caplog.clear()
        run(make_cfg("iterations=4", "algo.batch_steps=60"), tmp_path / "good", progress=False)
        assert not [r for r in caplog.records if r.levelno == logging.WARNING]


def test_a_group_refuses_a_run_whose_command_line_gave_a_bool_key_a_number(tmp_path) -> None:
    """A run handed to :func:`run_group` with its command line (a sweep's job): a bool key
    typed as a number is that run's error; the other run trains."""
    bad, good = ["algo=knn", "algo.leave_one_out=7"], ["algo=knn", "algo.leave_one_out=true"]
    cfgs = [make_cfg("iterations=1", "algo.batch_steps=60", *o) for o in (bad, good)]
    results = run_group(cfgs, [tmp_path / "a", tmp_path / "b"], overrides=[bad, good])
    assert isinstance(results[0], UserError) and "leave_one_out=7" in str(results[0])
    assert not (tmp_path / "a").exists() and (tmp_path / "b" / METRICS_FILE).exists()


ROLLOUT = ("algo=ppo_rollout", "env=cartpole_v1", "env.num_envs=4", "algo.n_steps=32",
           "iterations=4")  # fmt: skip


def test_a_rollout_run_logs_what_its_learner_trains_and_ends_as_a_run_does(tmp_path) -> None:
    """``algo=ppo_rollout`` from the command line: the same episodes and records, bit for bit,
    as :func:`hrl_trpo.learners.rollout.run_seed` (the anchor's) on the same seed, then the
    ``done.json`` and objective every finished run gets; ``resume=true`` does not re-run it."""
    from hrl_trpo.learners.rollout import run_seed
    from hrl_trpo.logs.done import read_done

    cfg = make_cfg(*ROLLOUT, "seed=3")
    summary = run(cfg, tmp_path / "r", progress=False)
    data = read_run(tmp_path / "r" / METRICS_FILE)
    alone = run_seed(cfg.algo, cfg.env, 4, 3, 4)
    assert not data.salvaged and data.metadata["run"]["algo"] == "ppo_rollout"
    assert data.episodes["return"].tolist() == alone.episodes.returns
    assert data.episodes["env_steps"].tolist() == alone.episodes.env_steps
    expected = pd.DataFrame(alone.iterations).drop(columns=list(TIMING))
    pd.testing.assert_frame_equal(data.iterations.drop(columns=list(TIMING)), expected,
                                  check_exact=True, check_dtype=False)  # fmt: skip
    done = read_done(tmp_path / "r")
    assert done.ended == "finished" and done.iterations == 4
    assert summary.env_steps == 4 * 4 * 32 == done.summary["env_steps"]
    assert summary.final_return_mean == alone.iterations[-1]["return_mean"]
    assert (tmp_path / "r" / "objective.json").exists()
    before = (tmp_path / "r" / METRICS_FILE).read_bytes()
    again = run(make_cfg(*ROLLOUT, "seed=3", "resume=true"), tmp_path / "r", progress=False)
    assert (tmp_path / "r" / METRICS_FILE).read_bytes() == before
    assert again.final_return_mean == summary.final_return_mean


def test_a_rollout_run_refuses_continuous_actions_and_a_used_directory_writing_nothing(
    tmp_path,
) -> None:
    with pytest.raises(UserError, match=r"^algo=ppo_rollout takes discrete actions; this env's"):
        run(make_cfg("algo=ppo_rollout", "env=swimmer", "iterations=1"), tmp_path / "s")
    assert not (tmp_path / "s").exists()
    (tmp_path / "u").mkdir()
    (tmp_path / "u" / METRICS_FILE).write_bytes(b"kept")
    with pytest.raises(UserError, match=r"already exists: pick a new hydra\.run\.dir"):
        run(make_cfg(*ROLLOUT), tmp_path / "u", progress=False)
    assert (tmp_path / "u" / METRICS_FILE).read_bytes() == b"kept"
    assert sorted(p.name for p in (tmp_path / "u").iterdir()) == [METRICS_FILE]


def test_an_interrupted_rollout_run_is_left_killed_and_resume_starts_it_over(
    tmp_path, monkeypatch
) -> None:
    """It keeps no checkpoint: Ctrl-C leaves its finished iterations as a killed run's log, and
    ``resume=true`` sets that log aside and runs it from the start, to the records of a run
    never stopped."""
    from hrl_trpo.learners.rollout import RolloutPPO

    real, calls = RolloutPPO.update, []

    def update_then_stop(self, rollout):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(self, rollout)

    monkeypatch.setattr(RolloutPPO, "update", update_then_stop)
    with pytest.raises(KeyboardInterrupt):
        run(make_cfg(*ROLLOUT), tmp_path / "r", progress=False)
    with pytest.warns(UserWarning, match="salvaged 2 iterations"):
        assert read_run(tmp_path / "r" / METRICS_FILE).salvaged
    monkeypatch.setattr(RolloutPPO, "update", real)
    run(make_cfg(*ROLLOUT, "resume=true"), tmp_path / "r", progress=False)
    run(make_cfg(*ROLLOUT), tmp_path / "fresh", progress=False)
    assert_same_records(tmp_path / "r", tmp_path / "fresh")
    assert any(p.name.startswith(f"{METRICS_FILE}.replaced") for p in (tmp_path / "r").iterdir())


def test_a_rollout_run_fails_in_one_line_on_a_bad_value_and_keeps_its_records(tmp_path) -> None:
    """A NaN reward would make every later loss and weight NaN: the run fails at that step,
    naming it, its iterations before it kept and its ``done.json`` saying so; ``env.on_fault=
    drop``, which cannot apply to episodes that run across iterations, is refused."""
    from hrl_trpo.logs.done import read_done

    faulty = ("algo=ppo_rollout", "env.id=FaultyCartPole-v1", "+env.kwargs.at=25",
              "+env.kwargs.p=1.0", "algo.n_steps=8", "iterations=20")  # fmt: skip
    with pytest.raises(RunFault, match=r"^env step 25: bad value in sub-env 0: reward nan"):
        run(make_cfg(*faulty), tmp_path / "f", progress=False)
    done = read_done(tmp_path / "f")
    assert done.ended == "failed" and done.iterations == 3 and "reward nan" in done.detail
    data = read_run(tmp_path / "f" / METRICS_FILE)
    assert data.iterations["env_steps"].tolist() == [8, 16, 24]
    with pytest.raises(UserError, match=r"env\.on_fault='drop' is invalid: must be fail"):
        run(make_cfg(*ROLLOUT, "env.on_fault=drop"), tmp_path / "d")
    assert not (tmp_path / "d").exists()
