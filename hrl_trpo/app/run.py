"""``run(cfg, out_dir)``: one seeded run of one algorithm, logged to ``out_dir/metrics.mcap``;
``run_group``: several seeds of it trained together in one process."""

from __future__ import annotations

import functools
import json
import logging
import math
import os
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
from omegaconf import DictConfig, OmegaConf

from hrl_trpo.app.room import (
    available_memory,
    check_batch_room,
    check_distance,
    check_env_room,
    env_memory,
    have_text,
)
from hrl_trpo.config import (
    CONF_DIR,
    EPISODEWISE,
    ROLLOUT_SCHEMAS,
    ConfigError,
    check_overrides,
    validate,
)
from hrl_trpo.core.policies import Policy
from hrl_trpo.envs.make import check_first_step, make_env
from hrl_trpo.envs.vector import VectorEnv, make_vector_env
from hrl_trpo.lazy import SeededGenerator, set_threads
from hrl_trpo.learners import LEARNERS
from hrl_trpo.learners.base import Learner, env_policy
from hrl_trpo.learners.loop import train_group
from hrl_trpo.logs import DONE_FILE, ERROR_FILE, METRICS_FILE
from hrl_trpo.logs.checkpoint import (
    CHECKPOINT_FILE,
    PICKLE_FILE,
    Checkpoint,
    CheckpointError,
    RunState,
    check_resume,
    load,
    pickle_refusal,
    save,
)
from hrl_trpo.logs.done import write_done
from hrl_trpo.logs.files import set_aside, write_atomic
from hrl_trpo.logs.mcaplog import McapLogError, RunLog, read_run
from hrl_trpo.logs.provenance import git_commit, package_versions
from hrl_trpo.logs.recorder import GroupProgress, Recorder, RunSummary
from hrl_trpo.shared import RESUME, Episodes, RunFault, UserError

if TYPE_CHECKING:
    from hrl_trpo.learners.rollout import RolloutRun

from hrl_trpo.sweeps.objective import OBJECTIVE_FILE, OBJECTIVES, ReportSettings, run_objective

log = logging.getLogger("hrl_trpo")


def _prepare_out_dir(out_dir: Path) -> Path:
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(
            f"output directory {str(out_dir)!r} cannot be created: {e.strerror}"
        ) from None
    path = out_dir / METRICS_FILE
    if path.exists():
        raise UserError(
            f"{str(path)!r} already exists: pick a new hydra.run.dir (the API's out_dir), "
            "nothing was overwritten"
        )
    if not os.access(out_dir, os.W_OK):
        raise UserError(f"output directory {str(out_dir)!r} is not writable")
    return path


def run(
    cfg: DictConfig,
    out_dir: str | Path,
    progress: bool = True,
    overrides: Sequence[str] | None = None,
    checked: Checked | None = None,
) -> RunSummary:
    """Check ``cfg``, seed everything from ``cfg.seed``, train, and log every iteration.

    Seeds: one ``SeedSequence(seed)`` spawns the env's, the action sampler's and torch's streams,
    so a seed reproduces a run bit for bit and paired seeds pair across algorithms. ``progress``
    prints a line every ``cfg.progress_interval_s`` seconds (sweeps turn it off). ``overrides``
    (the command line's) are attached to the log with the resolved config, so the log alone
    says what produced it. ``checked``: what :func:`preflight` found, where the caller ran it
    (then ``cfg`` is not checked again).
    """
    (result,) = run_group([cfg], [out_dir], progress, [overrides], [checked])
    if isinstance(result, BaseException):
        raise result
    return result


