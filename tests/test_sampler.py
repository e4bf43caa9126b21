"""Whole-episode batches, checked by replaying the env."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch

from hrl_trpo.config import EnvConfig
from hrl_trpo.core.policies import Actor, GaussianMLP, LinearSoftmax
from hrl_trpo.envs.sampler import VALUE_LIMIT, Sampler, fault, sample_episodes
from hrl_trpo.envs.vector import GymVector, make_vector_env
from hrl_trpo.shared import Episodes, concat_episodes

CARTPOLE_V0_LIMIT = 200


def noisy_balancer(rng: np.random.Generator, noise: float = 0.3) -> Actor:
    """Pushes towards the pole's fall, random with probability ``noise``: CartPole-v0 episodes
    then both fail early (terminated) and reach the 200-step limit (truncated)."""

    def act(obs: np.ndarray) -> np.ndarray:
        if rng.random() < noise:
            return rng.integers(2)
        return np.int64(obs[2] + obs[3] > 0)

    return act


def test_batch_is_whole_cartpole_episodes(make_cartpole) -> None:
    env = make_cartpole(0)
    batch = sample_episodes(env, noisy_balancer(np.random.default_rng(0)), 3000)
    n = batch.steps
    assert n == batch.lengths.sum() == len(batch.obs) == len(batch.actions) == len(batch.rewards)
    assert batch.obs.shape == (n, 4) and batch.obs.dtype == np.float64
    assert len(batch.terminated) == len(batch.lengths)
    assert n >= 3000 > n - batch.lengths[-1], "stops at the first episode end past min_steps"
    assert batch.lengths.min() >= 1 and batch.lengths.max() <= CARTPOLE_V0_LIMIT
    truncated = ~batch.terminated
    assert truncated.any() and batch.terminated.any(), "the batch must hold both kinds of end"
    assert (batch.lengths[truncated] == CARTPOLE_V0_LIMIT).all()
    assert (batch.terminated[batch.lengths < CARTPOLE_V0_LIMIT]).all()
    np.testing.assert_array_equal(batch.rewards, np.ones(n))


def test_episode_ends_are_where_the_env_ends_them(make_cartpole) -> None:
    """Replaying the recorded actions in an identically seeded env reproduces every observation,
    and the env reports an end exactly at each episode's last sample."""
    batch = sample_episodes(make_cartpole(3), noisy_balancer(np.random.default_rng(3)), 2000)
    replay = make_cartpole(3)
    start = 0
    for length, terminated in zip(batch.lengths, batch.terminated, strict=True):
        obs, _ = replay.reset()
        for t in range(start, start + length):
            np.testing.assert_array_equal(np.asarray(obs, dtype=np.float64), batch.obs[t])
            obs, reward, term, trunc, _ = replay.step(batch.actions[t])
            assert reward == batch.rewards[t]
            last = t == start + length - 1
            assert (term or trunc) == last
            if last:
                assert term == terminated
        start += length


def test_zero_init_softmax_batch_on_cartpole(make_cartpole) -> None:
    policy = LinearSoftmax(obs_dim=4, n_actions=2)
    theta = policy.init_params(torch.Generator().manual_seed(0))
    batch = sample_episodes(make_cartpole(1), policy.actor(theta, np.random.default_rng(1)), 500)
    assert batch.actions.dtype == np.int64 and set(np.unique(batch.actions)) == {0, 1}
    assert batch.steps >= 500 and batch.terminated.all()


