"""hrl_trpo.core.rollout: GAE with bootstrapping against a hand computation, the schedules, the
running statistics and the normaliser against sb3's formulas, the actor-critic's initial
weights and its numpy twin, and the PPO loss on a batch worked by hand. Where the optional
``bench`` extra is installed, GAE, the running statistics and the normaliser are also checked
against Stable-Baselines3's own code."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch

from hrl_trpo import config
from hrl_trpo.core import rollout as ro
from hrl_trpo.core.rollout import (
    ActorCritic,
    Normaliser,
    RunningMeanStd,
    act,
    gae,
    ppo_loss,
    scheduled,
)

G, LAM = 0.9, 0.8


def two_envs() -> dict[str, np.ndarray]:
    """3 steps of 2 envs: env 0 plays one episode throughout; env 1's episode ends at step 1
    (step 2 starts the next) and its last step ends one too."""
    return {
        "rewards": np.array([[1.0, 2.0], [0.5, 1.0], [2.0, 3.0]]),
        "values": np.array([[0.3, 0.1], [0.2, 0.4], [0.6, 0.7]]),
        "episode_starts": np.array([[0.0, 1.0], [0.0, 0.0], [0.0, 1.0]]),
        "last_values": np.array([1.5, 9.0]),
        "last_dones": np.array([False, True]),
    }


def test_gae_matches_a_hand_computation_with_bootstrap_and_episode_ends() -> None:
    adv, ret = gae(**two_envs(), gamma=G, lam=LAM)
    # env 0: delta_t = r_t + G V_{t+1} - V_t, with V_3 = last value 1.5 (bootstrap)
    d0 = [1.0 + G * 0.2 - 0.3, 0.5 + G * 0.6 - 0.2, 2.0 + G * 1.5 - 0.6]
    a0 = [d0[0] + G * LAM * (d0[1] + G * LAM * d0[2]), d0[1] + G * LAM * d0[2], d0[2]]
    # env 1: step 1 ends an episode (no V of the next state), so does step 2 (last_dones)
    d1 = [2.0 + G * 0.4 - 0.1, 1.0 - 0.4, 3.0 - 0.7]
    a1 = [d1[0] + G * LAM * d1[1], d1[1], d1[2]]
    np.testing.assert_allclose(adv, np.array([a0, a1]).T, rtol=1e-12)
    np.testing.assert_allclose(ret, adv + two_envs()["values"], rtol=1e-12)


def test_gae_at_lambda_1_is_the_discounted_return_plus_the_bootstrap() -> None:
    rng = np.random.default_rng(0)
    r, v = rng.normal(size=(6, 3)), rng.normal(size=(6, 3))
    last = rng.normal(size=3)
    _, ret = gae(r, v, np.zeros((6, 3)), last, np.zeros(3, bool), gamma=G, lam=1.0)
    expected = sum(G**k * r[k] for k in range(6)) + G**6 * last
    np.testing.assert_allclose(ret[0], expected, rtol=1e-12)


def test_gae_matches_sb3s_rollout_buffer() -> None:
    buffers = pytest.importorskip("stable_baselines3.common.buffers")
    case = two_envs()
    buf = buffers.RolloutBuffer(
        3, gym.spaces.Box(-1, 1, (1,)), gym.spaces.Discrete(2), gamma=G, gae_lambda=LAM, n_envs=2
    )
    for t in range(3):
        values = torch.tensor(case["values"][t])
        buf.add(np.zeros((2, 1)), np.zeros((2, 1)), case["rewards"][t],
                case["episode_starts"][t], values, torch.zeros(2))  # fmt: skip
    buf.compute_returns_and_advantage(torch.tensor(case["last_values"]), case["last_dones"])
    adv, ret = gae(**case, gamma=G, lam=LAM)
    np.testing.assert_allclose(buf.advantages, adv, rtol=1e-6)
    np.testing.assert_allclose(buf.returns, ret, rtol=1e-6)


def test_schedules_are_constant_or_linear_in_the_progress_remaining() -> None:
    assert scheduled("constant", 0.2, 0.3) == 0.2
    assert scheduled("linear", 1e-3, 1.0) == 1e-3
    assert scheduled("linear", 1e-3, 0.25) == pytest.approx(2.5e-4)
    assert scheduled("linear", 0.2, 0.0) == 0.0
    with pytest.raises(ValueError, match="cosine"):
        scheduled("cosine", 0.2, 0.5)
    assert ro.SCHEDULES == config.SCHEDULES


def test_running_statistics_are_those_of_all_the_data_and_the_prior() -> None:
    rng = np.random.default_rng(1)
    parts = [rng.normal(3.0, 2.0, size=(n, 2)) for n in (5, 1, 17)]
    rms = RunningMeanStd((2,))
    for part in parts:
        rms.update(part)
    x, eps = np.concatenate(parts), ro.RMS_EPSILON
    n = len(x)
    # pooling the prior (mean 0, var 1, weight eps) with the data's moments
    mean = n * x.mean(axis=0) / (n + eps)
    var = (eps * 1.0 + n * x.var(axis=0) + x.mean(axis=0) ** 2 * eps * n / (n + eps)) / (n + eps)
    np.testing.assert_allclose(rms.mean, mean, rtol=1e-12)
    np.testing.assert_allclose(rms.var, var, rtol=1e-12)
    assert rms.count == pytest.approx(n + eps)


def test_running_statistics_match_sb3s() -> None:
    sb3 = pytest.importorskip("stable_baselines3.common.running_mean_std")
    rng = np.random.default_rng(2)
    ours, theirs = RunningMeanStd((3,)), sb3.RunningMeanStd(shape=(3,))
    for n in (1, 4, 9):
        batch = rng.normal(size=(n, 3))
        ours.update(batch)
        theirs.update(batch)
    np.testing.assert_allclose(ours.mean, theirs.mean, rtol=1e-12)
    np.testing.assert_allclose(ours.var, theirs.var, rtol=1e-12)


def test_rewards_are_scaled_by_the_running_std_of_the_discounted_return() -> None:
    norm = Normaliser(1, 2, gamma=0.5, obs=False, reward=True)
    r1, r2 = np.array([1.0, 2.0]), np.array([4.0, -1.0])
    out1 = norm.reward(r1, np.array([False, True]))  # env 1's episode ends: its R restarts
    ret = RunningMeanStd()
    ret.update(r1)
    np.testing.assert_allclose(out1, r1 / np.sqrt(ret.var + ro.NORM_EPSILON))
    out2 = norm.reward(r2, np.array([False, False]))
    ret.update(np.array([0.5 * 1.0 + 4.0, -1.0]))
    np.testing.assert_allclose(out2, r2 / np.sqrt(ret.var + ro.NORM_EPSILON))
    calm = Normaliser(1, 2, gamma=0.5, obs=False, reward=True)
    for _ in range(200):  # returns near 0.01: their std is tiny, a reward of 1000 far off it
        calm.reward(np.full(2, 0.01), np.ones(2, bool))
    spike = calm.reward(np.array([1e3, -1e3]), np.ones(2, bool))
    np.testing.assert_array_equal(spike, [ro.NORM_CLIP, -ro.NORM_CLIP])


def test_observations_are_standardised_by_their_running_statistics_then_clipped() -> None:
    norm = Normaliser(2, 3, gamma=0.99, obs=True, reward=False)
    batch = np.array([[1.0, 10.0], [2.0, 20.0], [3.0, 30.0]])
    out = norm.observe(batch)
    rms = RunningMeanStd((2,))
    rms.update(batch)
    np.testing.assert_allclose(out, (batch - rms.mean) / np.sqrt(rms.var + ro.NORM_EPSILON))
    far = norm.obs(np.array([[1e9, -1e9]]))
    np.testing.assert_array_equal(far, [[ro.NORM_CLIP, -ro.NORM_CLIP]])
    assert norm.obs_rms.count == pytest.approx(3 + ro.RMS_EPSILON)  # obs() left it alone
    off = Normaliser(2, 3, gamma=0.99, obs=False, reward=False)
    rewards = batch[:, 0]
    assert off.observe(batch) is batch and off.reward(rewards, np.zeros(3, bool)) is rewards


def net(hidden: list[int] = [64, 64], seed: int = 0) -> ActorCritic:  # noqa: B006
    return ActorCritic(4, 3, hidden, torch.Generator().manual_seed(seed))


def test_initial_weights_are_orthogonal_with_sb3s_gains() -> None:
    w = [p.detach().double() for p in net().weights]
    first, stack, logits, value = w[0], w[2], w[4], w[6]
    for block in (first[:, :64], first[:, 64:]):  # 4 -> 64: orthonormal rows, times sqrt 2
        np.testing.assert_allclose(block @ block.T, 2 * np.eye(4), atol=1e-5)
    for square in stack[0]:
        np.testing.assert_allclose(square.T @ square, 2 * np.eye(64), atol=1e-4)
    np.testing.assert_allclose(logits.T @ logits, 1e-4 * np.eye(3), atol=1e-9)
    assert float(value.norm()) == pytest.approx(1.0, rel=1e-5)
    assert all(float(b.abs().max()) == 0 for b in (w[1], w[3], w[5], w[7]))
    assert not torch.equal(first[:, :64], first[:, 64:])  # two networks, not one copied
    assert not torch.equal(w[0], next(iter(net(seed=1).weights)).detach().double())


@pytest.mark.parametrize("hidden", [[64, 64], [8], [5, 5, 5], []])
def test_the_numpy_forward_is_the_torch_forward(hidden: list[int]) -> None:
    model = net(hidden)
    for p in model.weights:  # biases off zero, so they are tested too
        p.data += 0.1 * torch.randn(p.shape, generator=torch.Generator().manual_seed(3))
    obs = np.random.default_rng(4).normal(size=(7, 4))
    logp, v = model(torch.as_tensor(obs, dtype=torch.float32))
    np_logp, np_v = act(model.arrays(), model.depth, obs)
    np.testing.assert_allclose(np_logp, logp.detach().numpy(), atol=1e-5)
    np.testing.assert_allclose(np_v, v.detach().numpy(), atol=1e-5)
    np.testing.assert_allclose(np.exp(np_logp).sum(axis=1), 1.0, rtol=1e-6)


def test_ppo_loss_clips_the_ratio_and_adds_half_the_value_error() -> None:
    model = net()
    obs, actions = torch.randn(2, 4), torch.tensor([0, 2])
    logp_all, values = model(obs)
    logp = logp_all.gather(1, actions[:, None])[:, 0].detach()
    ratios = torch.tensor([1.5, 0.5])  # old probabilities such that r = 1.5 and 0.5
    adv, returns = torch.tensor([1.0, -1.0]), torch.tensor([0.3, -0.2])
    batch = (obs, actions, logp - torch.log(ratios), adv, returns)
    loss, terms = ppo_loss(model, batch, 0.2, 0.0, 0.5, normalise=False)
    # min(1.5 * 1, 1.2 * 1) = 1.2; min(0.5 * -1, 0.8 * -1) = -0.8
    value_loss = float(torch.mean((returns - values.detach()) ** 2))
    assert loss.item() == pytest.approx(-(1.2 - 0.8) / 2 + 0.5 * value_loss, rel=1e-5)
    assert terms[0].item() == pytest.approx(-0.2, rel=1e-5)
    assert terms[4].item() == 1.0  # both ratios outside [0.8, 1.2]
    kl = float(torch.mean(ratios - 1 - torch.log(ratios)))
    assert terms[3].item() == pytest.approx(kl, rel=1e-4)
    loss.backward()
    first = next(iter(model.weights))
    assert first.grad is not None and float(first.grad[:, :64].abs().max()) == 0  # all clipped


def test_advantages_are_standardised_with_the_sample_std() -> None:
    model = net()
    obs, actions = torch.randn(3, 4), torch.tensor([0, 1, 2])
    logp = model(obs)[0].gather(1, actions[:, None])[:, 0].detach()
    ratios = torch.tensor([1.1, 1.0, 1.0])
    adv = torch.tensor([1.0, 2.0, 3.0])  # sample std 1: (-1, 0, 1); population std: -+1.22
    batch = (obs, actions, logp - torch.log(ratios), adv, torch.zeros(3))
    _, terms = ppo_loss(model, batch, 0.2, 0.0, 0.5, normalise=True)
    scaled = -1 / (1 + ro.ADV_EPSILON)
    assert terms[0].item() == pytest.approx(-(1.1 * scaled + 1.0 * -scaled) / 3, rel=1e-5)


def test_the_entropy_bonus_enters_the_loss_only_when_weighted() -> None:
    model = net()
    obs, actions = torch.randn(4, 4), torch.tensor([0, 1, 2, 0])
    logp = model(obs)[0].gather(1, actions[:, None])[:, 0].detach()
    batch = (obs, actions, logp, torch.ones(4), torch.zeros(4))
    plain, terms = ppo_loss(model, batch, 0.2, 0.0, 0.5, normalise=False)
    bonus, _ = ppo_loss(model, batch, 0.2, 0.1, 0.5, normalise=False)
    assert terms[2].item() == pytest.approx(math.log(3), rel=1e-3)  # near-uniform at the start
    assert (plain - bonus).item() == pytest.approx(0.1 * terms[2].item(), rel=1e-5)


class _Noisy(gym.Env):
    """Random observations and rewards (scaled far from 0 and 1), episodes of 3 steps."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (2,))
    action_space = gym.spaces.Discrete(2)

    def __init__(self, seed: int) -> None:
        self.rng, self.t = np.random.default_rng(seed), 0

    def _obs(self) -> np.ndarray:
        return (self.rng.normal(size=2) * [5.0, 0.1] + [3.0, -1.0]).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple:
        self.t = 0
        return self._obs(), {}

    def step(self, action: int) -> tuple:
        self.t += 1
        return self._obs(), float(self.rng.normal(2.0, 3.0)), self.t == 3, False, {}


def test_the_normaliser_matches_sb3s_vec_normalize() -> None:
    vec_env = pytest.importorskip("stable_baselines3.common.vec_env")
    venv = vec_env.VecNormalize(
        vec_env.DummyVecEnv([lambda s=s: _Noisy(s) for s in range(3)]), gamma=0.9
    )
    ours = Normaliser(2, 3, gamma=0.9, obs=True, reward=True)
    first = venv.reset()
    np.testing.assert_allclose(ours.observe(venv.get_original_obs()), first, rtol=1e-5)
    for _ in range(10):
        obs, reward, done, _ = venv.step(np.zeros(3, dtype=np.int64))
        np.testing.assert_allclose(ours.reward(venv.get_original_reward(), done), reward,
                                   rtol=1e-5)  # fmt: skip
        np.testing.assert_allclose(ours.observe(venv.get_original_obs()), obs, rtol=1e-5)