def run_group(
    cfgs: Sequence[DictConfig],
    out_dirs: Sequence[str | Path],
    progress: bool = False,
    overrides: Sequence[Sequence[str] | None] | None = None,
    checked: Sequence[Checked | None] | None = None,
    label: str | None = None,
) -> list[RunSummary | BaseException]:
    """Runs trained in one process, each logging to its own ``out_dir/metrics.mcap`` exactly
    what it logs alone (:func:`run`). Runs whose configs differ only in ``seed`` and ``algo``
    train together: their sub-envs step as one vector env. Others train in turn, in the order
    they come. A run that cannot start (an invalid value, a directory that holds a log) or fails
    (:class:`hrl_trpo.shared.RunFault`) gets its error and the others go on. ``overrides``:
    each run's command line, attached to its log (``None``: nothing attached). ``checked``:
    each run's :func:`preflight`, where its caller made it (``None``: the checks are made here).
    ``label``: a sweep's name of the group, which then prints one progress line for all its
    runs every ``progress_interval_s`` (:class:`GroupProgress`) instead of one per run.

    With ``resume=true`` a run whose directory holds a finished run is not re-run (its summary
    is read from its log), a killed one goes on from its checkpoint, and one killed before its
    first checkpoint starts over; runs resumed at different iterations train in turn."""
    if len(cfgs) != len(out_dirs) or not cfgs:
        raise ValueError(f"{len(cfgs)} configs for {len(out_dirs)} output directories")
    results: list[RunSummary | BaseException | None] = [None] * len(cfgs)
    given = overrides or [None] * len(cfgs)
    checks = checked or [None] * len(cfgs)
    members, rollouts = [], []
    for r, cfg in enumerate(cfgs):
        member = _Member(r, cfg, Path(out_dirs[r]), given[r], checks[r] is not None)
        try:
            check = checks[r]
            if check is None:
                check = preflight(cfg, member.out_dir, given[r] or ())
            else:  # its caller's preflight may not have had the command line
                check_overrides(cfg, given[r] or ())
            results[r] = _resume_point(member, check.resume) if cfg.resume else None
        except UserError as e:
            results[r] = e
        if results[r] is None:
            (rollouts if cfg.algo.name in ROLLOUT_SCHEMAS else members).append(member)
    group = _group_progress(rollouts, label)
    for k, m in enumerate(rollouts):  # each on its own loop, in the order they come
        results[m.index] = _train_rollout(m, progress, (group, k) if group else None)
    together: dict[tuple[str, int], list[_Member]] = {}
    for m in members:
        together.setdefault((_shared(m.cfg), m.start), []).append(m)
    for key in sorted(together, key=lambda k: k[1]):  # stable: in the order the runs come
        _train_members(together[key], results, progress, label)
    return [r for r in results if r is not None]  # every run has one by now


@dataclass
class _Member:
    """One run of a group: its config, where it logs, and the checkpoint it resumes from."""

    index: int
    cfg: DictConfig
    out_dir: Path
    overrides: Sequence[str] | None
    checked: bool  # its caller ran preflight(), which checked its distance too
    checkpoint: Checkpoint | None = None

    @property
    def start(self) -> int:
        """The first iteration it plays."""
        return 0 if self.checkpoint is None else self.checkpoint.iteration + 1


def _resume_point(member: _Member, state: RunState | None) -> RunSummary | RunFault | None:
    """What ``resume=true`` does with what it found in the run's directory (``state``, from
    :func:`hrl_trpo.logs.checkpoint.check_resume`): the result of a run that ended there (never
    re-run), or ``None`` with ``member.checkpoint`` set to where it goes on from (none: from the
    start, its log set aside as ``metrics.mcap.replaced-<n>``)."""
    out_dir = member.out_dir
    if state is None:  # never started, or failed before its log
        pickled = out_dir / PICKLE_FILE
        if pickled.exists() or pickled.is_symlink():  # not ours to delete: the user decides
            raise UserError(f"resume=true: {pickle_refusal(pickled)}")
        for name in (CHECKPOINT_FILE, ERROR_FILE):
            (out_dir / name).unlink(missing_ok=True)
        return None
    if state.closed:
        log.info("%s: the run ended before; not re-run", out_dir)
        # stopped after its log closed, before it removed its checkpoint: nothing to resume
        for name in (CHECKPOINT_FILE, PICKLE_FILE):
            (out_dir / name).unlink(missing_ok=True)
        if not (out_dir / DONE_FILE).exists():  # stopped before recording its end: now
            detail = state.detail if state.kind == "failed" else ""
            write_done(out_dir, state.kind, state.iterations, state.summary or {}, detail)
        if state.kind == "failed":
            return RunFault(f"{state.detail} (it is not re-run)")
        s = state.summary or {}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            table = read_run(out_dir / METRICS_FILE).iterations
        returns, steps = (table[k].to_numpy(dtype=float) for k in ("return_mean", "env_steps"))
        return RunSummary(
            state.iterations,
            int(s.get("env_steps", 0)),
            int(s.get("episodes", 0)),
            s.get("return_mean", math.nan),
            s.get("wall_time", 0.0),
            _objective(member, returns, steps),
        )
    try:
        member.checkpoint = load(out_dir)
    except CheckpointError as e:
        raise UserError(f"resume=true: {e}") from None
    if member.checkpoint is None:
        aside = set_aside(out_dir / METRICS_FILE)
        (out_dir / ERROR_FILE).unlink(missing_ok=True)
        log.info(
            "%s: killed before its first checkpoint; starting it over (its log kept as %s)",
            out_dir,
            aside.name,
        )
    else:
        log.info("%s: resuming after iteration %d", out_dir, member.checkpoint.iteration)
    return None