@pytest.mark.parametrize(("min_steps", "episodes"), [(199, 1), (200, 1), (201, 2), (400, 2)])
def test_continuous_actions_on_pendulum(min_steps: int, episodes: int) -> None:
    """Pendulum's episodes are exactly 200 steps: a quota met exactly stops the batch."""
    env = gym.make("Pendulum-v1", disable_env_checker=True)
    env.reset(seed=0)
    policy = GaussianMLP(obs_dim=3, act_dim=1, hidden_units=4)
    theta = policy.init_params(torch.Generator().manual_seed(0))
    batch = sample_episodes(env, policy.actor(theta, np.random.default_rng(0)), min_steps)
    env.close()
    np.testing.assert_array_equal(batch.lengths, [200] * episodes)
    assert not batch.terminated.any()
    assert batch.actions.shape == (200 * episodes, 1) and batch.actions.dtype == np.float64
    assert (batch.rewards <= 0).all()


def test_seeded_env_and_rng_give_identical_batches(make_cartpole) -> None:
    def batch(env_seed: int, rng_seed: int) -> Episodes:
        act = noisy_balancer(np.random.default_rng(rng_seed))
        return sample_episodes(make_cartpole(env_seed), act, 1500)

    first, second = batch(5, 6), batch(5, 6)
    for field in ("obs", "actions", "rewards", "lengths", "terminated"):
        np.testing.assert_array_equal(getattr(first, field), getattr(second, field))
    assert not np.array_equal(first.obs, batch(5, 7).obs)
    assert not np.array_equal(first.obs, batch(8, 6).obs)


def test_episode_returns_and_timesteps() -> None:
    rng = np.random.default_rng(1)
    lengths = np.array([3, 1, 4, 2])
    n = int(lengths.sum())
    rewards = rng.normal(size=n)
    batch = Episodes(
        obs=np.zeros((n, 2)),
        actions=np.zeros(n, dtype=np.int64),
        rewards=rewards,
        lengths=lengths,
        terminated=np.array([True, True, False, True]),
    )
    assert batch.steps == 10
    expected = [rewards[0:3].sum(), rewards[3], rewards[4:8].sum(), rewards[8:10].sum()]
    np.testing.assert_allclose(batch.returns, expected, rtol=1e-12)
    np.testing.assert_array_equal(batch.timesteps, [0, 1, 2, 0, 0, 1, 2, 3, 0, 1])


def test_empty_episodes_have_empty_summaries() -> None:
    empty = Episodes(
        obs=np.zeros((0, 2)),
        actions=np.zeros(0, dtype=np.int64),
        rewards=np.zeros(0),
        lengths=np.zeros(0, dtype=np.int64),
        terminated=np.zeros(0, dtype=bool),
    )
    assert empty.steps == 0
    assert empty.returns.shape == (0,) and empty.timesteps.shape == (0,)


def play_episodes(venv, act, min_steps: int) -> list[Episodes]:
    """One run's episodes on all of ``venv``'s sub-envs, as the sampler yields them."""
    return [episode for _, episode in Sampler(venv, [act], min_steps)]


def batch_of(venv, act, min_steps: int) -> Episodes:
    return concat_episodes(play_episodes(venv, act, min_steps))


def in_turn(env: gym.Env, act: Actor, min_steps: int) -> Episodes:
    """The reference: whole episodes of one env played in turn, step by step, until they hold
    ``min_steps`` steps."""
    obs_buf, act_buf, rew_buf, lengths, terminated = [], [], [], [], []
    while len(rew_buf) < min_steps:
        obs, _ = env.reset()
        term = trunc = False
        start = len(rew_buf)
        while not (term or trunc):
            obs = np.asarray(obs, dtype=np.float64)
            action = act(obs)
            obs_buf.append(obs)
            act_buf.append(action)
            obs, reward, term, trunc, _ = env.step(action)
            rew_buf.append(float(reward))
        lengths.append(len(rew_buf) - start)
        terminated.append(bool(term))
    return Episodes(np.stack(obs_buf), np.stack(act_buf), np.asarray(rew_buf),
                    np.asarray(lengths), np.asarray(terminated))  # fmt: skip


