"""The one iteration loop: whole episodes per iteration, one observe per episode in play order,
the learner's records logged, and the iteration recorded with its timings."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hrl_trpo.envs.sampler import Episodes
from hrl_trpo.learners.base import Progress, Record, Update
from hrl_trpo.logs.mcaplog import RunLog, read_run
from hrl_trpo.logs.recorder import Recorder
from hrl_trpo.loop import train


class Scripted:
    """A learner that pushes left or right at random and remembers what the loop told it."""

    def __init__(self, batch_steps: int) -> None:
        self.batch_steps = batch_steps
        self.rng = np.random.default_rng(0)
        self.observed: list[tuple[int, int, int]] = []  # iteration, env_steps, episode length
        self.updates: list[tuple[int, int, int]] = []  # iteration, env_steps, batch steps
        self.actors = 0

    def actor(self):
        self.actors += 1
        return lambda obs: np.int64(self.rng.integers(2))

    def observe(self, episode: Episodes, progress: Progress) -> list[Record]:
        self.observed.append((progress.iteration, progress.env_steps, episode.steps))
        return [("/seen", {"iteration": progress.iteration, "length": episode.steps})]

    def update(self, batch: Episodes, progress: Progress) -> Update:
        self.updates.append((progress.iteration, progress.env_steps, batch.steps))
        return Update({"custom": float(batch.steps)}, [("/update", {"n": batch.steps})])


@pytest.mark.parametrize("batch_steps", [1, 60, 250])
def test_iterations_are_whole_episodes_past_the_quota(
    tmp_path: Path, make_cartpole, batch_steps: int
) -> None:
    learner = Scripted(batch_steps)
    path = tmp_path / "m.mcap"
    with RunLog(path, {}, "") as runlog:
        recorder = Recorder(runlog, 4, None)
        train(learner, make_cartpole(0), 4, recorder)
    data = read_run(path)
    it, episodes = data.iterations, data.episodes
    assert learner.actors == 4, "one actor per iteration"
    assert list(it["iteration"]) == [0, 1, 2, 3]
    for i, row in it.iterrows():
        lengths = episodes.loc[episodes["iteration"] == i, "length"].to_numpy()
        assert row["batch_steps"] == lengths.sum() >= batch_steps > lengths.sum() - lengths[-1]
        assert row["custom"] == row["batch_steps"]
        assert row["sample_seconds"] >= 0 and row["update_seconds"] >= 0
    seen = [(i, n) for i, _, n in learner.observed]
    assert seen == list(zip(episodes["iteration"], episodes["length"], strict=True))
    assert [e for _, e, _ in learner.observed] == list(episodes["env_steps"])
    assert [(i, e, n) for i, e, n in learner.updates] == list(
        zip(it["iteration"], it["env_steps"], it["batch_steps"], strict=True)
    )
    assert list(data.tables["/seen"]["length"]) == list(episodes["length"])
    assert list(data.tables["/update"]["n"]) == list(it["batch_steps"])