@dataclass(frozen=True)
class Checked:
    """A run that passed its checks (:func:`preflight`), and what ``resume=true`` found in its
    directory (``None``: nothing, or ``resume=false``). Made once per run, by the first edge
    that checks it (the single run's callback, the seed-group launcher), and handed to
    :func:`run_group`, which then checks nothing again."""

    resume: RunState | None = None

    @property
    def finished(self) -> bool:
        """``resume=true`` found the run finished: it is not re-run."""
        return self.resume is not None and self.resume.kind == "finished"


def preflight(
    cfg: DictConfig, out_dir: Path | None = None, overrides: Sequence[str] = ()
) -> Checked:
    """Every check a run makes before it writes anything: the values (:func:`validate`, with the
    command line's ``overrides``), an env that can be made and plays a first step, spaces a
    policy takes, sub-envs, policies and threads the machine has room for
    (:func:`check_resources`), a WGPPI distance its action space has and, with ``resume=true``,
    a run in ``out_dir`` it may continue (:func:`hrl_trpo.logs.checkpoint.check_resume`; no
    ``out_dir``: not checked). Raises :class:`hrl_trpo.shared.UserError`, having written
    nothing."""
    validate(cfg, overrides)
    env = make_env(cfg.env)
    try:
        check_resources(cfg, env, env_policy(cfg, env))
        check_first_step(env, cfg.env)
        check_distance(cfg.algo, cfg.env.id, env.action_space)
        if cfg.algo.name in ROLLOUT_SCHEMAS:
            from hrl_trpo.learners import rollout  # its network is a torch module: on demand

            rollout.check_action_space(env.action_space)
    finally:
        env.close()
    resume = cfg.resume and out_dir is not None
    return Checked(check_resume(cfg, out_dir) if resume else None)


STEP_COPIES = 16
"""Parameter vectors a trust-region step holds besides its line search's candidates (the
gradient, conjugate gradient's vectors, the step, the memories of a few): an upper bound."""


def memory_needed(cfg: DictConfig, env: gym.Env, policy: Policy) -> tuple[int, int]:
    """Bytes a run may hold at once: ``(sub-envs, policies)``. Its ``env.num_envs`` sub-envs,
    each its env and a whole episode on the sampler's tape (observation, reward and action of
    every step, 8 bytes each, twice over for the tape's growth by copying); and its policies'
    parameters (``algo.options`` sub-policies and the gating network for the hierarchical
    algorithms), each step holding a candidate per backtrack and :data:`STEP_COPIES` more."""
    envs = env_memory(cfg.env, env)
    params = policy.num_params
    if "options" in cfg.algo:  # K sub-policies and the gating network's (obs_dim + 1) K
        params = (policy.num_params + policy.obs_dim + 1) * cfg.algo.options
    return envs, 8 * params * _copies(cfg)


def _copies(cfg: DictConfig) -> int:
    """Copies of the parameters a step holds at once: a candidate per backtrack of a TRPO step
    (a first-order step has none) and :data:`STEP_COPIES` more."""
    return cfg.algo.get("max_backtracks", 0) + 1 + STEP_COPIES