@pytest.mark.parametrize("env_id", ["CartPole-v0", "Pendulum-v1"])
def test_one_sub_env_plays_what_one_env_plays(make_cartpole, env_id: str) -> None:
    """One gymnasium sub-env gives the batch one env played in turn gives, bit for bit: played
    alone (the env's and the actor's one-state calls, as ``sample_episodes`` plays) and beside
    a run that plays nothing (the vector env's step with the batch actor)."""

    def make() -> gym.Env:
        env = make_cartpole(4) if env_id == "CartPole-v0" else gym.make(env_id)
        if env_id != "CartPole-v0":
            env.reset(seed=4)
        return env

    policy = LinearSoftmax(4, 2) if env_id == "CartPole-v0" else GaussianMLP(3, 1)
    theta = policy.init_params(torch.Generator().manual_seed(0)) + 0.3
    want = in_turn(make(), policy.actor(theta, np.random.default_rng(9)), 1000)
    alone = sample_episodes(make(), policy.actor(theta, np.random.default_rng(9)), 1000)
    act = policy.batch_actor(theta, np.random.default_rng(9))
    idle = policy.batch_actor(theta, np.random.default_rng(0))
    sampler = Sampler(GymVector([make(), make()]), [act, idle], [1000, 0], np.array([0, 1]))
    beside = concat_episodes([episode for _, episode in sampler])
    for got in (alone, beside):
        for name in ("obs", "actions", "rewards", "lengths", "terminated"):
            np.testing.assert_array_equal(getattr(got, name), getattr(want, name))
            assert getattr(got, name).dtype == getattr(want, name).dtype


class ScriptedLengths:
    """A vector env whose k-th episode started (over all sub-envs) lasts ``lengths[k]`` steps and
    then terminates; the observation is ``[k, t]``. Counts every step it is asked for."""

    def __init__(
        self, num_envs: int, lengths: list[int], bad: frozenset[int] = frozenset()
    ) -> None:
        self.num_envs, self.lengths, self.bad = num_envs, lengths, bad
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (2,))
        self.action_space = gym.spaces.Discrete(2)
        self.episode = np.full(num_envs, -1)
        self.t = np.zeros(num_envs, dtype=np.int64)
        self.started = self.steps = 0

    def reset(self, i: int) -> np.ndarray:
        self.episode[i], self.t[i] = self.started, 0
        self.started += 1
        return np.array([self.episode[i], 0.0])

    def step(self, idx: np.ndarray, actions: np.ndarray):
        self.steps += len(idx)
        self.t[idx] += 1
        ends = self.t[idx] >= np.array(self.lengths)[self.episode[idx]]
        obs = np.stack([self.episode[idx], self.t[idx]], 1).astype(float)
        reward = np.where(np.isin(self.episode[idx], list(self.bad)), np.nan, 1.0)
        return obs, reward, ends, np.zeros(len(idx), bool)


@pytest.mark.parametrize("num_envs", [1, 3, 8])
def test_the_batch_is_the_first_episodes_by_start_order(num_envs: int) -> None:
    """Whatever order the sub-envs finish in, the batch is episodes 0..E-1 in start order, E the
    first count that reaches the quota, each whole: the batch one env playing in turn gives."""
    rng = np.random.default_rng(num_envs)
    lengths = [int(n) for n in rng.integers(1, 60, size=200)]
    min_steps = 700
    venv = ScriptedLengths(num_envs, lengths)
    episodes = list(play_episodes(venv, lambda obs: np.zeros(len(obs), np.int64), min_steps))
    e = int(np.searchsorted(np.cumsum(lengths), min_steps)) + 1
    assert [ep.steps for ep in episodes] == lengths[:e]
    assert [int(ep.obs[0, 0]) for ep in episodes] == list(range(e))  # start order
    for ep in episodes:
        np.testing.assert_array_equal(ep.obs[:, 1], np.arange(ep.steps))  # from its first step
        assert ep.terminated.all()
    wasted = venv.steps - sum(lengths[:e])
    assert 0 <= wasted <= (num_envs - 1) * max(lengths)
    if num_envs == 1:
        assert wasted == 0


