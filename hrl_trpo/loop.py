"""The one iteration loop every algorithm runs in: sample whole episodes with the learner's
actor, let the learner observe and update, time both, and record the iteration."""

from __future__ import annotations

import time

from hrl_trpo.envs.sampler import Episodes, concat_episodes, play_episodes
from hrl_trpo.envs.vector import VectorEnv
from hrl_trpo.learners.base import Learner, Progress
from hrl_trpo.logs.recorder import Recorder


def train(learner: Learner, venv: VectorEnv, iterations: int, recorder: Recorder) -> None:
    """``iterations`` iterations of whole episodes until ``learner.batch_steps`` steps, each
    followed by ``learner.update`` (Alg. 1 steps 2-5, and its hierarchical variants). Time spent
    in ``observe`` and ``update`` counts as update time."""
    for it in range(iterations):
        start = time.perf_counter()
        update_seconds = 0.0
        parts: list[Episodes] = []
        steps = 0
        for episode in play_episodes(venv, learner.actor(), learner.batch_steps):
            parts.append(episode)
            steps += episode.steps
            t = time.perf_counter()
            for topic, record in learner.observe(episode, Progress(it, recorder.env_steps + steps)):
                recorder.runlog.write(topic, record)
            update_seconds += time.perf_counter() - t
        batch = parts[0] if len(parts) == 1 else concat_episodes(parts)
        t = time.perf_counter()
        update = learner.update(batch, Progress(it, recorder.env_steps + steps))
        for topic, record in update.records:
            recorder.runlog.write(topic, record)
        now = time.perf_counter()
        update_seconds += now - t
        recorder.record(
            it,
            batch,
            {
                **update.metrics,
                "sample_seconds": now - start - update_seconds,
                "update_seconds": update_seconds,
            },
        )
