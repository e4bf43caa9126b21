"""hrl_trpo.learners.rollout: the sampler's frequencies, a rollout's bootstrapped truncations and
restarts on a counting env, the episodes and records it logs, the normaliser's one update a
step, the schedules read after each rollout, the schema's checks, and a short zoo CartPole run
that learns."""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from hrl_trpo.config import Config, ConfigError, EnvConfig, PPORolloutConfig, validate
from hrl_trpo.core.rollout import RMS_EPSILON, act
from hrl_trpo.learners.rollout import (
    RETURN_WINDOW,
    Finished,
    RolloutPPO,
    check_values,
    run_seed,
    sample,
    train,
)
from hrl_trpo.logs.mcaplog import RunLog, read_run
from hrl_trpo.shared import EPISODE, ITERATION, RunFault

ZOO_CARTPOLE = PPORolloutConfig(
    n_steps=32, minibatch_size=256, gae_lambda=0.8, gamma=0.98, epochs=20, lr=1e-3,
    lr_schedule="linear", clip=0.2, clip_schedule="linear",
)  # fmt: skip


class Counting:
    """A :class:`hrl_trpo.envs.vector.VectorEnv` whose observation is ``[k, i, 0]`` at step k
    of sub-env i's episode, reward 1 a step; episodes end after ``limit`` steps, terminated
    (``terminate``) or truncated."""

    def __init__(self, n: int, limit: int, terminate: bool) -> None:
        self.num_envs, self.limit, self.terminate = n, limit, terminate
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (3,))
        self.action_space = gym.spaces.Discrete(2)
        self.k = np.zeros(n, dtype=np.int64)
        self.resets = np.zeros(n, dtype=np.int64)

    def reset(self, i: int) -> np.ndarray:
        self.k[i] = 0
        self.resets[i] += 1
        return np.array([0.0, i, 0.0])

    def step(self, idx: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, ...]:
        self.k[idx] += 1
        obs = np.stack([self.k[idx], idx, np.zeros(len(idx))], axis=1).astype(float)
        end = self.k[idx] >= self.limit
        return obs, np.ones(len(idx)), end & self.terminate, end & (not self.terminate)

    def rng_states(self, envs: Sequence[int]) -> list[dict]:
        return []

    def set_rng_states(self, envs: Sequence[int], states: Sequence[dict]) -> None:
        pass

    def close(self) -> None:
        pass


def ppo(venv: Counting, iterations: int = 2, **keys: object) -> RolloutPPO:
    algo = PPORolloutConfig(n_steps=5, minibatch_size=4, epochs=1, gamma=0.5, **keys)
    gen = torch.Generator().manual_seed(0)
    return RolloutPPO(algo, venv, iterations, np.random.default_rng(0), gen)


def test_sampled_actions_follow_the_probabilities() -> None:
    p = np.array([0.1, 0.6, 0.3])
    draws = sample(np.log(np.tile(p, (30_000, 1))), np.random.default_rng(0))
    freq = np.bincount(draws, minlength=3) / len(draws)
    assert np.all(np.abs(freq - p) < 4 * np.sqrt(p * (1 - p) / len(draws)))
    sure = sample(np.log(np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]) + 1e-300),
                  np.random.default_rng(1))  # fmt: skip
    assert sure.tolist() == [1, 2]


@pytest.mark.parametrize("terminate", [False, True])
def test_a_truncated_end_bootstraps_its_last_reward_and_a_terminated_one_does_not(
    terminate: bool,
) -> None:
    venv = Counting(2, limit=3, terminate=terminate)
    learner = ppo(venv)
    weights = learner.net.arrays()
    finished = Finished()
    roll = learner.collect(finished)
    # steps 0..4 of a 3-step episode: step 2 ends it, step 3 starts the next
    last_obs = np.array([[3.0, 0.0, 0.0], [3.0, 1.0, 0.0]])
    bootstrap = 0.5 * act(weights, learner.net.depth, last_obs)[1]
    expected = np.ones((5, 2))
    if not terminate:
        expected[2] += bootstrap
    np.testing.assert_allclose(roll.rewards, expected, rtol=1e-6)
    np.testing.assert_array_equal(roll.starts[:, 0], [1, 0, 0, 1, 0])
    np.testing.assert_array_equal(roll.obs[3, :, 0], [0, 0])  # the restarted episode's start
    assert venv.resets.tolist() == [2, 2]
    assert finished.lengths == [3, 3] and finished.returns == [3.0, 3.0]
    assert finished.env_steps == [6, 6] and finished.terminated == [terminate] * 2
    # the value bootstraps only where the rollout stops mid-episode (step 4: none ended)
    values = [act(weights, learner.net.depth, o)[1] for o in roll.obs]
    np.testing.assert_allclose(roll.values, values, rtol=1e-6)
    assert not learner.starts.any()