def check_resources(
    cfg: DictConfig, env: gym.Env, policy: Policy, available: int | None = None
) -> None:
    """Refuse a run whose sub-envs or policies would not fit in ``available`` memory (default:
    :func:`available_memory`) before any is built, naming the keys that size them; and more
    torch threads than this process has cores (they only contend, and a huge count crashes
    torch)."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    if cores and cfg.torch_threads > cores:
        raise ConfigError(
            f"torch_threads={cfg.torch_threads} is invalid: this process has {cores} cores"
        )
    available = available_memory() if available is None else available
    if available is None:
        return
    check_env_room(cfg.env, env, available)
    check_batch_room(cfg.algo, env, available)
    _, policies = memory_needed(cfg, env, policy)
    if policies > available:
        keys = ["policy.hidden_units"] + (
            ["algo.max_backtracks"] if "max_backtracks" in cfg.algo else []
        )
        keys += ["algo.options"] if "options" in cfg.algo else []
        named = ", ".join(f"{k}={OmegaConf.select(cfg, k)}" for k in keys)
        params = policies // (8 * _copies(cfg))
        raise ConfigError(
            f"the policy is too large: {params} parameters ({named}) may need about "
            f"{policies / 2**30:.1f} GiB, {have_text(available)}"
        )


def _shared(cfg: DictConfig) -> str:
    """What runs stepping one vector env share: their config but ``seed`` and ``algo``."""
    plain = OmegaConf.to_container(cfg, resolve=True)
    assert isinstance(plain, dict)
    plain.pop("seed", None)
    plain.pop("algo", None)
    return OmegaConf.to_yaml(plain)


def env_seeds(env_ss: np.random.SeedSequence, n: int) -> list[int]:
    """One seed per sub-env: the first is the one a single env always had, the others come from
    ``env_ss``'s first ``n - 1`` children, so adding sub-envs never changes the first one's
    stream. The children are built as ``env_ss.spawn`` builds them on a fresh sequence, without
    spawning (which would move on ``n_children_spawned``): asking again, as a group that
    rebuilds its vector env after a run failed to start does, gives the same seeds."""
    first = int(env_ss.generate_state(1)[0])
    children = (
        np.random.SeedSequence(
            env_ss.entropy, spawn_key=(*env_ss.spawn_key, i), pool_size=env_ss.pool_size
        )
        for i in range(n - 1)
    )
    return [first] + [int(child.generate_state(1)[0]) for child in children]


def _train_members(
    members: Sequence[_Member],
    results: list[RunSummary | BaseException | None],
    progress: bool,
    label: str | None = None,
) -> None:
    """Train runs that start at the same iteration together, each from its checkpoint if it
    has one."""
    group = _group_progress(members, label)
    cfg0, per_run = members[0].cfg, members[0].cfg.env.num_envs
    streams = {m.index: np.random.SeedSequence(m.cfg.seed).spawn(3) for m in members}

    def vector_env(runs: Sequence[_Member]) -> VectorEnv:
        seeds = [s for m in runs for s in env_seeds(streams[m.index][0], per_run)]
        return make_vector_env(cfg0.env, seeds, steps=_gumbel_steps(runs[0]))

    venv = vector_env(members)
    started: list[_Member] = []
    learners: list[Learner] = []
    recorders: list[Recorder] = []
    stopped = True  # until training returns: an interrupted run's log is left as killed
    try:
        for m in members:
            try:
                learner, runlog = _start(m, venv, *streams[m.index][1:])
            except UserError as e:
                results[m.index] = e
                continue
            started.append(m)
            learners.append(learner)
            interval = m.cfg.progress_interval_s if progress else None
            place = (group, members.index(m)) if group is not None else None
            recorders.append(_WatchedRecorder(runlog, m.cfg.iterations, interval, place, m))
            if m.checkpoint is not None:
                recorders[-1].restore(m.checkpoint.recorder)
        if started and len(started) < len(members):  # only the runs that started play
            venv.close()
            venv = vector_env(started)
        for k, m in enumerate(started):
            if m.checkpoint is not None:
                venv.set_rng_states(range(k * per_run, (k + 1) * per_run), m.checkpoint.env_rngs)
        failed: dict[int, RunFault] = {}
        if started:
            owner = np.repeat(np.arange(len(started)), per_run)
            checkpoints = _Checkpoints(started, learners, recorders, venv)
            failed = train_group(
                learners,
                recorders,
                venv,
                owner,
                cfg0.iterations,
                cfg0.env.on_fault,
                start=started[0].start,
                after_iteration=checkpoints,
            )
        stopped = False
    finally:
        venv.close()
        for recorder in recorders:
            (recorder.runlog.abandon if stopped else recorder.runlog.close)()
    _end_members(started, recorders, failed, results, cfg0.iterations)


def _group_progress(members: Sequence[_Member], label: str | None) -> GroupProgress | None:
    """The sweep's progress line for the runs of its group ``label`` (none: not in a sweep)."""
    if not members or label is None or members[0].cfg.progress_interval_s is None:
        return None
    totals, starts = [m.cfg.iterations for m in members], [m.start for m in members]
    return GroupProgress(label, totals, starts, members[0].cfg.progress_interval_s)


