"""The one iteration loop every algorithm runs in: sample whole episodes with each learner's
actor, let the learner observe and update, time both, and record the iteration. Several runs
(seeds) can go through it together, sharing one vector env."""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np

from hrl_trpo.envs.sampler import Episodes, concat_episodes, play_episodes, play_group
from hrl_trpo.envs.vector import VectorEnv
from hrl_trpo.learners.base import Learner, Progress, Update
from hrl_trpo.logs.recorder import Recorder


def train(learner: Learner, venv: VectorEnv, iterations: int, recorder: Recorder) -> None:
    """One run: :func:`train_group` with one learner on all of ``venv``'s sub-envs."""
    train_group([learner], [recorder], venv, np.zeros(venv.num_envs, dtype=np.int64), iterations)


def train_group(
    learners: Sequence[Learner],
    recorders: Sequence[Recorder],
    venv: VectorEnv,
    owner: np.ndarray,
    iterations: int,
) -> None:
    """``iterations`` iterations of whole episodes until ``batch_steps`` steps for every run,
    each followed by ``update`` (Alg. 1 steps 2-5, and its hierarchical variants). Run ``r``
    plays on the sub-envs with ``owner == r`` and sees only its own episodes, so it logs what
    it logs alone. Time in ``observe`` and ``update`` counts as the run's update time; the
    group's sampling time, and the time of updates taken together, are shared equally among its
    runs."""
    batch_steps = {learner.batch_steps for learner in learners}
    if len(batch_steps) != 1:
        raise ValueError(f"runs played together need one batch size, got {sorted(batch_steps)}")
    (quota,) = batch_steps
    for it in range(iterations):
        start = time.perf_counter()
        update_seconds = np.zeros(len(learners))
        parts: list[list[Episodes]] = [[] for _ in learners]
        steps = np.zeros(len(learners), dtype=np.int64)
        acts = [learner.actor() for learner in learners]
        if len(learners) == 1:
            played = ((0, e) for e in play_episodes(venv, acts[0], quota))
        else:
            played = play_group(venv, acts, owner, quota)
        for r, episode in played:
            parts[r].append(episode)
            steps[r] += episode.steps
            t = time.perf_counter()
            progress = Progress(it, recorders[r].env_steps + int(steps[r]))
            for topic, record in learners[r].observe(episode, progress):
                recorders[r].runlog.write(topic, record)
            update_seconds[r] += time.perf_counter() - t
        sample_seconds = (time.perf_counter() - start - update_seconds.sum()) / len(learners)
        batches = [p[0] if len(p) == 1 else concat_episodes(p) for p in parts]
        done = zip(recorders, steps, strict=True)
        progress = [Progress(it, rec.env_steps + int(n)) for rec, n in done]
        t = time.perf_counter()
        updates = _update_all(learners, batches, progress)
        update_seconds += (time.perf_counter() - t) / len(learners)
        for r, (update, recorder) in enumerate(zip(updates, recorders, strict=True)):
            t = time.perf_counter()
            for topic, record in update.records:
                recorder.runlog.write(topic, record)
            update_seconds[r] += time.perf_counter() - t
            metrics = {
                **update.metrics,
                "sample_seconds": sample_seconds,
                "update_seconds": float(update_seconds[r]),
            }
            recorder.record(it, batches[r], metrics)


def _update_all(
    learners: Sequence[Learner], batches: Sequence[Episodes], progress: Sequence[Progress]
) -> list[Update]:
    """Each learner's update of its batch: in one call when they are of one kind that updates
    together (:meth:`hrl_trpo.learners.base.Learner.update` notes how), else one by one."""
    kinds = {type(learner) for learner in learners}
    together = getattr(next(iter(kinds)), "update_together", None) if len(kinds) == 1 else None
    if together is not None and len(learners) > 1:
        return together(learners, batches, progress)
    return [learner.update(b, p) for learner, b, p in zip(learners, batches, progress, strict=True)]