def test_episodes_run_across_rollouts_and_the_records_say_so() -> None:
    written: list[tuple[str, dict]] = []
    learner = ppo(Counting(2, limit=7, terminate=True), iterations=3)
    run = train(learner, 3, lambda topic, rec: written.append((topic, rec)))
    episodes = [r for t, r in written if t == EPISODE]
    iterations = [r for t, r in written if t == ITERATION]
    assert [r["iteration"] for r in iterations] == [0, 1, 2]
    assert [r["env_steps"] for r in iterations] == [10, 20, 30]
    # 15 steps of each sub-env: episodes of 7 end at its steps 7 and 14 (run steps 14, 28)
    assert [(r["iteration"], r["env_steps"], r["length"]) for r in episodes] == [
        (1, 14, 7), (1, 14, 7), (2, 28, 7), (2, 28, 7)]  # fmt: skip
    assert [r["batch_episodes"] for r in iterations] == [0, 2, 2]
    assert np.isnan(iterations[0]["return_mean"]) and iterations[2]["return_mean"] == 7.0
    assert run.env_steps == 30 and len(run.episodes.returns) == 4
    lrs = [r["lr"] for r in iterations]
    assert lrs == [3e-4] * 3  # constant
    linear = train(ppo(Counting(2, 7, True), 4, lr_schedule="linear", clip_schedule="linear"), 4)
    # read after each rollout: 1 - steps / (4 x 2 x 5)
    assert [r["lr"] for r in linear.iterations] == pytest.approx([2.25e-4, 1.5e-4, 7.5e-5, 0.0])
    assert [r["clip_range"] for r in linear.iterations] == pytest.approx([0.15, 0.1, 0.05, 0.0])


def test_the_return_window_holds_the_last_episodes() -> None:
    run = train(ppo(Counting(4, limit=2, terminate=True), iterations=20), 20)
    assert len(run.episodes.returns) > RETURN_WINDOW
    assert run.iterations[-1]["return_mean"] == 2.0


def test_the_normaliser_sees_every_state_once() -> None:
    learner = ppo(Counting(3, limit=4, terminate=False), normalize_obs=True,
                  normalize_reward=True)  # fmt: skip
    learner.collect(Finished())
    # the first observations, then one batch of 3 per step (a restart's first state for an ended
    # episode's last)
    assert learner.norm.obs_rms.count == pytest.approx(3 + 5 * 3 + RMS_EPSILON)
    assert learner.norm.ret_rms.count == pytest.approx(5 * 3 + RMS_EPSILON)
    assert np.all(np.abs(learner.obs) <= 10)


def test_ppo_rollout_takes_discrete_actions_only() -> None:
    venv = Counting(1, 3, True)
    venv.action_space = gym.spaces.Box(-1, 1, (1,))
    with pytest.raises(ValueError, match="discrete actions"):
        ppo(venv)


def cfg(**algo: object) -> OmegaConf:
    node = OmegaConf.structured(Config(algo=PPORolloutConfig(), env=EnvConfig(id="CartPole-v1")))
    for key, value in algo.items():
        node.algo[key] = value
    return node


@pytest.mark.parametrize(
    ("key", "value", "says"),
    [
        ("lr_schedule", "cosine", "must be one of constant, linear"),
        ("clip", 0.0, "finite and > 0"),
        ("n_steps", 0, ">= 1"),
        ("net_arch", [64, 0], "every layer"),
        ("gae_lambda", 1.5, "[0, 1]"),
        ("advantage_norm", "center", "none, standardize"),
        ("vf_coef", -1.0, ">= 0"),
    ],
)
def test_the_schema_refuses_values_no_run_can_use(key: str, value: object, says: str) -> None:
    validate(cfg())
    with pytest.raises(ConfigError, match=f"algo.{key}=.*{says.replace('[', '.')}"):
        validate(cfg(**{key: value}))


def test_a_short_zoo_cartpole_run_learns() -> None:
    torch.set_num_threads(1)
    run = run_seed(ZOO_CARTPOLE, EnvConfig(id="CartPole-v1"), 8, 0, 60)
    # a uniformly random policy averages about 22; 15,360 steps of the zoo's PPO reach 100-140
    # over seeds 0-4
    assert run.iterations[0]["return_mean"] < 40
    assert run.iterations[-1]["return_mean"] > 75
    assert run.env_steps == 60 * 8 * 32


def test_the_records_go_into_a_run_log_as_a_runs_do(tmp_path: Path) -> None:
    path = tmp_path / "metrics.mcap"
    with RunLog(path, {"algo": "ppo_rollout"}, "algo: {name: ppo_rollout}\n") as log:
        learner = ppo(Counting(2, limit=3, terminate=True), iterations=3)
        flushed: list[int] = []
        run = train(
            learner, 3, log.write, lambda rec: (log.flush(), flushed.append(rec["iteration"]))
        )
    assert flushed == [0, 1, 2]
    data = read_run(path)
    assert data.iterations["env_steps"].tolist() == [10, 20, 30]
    assert data.iterations["return_mean"].tolist() == [3.0, 3.0, 3.0]
    assert data.episodes["env_steps"].tolist() == run.episodes.env_steps
    assert len(data.episodes) == 2 * 15 // 3  # 15 steps of each sub-env, episodes of 3


@pytest.mark.parametrize(
    ("obs", "rewards", "says"),
    [
        ([[0.0, 1.0], [2.0, 3.0]], [1.0, np.nan], "sub-env 1: reward nan"),
        ([[0.0, np.inf], [2.0, 3.0]], [1.0, 1.0], "sub-env 0: observation inf"),
        ([[0.0, 1.0], [2.0, -1e101]], [1.0, 1.0], "sub-env 1: observation -1e+101"),
        ([[0.0, 1.0], [2.0, 3.0]], [1e101, 1.0], "sub-env 0: reward 1e+101"),
    ],
)
def test_a_step_with_a_bad_value_fails_the_run_naming_it(obs, rewards, says) -> None:
    check_values(np.array([[0.0, 1e100], [-1e100, 5.0]]), np.array([1e100, -1e100]), 7)
    with pytest.raises(RunFault, match=f"^env step 7: bad value in {re.escape(says)}"):
        check_values(np.array(obs), np.array(rewards), 7)