def _end_members(
    started: Sequence[_Member],
    recorders: Sequence[Recorder],
    failed: dict[int, RunFault],
    results: list[RunSummary | BaseException | None],
    iterations: int,
) -> None:
    """Each trained run's ``done.json`` written and its checkpoint removed (it ended: nothing
    to resume), and its result: its fault, or its summary of ``iterations`` (the group's) with
    its objective."""
    for k, (m, recorder) in enumerate(zip(started, recorders, strict=True)):
        _record_end(m.out_dir, recorder, failed.get(k))
        (m.out_dir / CHECKPOINT_FILE).unlink(missing_ok=True)
        if k in failed:
            results[m.index] = failed[k]
            continue
        returns, steps = (np.array(c, dtype=float) for c in zip(*recorder.curve, strict=True))
        results[m.index] = recorder.summary(iterations, _objective(m, returns, steps))


def _gumbel_steps(member: _Member) -> int:
    """The steps ``member`` has left to play with a linear-softmax (Gumbel) actor, the length
    :func:`hrl_trpo.envs.vector.make_vector_env` decides one env's backend by: its iterations
    left times its batch; 0 for the algorithms whose actor follows an episode (EPISODEWISE)."""
    algo = member.cfg.algo
    if algo.name in EPISODEWISE:
        return 0
    return (member.cfg.iterations - member.start) * int(algo.get("batch_steps", 0))


def _record_end(out_dir: Path, recorder: Recorder, fault: RunFault | None) -> None:
    """``done.json`` beside the closed log (:mod:`hrl_trpo.logs.done`): the run ended."""
    summary = {
        "env_steps": recorder.env_steps,
        "episodes": recorder.episodes,
        "return_mean": recorder.last_return,
        "wall_time": recorder.summary(len(recorder.curve)).wall_time,
    }
    ended, detail = ("finished", "") if fault is None else ("failed", str(fault))
    write_done(out_dir, ended, len(recorder.curve), summary, detail)


@functools.cache
def _report_settings() -> ReportSettings:
    """``conf/report.yaml``, read once a process, not once a run (a group's runs share it)."""
    return ReportSettings.load(CONF_DIR)


def _objective(member: _Member, returns: np.ndarray, steps: np.ndarray) -> float:
    """The run's ``objective`` (:mod:`hrl_trpo.sweeps.objective`), also written to its directory."""
    cfg = member.cfg
    value = run_objective(cfg.objective, returns, steps, cfg.env.id, _report_settings())
    record = {
        "objective": cfg.objective,
        "direction": OBJECTIVES[cfg.objective],
        "value": value if math.isfinite(value) else None,
        "iterations": len(returns),
    }
    write_atomic(member.out_dir / OBJECTIVE_FILE, (json.dumps(record, indent=1) + "\n").encode())
    return value


class _Checkpoints:
    """After an iteration, each playing run's checkpoint (:mod:`hrl_trpo.logs.checkpoint`), at most
    every ``checkpoint_interval_s`` seconds, never after the last iteration."""

    def __init__(
        self,
        members: Sequence[_Member],
        learners: Sequence[Learner],
        recorders: Sequence[Recorder],
        venv: VectorEnv,
    ) -> None:
        self.members, self.learners, self.recorders, self.venv = members, learners, recorders, venv
        self.interval = members[0].cfg.checkpoint_interval_s
        self.iterations = members[0].cfg.iterations
        self.last = time.monotonic()

    def __call__(self, iteration: int, runs: list[int]) -> None:
        if self.interval is None or iteration + 1 >= self.iterations:
            return
        if time.monotonic() - self.last < self.interval:
            return
        per_run = self.members[0].cfg.env.num_envs
        for k in runs:
            runlog = self.recorders[k].runlog
            runlog.sync()  # the log is on disk before the checkpoint that counts its messages
            envs = range(k * per_run, (k + 1) * per_run)
            checkpoint = Checkpoint(
                iteration,
                runlog.messages,
                self.learners[k],
                self.recorders[k].state(),
                self.venv.rng_states(envs),
            )
            try:
                save(self.members[k].out_dir, checkpoint)
            except CheckpointError as e:
                raise UserError(f"checkpoint after iteration {iteration}: {e}") from None
        self.last = time.monotonic()


