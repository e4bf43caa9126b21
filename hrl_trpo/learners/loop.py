"""The one iteration loop every algorithm runs in: sample whole episodes with each learner's
actor, let the learner observe and update, time both, and record the iteration. Several runs
(seeds) can go through it together, sharing one vector env."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from omegaconf import OmegaConf

from hrl_trpo.config import ON_FAULT
from hrl_trpo.envs.sampler import Sampler
from hrl_trpo.envs.vector import VectorEnv
from hrl_trpo.learners.base import Learner, Progress, Update
from hrl_trpo.logs.recorder import Recorder
from hrl_trpo.shared import FAULT, Episodes, RunFault, concat_episodes

MAX_DROPPED = 100
"""With ``drop``, a run that drops more episodes than this in one iteration fails."""


def train(
    learner: Learner, venv: VectorEnv, iterations: int, recorder: Recorder, on_fault: str = "fail"
) -> None:
    """One run: :func:`train_group` with one learner on all of ``venv``'s sub-envs; a fault
    raises :class:`RunFault`."""
    owner = np.zeros(venv.num_envs, dtype=np.int64)
    failed = train_group([learner], [recorder], venv, owner, iterations, on_fault)
    if failed:
        raise failed[0]


def train_group(
    learners: Sequence[Learner],
    recorders: Sequence[Recorder],
    venv: VectorEnv,
    owner: np.ndarray,
    iterations: int,
    on_fault: str = "fail",
    start: int = 0,
    after_iteration: Callable[[int, list[int]], None] | None = None,
) -> dict[int, RunFault]:
    """Iterations ``start..iterations-1``, each of whole episodes until ``batch_steps`` steps
    for every run, followed by ``update`` (Alg. 1 steps 2-5, and its hierarchical variants).
    Run ``r`` plays on the sub-envs with ``owner == r`` and sees only its own episodes, so it
    logs what it logs alone. Time in ``observe`` and ``update`` counts as the run's update
    time; the group's sampling time, and the time of updates taken together, are shared equally
    among its runs.

    An episode with a non-finite or overflowing reward or observation (the sampler's
    :func:`fault`) never reaches a learner: it is logged to ``/fault`` and, as ``on_fault``
    says, fails its run (which stops playing; the others go on) or is dropped, counted in the
    iteration's ``dropped_episodes``, and replaced. Returns the runs that failed, with why.

    ``after_iteration(it, runs)`` is called once the runs ``runs`` (those still playing) have
    recorded iteration ``it`` (:mod:`hrl_trpo.logs.checkpoint` takes its checkpoints there)."""
    if on_fault not in ON_FAULT:
        raise ValueError(f"on_fault={on_fault!r}: choose one of {', '.join(ON_FAULT)}")
    episodes_quota = [getattr(learner, "batch_episodes", None) for learner in learners]
    counts = np.array([e is not None for e in episodes_quota])
    quota = [e or learner.batch_steps for e, learner in zip(episodes_quota, learners, strict=True)]
    kinds = [_update_kind(learner) for learner in learners]
    failed: dict[int, RunFault] = {}
    for it in range(start, iterations):
        if len(failed) == len(learners):
            break
        begun = time.perf_counter()
        quotas = [0 if r in failed else q for r, q in enumerate(quota)]
        sampler = Sampler(venv, [learner.actor() for learner in learners], quotas, owner, counts)
        played = _observe(sampler, learners, recorders, it, on_fault, failed)
        alive = [r for r in range(len(learners)) if r not in failed]
        if not alive:
            break
        seconds = played.seconds
        sample_seconds = (time.perf_counter() - begun - seconds.sum()) / len(alive)
        parts = played.parts
        batches = {
            r: parts[r][0] if len(parts[r]) == 1 else concat_episodes(parts[r]) for r in alive
        }
        progress = {r: Progress(it, recorders[r].env_steps + int(played.steps[r])) for r in alive}
        for r, update in _update_all(learners, kinds, batches, progress, seconds).items():
            t = time.perf_counter()
            for topic, record in update.records:
                recorders[r].runlog.write(topic, record)
            seconds[r] += time.perf_counter() - t
            drops = {"dropped_episodes": int(played.dropped[r])} if on_fault == "drop" else {}
            times = {"sample_seconds": sample_seconds, "update_seconds": float(seconds[r])}
            recorders[r].record(it, batches[r], {**update.metrics, **drops, **times})
        if after_iteration is not None:
            after_iteration(it, alive)
    return failed


@dataclass
class _Played:
    """One iteration's episodes as the learners observed them: each run's good episodes
    (``parts``) and their steps, its faulty episodes dropped, and its learner's time in
    ``observe``."""

    parts: list[list[Episodes]]
    steps: np.ndarray
    dropped: np.ndarray
    seconds: np.ndarray


def _observe(
    sampler: Sampler,
    learners: Sequence[Learner],
    recorders: Sequence[Recorder],
    it: int,
    on_fault: str,
    failed: dict[int, RunFault],
) -> _Played:
    """The sampler's episodes, each given to its run's learner; a faulty one logged and
    dropped (the learner may ``discard`` it), or its run failed (into ``failed``) and stopped.
    The good episodes of one stretch of steps are observed together (:func:`_observe_all`),
    each run's in the order they came."""
    n = len(learners)
    played = _Played([[] for _ in learners], np.zeros(n, np.int64), np.zeros(n, np.int64),
                     np.zeros(n))  # fmt: skip
    for ready in sampler.stretches():
        pending: dict[int, tuple[Episodes, Progress]] = {}
        for r, episode, why in ready:
            if r in failed:  # stopped earlier in this stretch
                continue
            if r in pending:  # its earlier episode first
                _observe_all(learners, recorders, pending, played)
            if why is not None:  # the sampler's fault(episode)
                played.dropped[r] += 1
                progress = recorders[r].env_steps + int(played.steps[r])
                error = _fault(recorders[r], it, progress, episode, why, on_fault,
                               played.dropped[r])  # fmt: skip
                if error is not None:
                    failed[r] = error
                    sampler.stop(r)
                elif (discard := getattr(learners[r], "discard", None)) is not None:
                    discard(episode)
                continue
            played.parts[r].append(episode)
            played.steps[r] += episode.steps
            pending[r] = episode, Progress(it, recorders[r].env_steps + int(played.steps[r]))
        _observe_all(learners, recorders, pending, played)
    return played


