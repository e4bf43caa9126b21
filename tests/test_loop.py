"""The one iteration loop: whole episodes per iteration, one observe per episode in play order,
the learner's records logged, and the iteration recorded with its timings."""

from __future__ import annotations

import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from hrl_trpo.envs.sampler import Episodes
from hrl_trpo.envs.vector import GymVector
from hrl_trpo.learners.base import Progress, Record, Update
from hrl_trpo.learners.loop import train, train_group
from hrl_trpo.logs.mcaplog import RunLog, read_run
from hrl_trpo.logs.recorder import Recorder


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
        return lambda obs: self.rng.integers(2, size=len(obs))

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
        train(learner, GymVector([make_cartpole(0)]), 4, recorder)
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


class OneStep(gym.Env):
    """Every episode is one step long: the loop must still hand over one episode at a time."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (2,))
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(2, dtype=np.float32), {}

    def step(self, action):
        return np.zeros(2, dtype=np.float32), 1.0, True, False, {}


class Sleepy(Scripted):
    """Observing costs 50 ms per episode and updating 30 ms: the loop counts both as update
    time."""

    def observe(self, episode: Episodes, progress: Progress) -> list[Record]:
        time.sleep(0.05)
        return super().observe(episode, progress)

    def update(self, batch: Episodes, progress: Progress) -> Update:
        time.sleep(0.03)
        return super().update(batch, progress)


def test_one_step_episodes_are_observed_one_by_one(tmp_path: Path) -> None:
    learner = Scripted(5)
    with RunLog(tmp_path / "m.mcap", {}, "") as runlog:
        train(learner, GymVector([OneStep()]), 2, Recorder(runlog, 2, None))
    assert [n for _, _, n in learner.observed] == [1] * 10
    assert [e for _, e, _ in learner.observed] == list(range(1, 11))


def test_timings_split_each_iteration_into_sampling_and_updating(tmp_path: Path) -> None:
    learner = Sleepy(3)
    path = tmp_path / "m.mcap"
    with RunLog(path, {}, "") as runlog:
        train(learner, GymVector([OneStep()]), 3, Recorder(runlog, 3, None))
    it = read_run(path).iterations
    episodes = it["batch_episodes"].to_numpy()
    assert (it["update_seconds"] >= 0.03 + 0.05 * episodes).all()
    assert (it["sample_seconds"] >= 0).all()
    # three one-step episodes take microseconds; counting their observation would be >= 0.15 s
    assert (it["sample_seconds"] < 0.1).all()
    wall = np.diff(np.concatenate([[0.0], it["wall_time"].to_numpy()]))
    assert (it["sample_seconds"] + it["update_seconds"] <= wall + 1e-6).all()


class SlowActor(Scripted):
    """Every actor call takes 2 ms: sampling dominates an iteration."""

    def actor(self):
        act = super().actor()

        def slow(obs):
            time.sleep(0.002)
            return act(obs)

        return slow


def test_runs_of_a_group_share_its_sampling_time(tmp_path: Path, make_cartpole) -> None:
    """Two runs sampled together: each logs half the group's sampling time, so their shares add
    up to no more than the iteration's wall time."""
    learners = [SlowActor(40), SlowActor(40)]
    paths = [tmp_path / "a.mcap", tmp_path / "b.mcap"]
    venv = GymVector([make_cartpole(0), make_cartpole(1)])
    with RunLog(paths[0], {}, "") as a, RunLog(paths[1], {}, "") as b:
        recorders = [Recorder(a, 1, None), Recorder(b, 1, None)]
        train_group(learners, recorders, venv, np.array([0, 1]), 1)
    first, second = (read_run(p).iterations.iloc[0] for p in paths)
    assert first["sample_seconds"] == second["sample_seconds"] > 0.02  # >= 10 calls of 2 ms
    assert first["sample_seconds"] + second["sample_seconds"] <= min(
        first["wall_time"], second["wall_time"]
    )


def test_runs_with_other_batch_sizes_play_together_as_they_play_alone(
    tmp_path: Path, make_cartpole
) -> None:
    """A run of 60 steps an iteration and one of 250 in one group: each plays its own quota of
    whole episodes and is handed the episodes and updates it gets alone."""

    def play(learners, envs, name):
        paths = [tmp_path / f"{name}{k}.mcap" for k in range(len(learners))]
        logs = [RunLog(p, {}, "") for p in paths]
        recorders = [Recorder(log, 3, None) for log in logs]
        train_group(learners, recorders, GymVector(envs), np.arange(len(learners)), 3)
        for log in logs:
            log.close()
        return [read_run(p).iterations for p in paths]

    together = [Scripted(60), Scripted(250)]
    tables = play(together, [make_cartpole(0), make_cartpole(1)], "g")
    for k, quota in enumerate((60, 250)):
        alone = Scripted(quota)
        (table,) = play([alone], [make_cartpole(k)], f"a{k}")
        assert together[k].observed == alone.observed and together[k].updates == alone.updates
        assert list(tables[k]["batch_steps"]) == list(table["batch_steps"])
        assert (table["batch_steps"] >= quota).all() and (table["batch_steps"] < quota + 200).all()
    assert tables[0]["batch_steps"].max() < tables[1]["batch_steps"].min()