def _start(
    member: _Member,
    env: VectorEnv,
    act_ss: np.random.SeedSequence,
    torch_ss: np.random.SeedSequence,
) -> tuple[Learner, RunLog]:
    """The run's learner and open log (the learner first: one that cannot be built leaves no
    empty log behind). A resumed run's learner is built as a new run's is, then given its
    checkpoint's state (:meth:`hrl_trpo.logs.checkpoint.SavedState.restore`), and its log is cut
    back to the checkpoint."""
    cfg, out_dir = member.cfg, member.out_dir
    set_threads(cfg.torch_threads)
    if not member.checked:
        check_distance(cfg.algo, cfg.env.id, env.action_space)
    rng = np.random.default_rng(act_ss)
    generator = SeededGenerator(int(torch_ss.generate_state(1)[0]))  # made if a draw needs it
    learner = LEARNERS[cfg.algo.name](cfg, env, rng, generator)
    if member.checkpoint is not None:
        try:
            learner = member.checkpoint.learner.restore(learner)
            runlog = RunLog.resume(out_dir / METRICS_FILE, member.checkpoint.messages)
        except (CheckpointError, McapLogError) as e:
            raise UserError(f"resume=true: {e}") from None
        (out_dir / ERROR_FILE).unlink(missing_ok=True)
        runlog.write(
            RESUME,
            {"iteration": member.start, "env_steps": member.checkpoint.recorder["env_steps"],
             "git_commit": git_commit()},
        )  # fmt: skip
        return learner, runlog
    return learner, _new_log(member)


def _new_log(member: _Member) -> RunLog:
    """A new run's log in its directory, with its metadata, resolved config and command line."""
    cfg = member.cfg
    path = _prepare_out_dir(member.out_dir)
    metadata = {
        "algo": cfg.algo.name,
        "env": cfg.env.id,
        "seed": cfg.seed,
        "git_commit": git_commit(),
        **{f"version.{k}": v for k, v in package_versions().items()},
    }
    config = OmegaConf.to_yaml(cfg, resolve=True)
    listed = None if member.overrides is None else list(member.overrides)
    return RunLog(path, metadata, config, overrides=listed)


def _train_rollout(
    member: _Member, progress: bool, group: tuple[GroupProgress, int] | None
) -> RunSummary | BaseException:
    """A run of a fixed-length-rollout algorithm (``ROLLOUT_SCHEMAS``) on its own loop
    (:func:`hrl_trpo.learners.rollout.train`), logging what the episode loop's runs log: its
    ``/episode`` and ``/iteration`` records, flushed each iteration, ``done.json`` and its
    objective. It keeps no checkpoint, so ``resume=true`` starts a killed one over. Its result:
    its summary, or the error that kept it from starting or stopped it."""
    from hrl_trpo.learners import rollout  # its network is a torch module: on demand

    cfg = member.cfg
    set_threads(cfg.torch_threads)
    try:
        ppo = rollout.start_run(cfg.algo, cfg.env, cfg.env.num_envs, cfg.seed, cfg.iterations)
    except UserError as e:
        return e
    try:
        try:
            runlog = _new_log(member)
        except UserError as e:
            return e
        stopped, after = True, _RolloutProgress(member, runlog, progress, group)
        try:
            run = rollout.train(ppo, cfg.iterations, runlog.write, after)
            stopped = False
        except RunFault as fault:
            stopped = False
            write_done(member.out_dir, "failed", after.done, {}, str(fault))
            return fault
        finally:
            (runlog.abandon if stopped else runlog.close)()
    finally:
        ppo.venv.close()
    return _rollout_end(member, run)


def _rollout_end(member: _Member, run: RolloutRun) -> RunSummary:
    """A rollout run's ``done.json`` and objective, and its summary."""
    returns = np.array([r["return_mean"] for r in run.iterations], dtype=float)
    steps = np.array([r["env_steps"] for r in run.iterations], dtype=float)
    episodes, last = len(run.episodes.returns), float(returns[-1])
    summary = {"env_steps": run.env_steps, "episodes": episodes, "return_mean": last,
               "wall_time": run.wall_time}  # fmt: skip
    write_done(member.out_dir, "finished", len(returns), summary, "")
    objective = _objective(member, returns, steps)
    return RunSummary(len(returns), run.env_steps, episodes, last, run.wall_time, objective)