def _observe_all(
    learners: Sequence[Learner],
    recorders: Sequence[Recorder],
    pending: dict[int, tuple[Episodes, Progress]],
    played: _Played,
) -> None:
    """Each pending run's ``observe`` of its episode (then none is pending), writing what it
    returns: the runs of a class that observes together (``observe_together``, as
    :class:`hrl_trpo.learners.hier_wgppi.HierWGPPILearner`) in one call, whose time they
    share equally."""
    by_class: dict[type, list[int]] = {}
    for r in pending:
        by_class.setdefault(type(learners[r]), []).append(r)
    for kind, runs in by_class.items():
        t = time.perf_counter()
        together = getattr(kind, "observe_together", None)
        if together is not None and len(runs) > 1:
            episodes, progress = zip(*(pending[r] for r in runs), strict=True)
            done = together([learners[r] for r in runs], episodes, progress)
        else:
            done = [learners[r].observe(*pending[r]) for r in runs]
        for r, records in zip(runs, done, strict=True):
            for topic, record in records:
                recorders[r].runlog.write(topic, record)
        played.seconds[runs] += (time.perf_counter() - t) / len(runs)
    pending.clear()


def _fault(
    recorder: Recorder,
    iteration: int,
    env_steps: int,
    episode: Episodes,
    why: str,
    on_fault: str,
    dropped: int,
) -> RunFault | None:
    """Log a faulty episode; the run's failure if ``on_fault`` (or too many drops) says so."""
    fails = on_fault == "fail" or dropped > MAX_DROPPED
    recorder.runlog.write(
        FAULT,
        {
            "iteration": iteration,
            "env_steps": env_steps,
            "length": episode.steps,
            "detail": why,
            "action": "failed" if fails else "dropped",
        },
    )
    if not fails:
        return None
    recorder.runlog.flush()
    if on_fault == "fail":
        return RunFault(
            f"iteration {iteration}: bad value in an episode: {why} (env.on_fault=drop drops "
            "such episodes and plays others in their place)"
        )
    return RunFault(
        f"iteration {iteration}: {dropped} episodes dropped in one iteration, the last for "
        f"{why}: the env gives no usable episodes"
    )


def _update_kind(learner: Learner) -> tuple[type, str]:
    """Learners of one kind may update in one call: one class, and one algo config (its
    ``algo`` node; a learner without one is a kind of its own)."""
    algo = getattr(learner, "algo", None)
    return type(learner), OmegaConf.to_yaml(algo) if algo is not None else str(id(learner))


def _update_all(
    learners: Sequence[Learner],
    kinds: Sequence[tuple[type, str]],
    batches: dict[int, Episodes],
    progress: dict[int, Progress],
    seconds: np.ndarray,
) -> dict[int, Update]:
    """Each run's update of its batch (``batches``: run -> batch): the runs of one kind
    (:func:`_update_kind`) in one call when their class updates together
    (:meth:`hrl_trpo.learners.base.Learner.update` notes how), else one by one. Each call's
    time is added to ``seconds`` of its runs, shared equally."""
    by_kind: dict[tuple[type, str], list[int]] = {}
    for r in batches:
        by_kind.setdefault(kinds[r], []).append(r)
    updates: dict[int, Update] = {}
    for (kind, _), runs in by_kind.items():
        t = time.perf_counter()
        together = getattr(kind, "update_together", None)
        if together is not None and len(runs) > 1:
            done = together([learners[r] for r in runs], [batches[r] for r in runs],
                            [progress[r] for r in runs])  # fmt: skip
        else:
            done = [learners[r].update(batches[r], progress[r]) for r in runs]
        updates.update(zip(runs, done, strict=True))
        seconds[runs] += (time.perf_counter() - t) / len(runs)
    return dict(sorted(updates.items()))