def test_sub_envs_fill_the_batch_with_whole_episodes() -> None:
    """Eight CartPole-v0 sub-envs: at least the quota, every episode ends where the env ended it
    (terminated, or the 200-step limit), and the same seeds give the same batch."""
    cfg = EnvConfig(id="CartPole-v0")

    def batch(seed: int) -> Episodes:
        venv = make_vector_env(cfg, list(range(seed, seed + 8)))
        policy = LinearSoftmax(4, 2)
        theta = torch.tensor([0.0, 0.0, 0.0, 0.0, -4.0, 4.0, -4.0, 4.0, 0.0, 0.0]).double()
        return batch_of(venv, policy.batch_actor(theta, np.random.default_rng(seed)), 3000)

    first = batch(0)
    assert first.actions.dtype == np.int64 and first.obs.dtype == np.float64
    assert 3000 <= first.steps < 3000 + first.lengths[-1]
    ends = np.cumsum(first.lengths) - 1
    assert (first.terminated | (first.lengths == CARTPOLE_V0_LIMIT)).all()
    assert (np.abs(first.obs[ends, 2]) < 0.21).all()  # the last observed state is inside
    assert first.terminated.any() and (first.lengths == CARTPOLE_V0_LIMIT).any()
    np.testing.assert_array_equal(batch(0).obs, first.obs)
    assert not np.array_equal(batch(1).obs[:10], first.obs[:10])


def softmax_runs(env_id: str, runs: int) -> tuple[LinearSoftmax, list[torch.Tensor]]:
    """A linear-softmax policy for CartPole or Acrobot and ``runs`` random parameter vectors,
    run ``r``'s drawn with seed ``r``."""
    obs_dim, n_actions = (4, 2) if env_id.startswith("CartPole") else (6, 3)
    policy = LinearSoftmax(obs_dim, n_actions)
    thetas = [
        torch.randn(policy.num_params, generator=torch.Generator().manual_seed(r)).double()
        for r in range(runs)
    ]
    return policy, thetas


@pytest.mark.parametrize(
    ("env_id", "per_run"), [("CartPole-v1", 1), ("Acrobot-v1", 1), ("CartPole-v0", 3)]
)
def test_runs_played_together_play_what_they_play_alone(env_id: str, per_run: int) -> None:
    """Five runs (own seeds, own policies, own noise) in one vector env give, run by run, the
    batches each gives alone, bit for bit: a run whose batch is complete waits without
    playing. Three iterations, so the waiting shows in the next batch."""
    cfg = EnvConfig(id=env_id)
    policy, thetas = softmax_runs(env_id, 5)
    seeds = [[10 * r + i for i in range(per_run)] for r in range(5)]

    def alone(r: int) -> list[Episodes]:
        venv, rng = make_vector_env(cfg, seeds[r]), np.random.default_rng(r)
        return [batch_of(venv, policy.batch_actor(thetas[r], rng), 700) for _ in range(3)]

    venv = make_vector_env(cfg, [s for run in seeds for s in run])
    owner = np.repeat(np.arange(5), per_run)
    rngs = [np.random.default_rng(r) for r in range(5)]
    together: list[list[Episodes]] = [[] for _ in range(5)]
    for _ in range(3):
        acts = [policy.batch_actor(thetas[r], rngs[r]) for r in range(5)]
        parts: list[list[Episodes]] = [[] for _ in range(5)]
        for r, episode in Sampler(venv, acts, 700, owner):
            parts[r].append(episode)
        for r in range(5):
            together[r].append(concat_episodes(parts[r]))
    for r in range(5):
        for got, want in zip(together[r], alone(r), strict=True):
            for name in ("obs", "actions", "rewards", "lengths", "terminated"):
                np.testing.assert_array_equal(getattr(got, name), getattr(want, name))
    assert len({len(b.lengths) for run in together for b in run}) > 1  # batches differ in size