class _RolloutProgress:
    """After each iteration of a rollout run: its log flushed, its progress line at most every
    ``progress_interval_s`` (``progress``: a single run), and its place in its sweep group's
    line (``group``) told."""

    def __init__(
        self,
        member: _Member,
        runlog: RunLog,
        progress: bool,
        group: tuple[GroupProgress, int] | None,
    ) -> None:
        cfg = member.cfg
        self.runlog, self.iterations, self.group = runlog, cfg.iterations, group
        self.interval = cfg.progress_interval_s if progress else None
        self.last, self.done = -math.inf, 0  # the iterations it has finished

    def __call__(self, record: dict[str, Any]) -> None:
        self.runlog.flush()
        it, wall = record["iteration"], record["wall_time"]
        self.done = it + 1
        if self.group is not None:
            self.group[0].tick(self.group[1], it)
        due = it in (0, self.iterations - 1) or wall - self.last >= (self.interval or 0)
        if self.interval is None or not due:
            return
        self.last = wall
        from hrl_trpo.learners.rollout import RETURN_WINDOW  # imported by this run already

        log.info("iter %d/%d  steps %d  return %.1f (last %d episodes)  %.0f steps/s",
                 it + 1, self.iterations, record["env_steps"], record["return_mean"],
                 min(record["episodes"], RETURN_WINDOW),
                 record["env_steps"] / wall if wall > 0 else math.nan)  # fmt: skip


WATCHED = 3
"""The first iterations whose steps :class:`_WatchedRecorder` watches."""

LIKELY_KEY = {
    "line_search_failed": ("algo.delta", "algo.max_backtracks"),
    "zero_gradient": ("policy.init_scale",),
    "nonfinite_gradient": ("policy.init_scale", "policy.init_log_std"),
    "nonfinite_surrogate": ("policy.init_scale", "policy.init_log_std"),
    "nonpositive_curvature": ("algo.cg_damping", "algo.cg_iters"),
}
"""The keys that most often make every step fail for a reason (``step_status``)."""


class _WatchedRecorder(Recorder):
    """A run's recorder that warns, in one line, when every policy step of the run's first
    :data:`WATCHED` iterations was rejected: a run that trains on without learning anything
    (``algo.delta=1e308`` fails every line search, ``policy.init_scale=1e300`` saturates the
    softmax to a zero gradient) then says so and names the likely key."""

    def __init__(
        self,
        runlog: RunLog,
        iterations: int,
        progress_interval_s: float | None,
        group: tuple[GroupProgress, int] | None,
        member: _Member,
    ) -> None:
        super().__init__(runlog, iterations, progress_interval_s, group)
        self.member = member
        self.rejected: list[str] | None = []  # None once a step was accepted

    def record(self, iteration: int, batch: Episodes, metrics: Mapping[str, Any]) -> None:
        super().record(iteration, batch, metrics)
        status = metrics.get("step_status")
        if iteration >= WATCHED or self.rejected is None or status in (None, "none"):
            return
        if metrics.get("accepted"):
            self.rejected = None  # the run takes steps
            return
        self.rejected.append(str(status))
        if len(self.rejected) == min(WATCHED, self.iterations):
            log.warning("%s", rejected_line(self.member.cfg, self.member.out_dir, self.rejected))


def rejected_line(cfg: DictConfig, out_dir: Path, statuses: Sequence[str]) -> str:
    """The warning of a run whose first steps were all rejected: why, and the likely keys with
    their values."""
    reasons = sorted(set(statuses))
    keys = [k for reason in reasons for k in LIKELY_KEY.get(reason, ())]
    named = ", ".join(f"{k}={OmegaConf.select(cfg, k)}" for k in dict.fromkeys(keys))
    hint = f"; check {named}" if named else ""
    which = "its first iteration" if len(statuses) == 1 else f"its first {len(statuses)} iterations"
    return (
        f"{out_dir}: every policy step of {which} was rejected (step_status "
        f"{', '.join(reasons)}): the run trains on without learning{hint}"
    )