@pytest.mark.parametrize(
    ("lengths", "batch", "steps"),
    [
        # ep3 becomes unneeded when ep0 + ep1 (running, at 5) + ep2 reach 10: dropped then, with
        # 3 steps played (and ep4, started at 9 steps, after 1): 21 env steps in all
        ([2, 12, 3, 20, 20], [2, 12], 21),
        # the quota is hit exactly by ep0 + ep1: ep2, finished earlier, is not in the batch
        ([5, 5, 1, 30, 30], [5, 5], 15),
    ],
)
def test_unneeded_episodes_stop_as_soon_as_they_are(lengths, batch, steps) -> None:
    """Three sub-envs, quota 10, scripted episode lengths: the batch and the exact number of
    steps played (a dropped episode plays no step after the one that made it unneeded)."""
    venv = ScriptedLengths(3, lengths)
    episodes = list(play_episodes(venv, lambda obs: np.zeros(len(obs), np.int64), 10))
    assert [e.steps for e in episodes] == batch
    assert venv.steps == steps


def test_gymnasium_sub_envs_all_play() -> None:
    """Two gymnasium sub-envs (Pendulum has no array backend) both play: the batch's first two
    episodes start where the two seeded envs start."""
    venv = GymVector.make(EnvConfig(id="Pendulum-v1"), [3, 4])
    starts = [gym.make("Pendulum-v1") for _ in range(2)]
    for env, seed in zip(starts, [3, 4], strict=True):
        env.reset(seed=seed)
    first = [np.asarray(env.reset()[0], dtype=np.float64) for env in starts]
    policy = GaussianMLP(3, 1)
    theta = policy.init_params(torch.Generator().manual_seed(0))
    episodes = list(play_episodes(venv, policy.batch_actor(theta, np.random.default_rng(0)), 300))
    assert [e.steps for e in episodes] == [200, 200]
    for episode, start in zip(episodes, first, strict=True):
        np.testing.assert_array_equal(episode.obs[0], start)


def test_fault_names_the_first_bad_value_and_its_step() -> None:
    def episode(rewards, obs) -> Episodes:
        n = len(rewards)
        return Episodes(np.asarray(obs, float), np.zeros(n), np.asarray(rewards, float),
                        np.array([n]), np.array([True]))  # fmt: skip

    ok = [[0.0, 1.0]] * 3
    assert fault(episode([1.0, -VALUE_LIMIT, VALUE_LIMIT], ok)) is None
    assert fault(episode([1.0, np.nan, np.inf], ok)) == "reward nan at step 1"
    assert fault(episode([1.0, 1.0, -1e101], ok)) == "reward -1e+101 at step 2"
    obs = [[0.0, 1.0], [0.0, 2.0], [np.inf, np.nan]]
    assert fault(episode([1.0, 1.0, 1.0], obs)) == "observation inf at step 2"
    assert fault(episode([np.nan, 1.0, 1.0], obs)) == "reward nan at step 0"  # rewards first


@pytest.mark.parametrize("num_envs", [1, 3, 8])
def test_faulty_episodes_are_yielded_but_fill_no_part_of_the_batch(num_envs: int) -> None:
    """The good episodes, in start order, reach the quota and would not without the last: the
    first good episodes, each whole, as with one env (an episode paused as unneeded plays on
    when a predecessor turns out faulty)."""
    rng = np.random.default_rng(num_envs)
    lengths = [int(n) for n in rng.integers(1, 60, size=200)]
    bad = frozenset(int(k) for k in rng.choice(40, size=8, replace=False))
    venv = ScriptedLengths(num_envs, lengths, bad)
    episodes = list(play_episodes(venv, lambda obs: np.zeros(len(obs), np.int64), 700))
    numbers = [int(ep.obs[0, 0]) for ep in episodes]
    good = [k for k in range(200) if k not in bad]
    e = int(np.searchsorted(np.cumsum([lengths[k] for k in good]), 700)) + 1
    kept = [k for k in numbers if k not in bad]
    assert numbers == sorted(numbers) and len(kept) < len(numbers)
    assert sum(lengths[k] for k in kept) >= 700 > sum(lengths[k] for k in kept[:-1])
    assert kept == good[:e] and numbers == list(range(numbers[-1] + 1))
    assert all(fault(ep) is not None for ep in episodes if int(ep.obs[0, 0]) in bad)
    for ep in episodes:
        np.testing.assert_array_equal(ep.obs[:, 1], np.arange(ep.steps))  # whole, in order
    sampler = Sampler(
        ScriptedLengths(num_envs, lengths, bad), [lambda obs: np.zeros(len(obs), np.int64)], 700
    )
    stretched = [(ep, why) for ready in sampler.stretches() for _, ep, why in ready]
    assert [int(ep.obs[0, 0]) for ep, _ in stretched] == numbers
    assert all(why == fault(ep) for ep, why in stretched)  # each with its reason, or None
    assert sum(why is not None for _, why in stretched) == len(numbers) - len(kept)


def test_a_paused_episode_plays_on_when_a_predecessor_turns_out_faulty() -> None:
    """Three sub-envs, quota 10, ep0 faulty: ep3 (at 2 steps, when ep0 + ep1 + ep2 reach 10)
    and ep1 (at 10, when ep0 reaches 10) are paused; ep0 turns out faulty at 12, so ep1 is
    needed after all and plays its last 2 steps (ep3 is still not needed): the batch one env
    gives, ep0 and ep1, in 12 + 12 + 2 + 2 env steps."""
    venv = ScriptedLengths(3, [12, 12, 2, 2, 30, 30], frozenset({0}))
    episodes = list(play_episodes(venv, lambda obs: np.zeros(len(obs), np.int64), 10))
    assert [int(ep.obs[0, 0]) for ep in episodes] == [0, 1]
    assert fault(episodes[0]) is not None and fault(episodes[1]) is None
    np.testing.assert_array_equal(episodes[1].obs[:, 1], np.arange(12))
    assert venv.steps == 28


def test_faulty_episodes_leave_no_bias_towards_short_ones() -> None:
    """Eight sub-envs, episodes of 2 or 12 steps (equally likely), 30% faulty, quota 20, 400
    batches. Whether a good episode is in the batch depends only on the ones before it, so each
    one in it is long with probability 1/2: over all batches the long ones are N/2 give or take
    a standard error of sqrt(N)/2 (N: the good episodes in them), here 725 of 1425, 0.7 above;
    the bound is 4. Dropping a running (long) episode as unneeded and going past it when a
    predecessor turns out faulty, while a finished (short) later one stays, gave 638 of 1687,
    10.0 below."""
    rng = np.random.default_rng(27)
    act = lambda obs: np.zeros(len(obs), np.int64)  # noqa: E731
    long = good = 0
    for _ in range(400):
        lengths = rng.choice([2, 12], size=100).tolist()
        bad = frozenset(np.flatnonzero(rng.random(100) < 0.3).tolist())
        kept = [ep.steps for ep in play_episodes(ScriptedLengths(8, lengths, bad), act, 20)
                if fault(ep) is None]  # fmt: skip
        long, good = long + kept.count(12), good + len(kept)
    z = (long - good / 2) / (math.sqrt(good) / 2)
    assert abs(z) < 4, f"{long} of {good} good episodes are long: {z:+.1f} standard errors"


def test_a_stopped_run_plays_no_more_at_once() -> None:
    """Run 0 stopped after its first episode: it yields no other (its second, which ended at
    the same step, included), and run 1 plays its quota."""
    venv = ScriptedLengths(4, [7] * 100)
    act = lambda obs: np.zeros(len(obs), np.int64)  # noqa: E731
    sampler = Sampler(venv, [act, act], 50, np.array([0, 0, 1, 1]))
    seen = {0: 0, 1: 0}
    for r, episode in sampler:
        seen[r] += episode.steps
        sampler.stop(0)  # run 0 fails after its first episode
    assert seen == {0: 7, 1: 56}


def test_a_run_that_counts_episodes_plays_on_one_sub_env() -> None:
    act = lambda obs: np.zeros(len(obs), np.int64)  # noqa: E731
    with pytest.raises(ValueError, match="one sub-env"):
        Sampler(ScriptedLengths(2, [7] * 10), [act], 3, count_episodes=[True])
    sampler = Sampler(ScriptedLengths(1, [7, 3, 9, 4]), [act], 3, count_episodes=[True])
    assert [episode.steps for _, episode in sampler] == [7, 3, 9]


@pytest.mark.parametrize(
    ("env_id", "per_run", "block"),
    [
        ("CartPole-v0", 1, 1024),
        ("CartPole-v1", 3, 16),
        ("Acrobot-v1", 1, 16),
        ("Acrobot-v1", 2, 1024),
    ],
)
def test_the_compiled_loop_plays_the_steps_played_here(
    env_id: str, per_run: int, block: int
) -> None:
    """Gumbel actors on CartPole or Acrobot play stretches of steps in one compiled call: four
    runs (one with NaN weights, whose actions are numpy argmax's first NaN), three iterations,
    per-run quotas, a run stopped mid-batch, noise blocks of 16 rows (refilled every few steps)
    or 1024, give the episodes, in the order yielded, and the env's and generators' states that
    the sampler's own steps give (``fused=False``), bit for bit; most steps are compiled ones."""
    cfg = EnvConfig(id=env_id)
    policy, thetas = softmax_runs(env_id, 4)
    thetas[3][1] = math.nan
    owner = np.repeat(np.arange(4), per_run)

    def play(fused: bool) -> tuple[list, list, list, int, int]:
        venv = make_vector_env(cfg, list(range(4 * per_run)))
        compiled = [0, 0]
        if fused:
            inner = venv.play

            def counting(*args, **kwargs):
                taken, terminated, truncated = inner(*args, **kwargs)
                compiled[0] += 1
                compiled[1] += taken * len(args[0])
                return taken, terminated, truncated

            venv.play = counting
        rngs = [np.random.default_rng(r) for r in range(4)]
        yielded, steps = [], 0
        for it in range(3):
            acts = [policy.batch_actor(thetas[r], rngs[r], block) for r in range(4)]
            sampler = Sampler(venv, acts, [300, 500, 800, 200], owner, fused=fused)
            for r, episode in sampler:
                yielded.append((r, episode))
                steps += episode.steps
                if r == 2 and it == 1:
                    sampler.stop(2)
        rng_states = [rng.bit_generator.state for rng in rngs]
        env_state = [venv.state.copy(), venv.elapsed.copy(), venv.rng_states(range(4 * per_run))]
        return yielded, rng_states, env_state, steps, compiled[1]

    want, want_rngs, want_env, steps, _ = play(fused=False)
    got, got_rngs, got_env, _, compiled = play(fused=True)
    assert [r for r, _ in got] == [r for r, _ in want]
    for (_, g), (_, e) in zip(got, want, strict=True):
        for name in ("obs", "actions", "rewards", "lengths", "terminated"):
            np.testing.assert_array_equal(getattr(g, name), getattr(e, name))
            assert getattr(g, name).dtype == getattr(e, name).dtype
    assert got_rngs == want_rngs
    np.testing.assert_array_equal(got_env[0], want_env[0])
    np.testing.assert_array_equal(got_env[1], want_env[1])
    assert got_env[2] == want_env[2]
    assert compiled > steps / 2
    assert {int(e.actions[0]) for r, e in want if r == 3} == {1}  # NaN weights: the first NaN
