"""The maths of PPO on fixed-length rollouts, as Stable-Baselines3 computes it (beyond the thesis:
our PPO's external anchor): GAE(lambda) over a ``(steps, envs)`` rollout with the value
of the last state bootstrapped, the linear schedules, the running mean and variance that
normalise observations and rewards (sb3's ``VecNormalize``), sb3's ``MlpPolicy`` actor-critic
for a discrete action space, and its loss.

The PPO of the thesis (eq. 2.15) on whole-episode batches is :mod:`hrl_trpo.core.first_order`;
here the same clipped objective is taken on truncated stretches of episodes, so the advantage
needs a learned value ``V`` and the TD error ``delta_t = r_t + gamma V(s_{t+1}) - V(s_t)``.
The networks are float32, as sb3's are.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from hrl_trpo.core.softmax import log_softmax
from hrl_trpo.lazy import lazy_torch

if TYPE_CHECKING:
    from torch import Tensor

torch = lazy_torch()

SCHEDULES = ("constant", "linear")
"""How a learning rate or a clip range moves over a run: fixed, or linearly to 0 (the zoo's
``lin_<value>``)."""

NORM_CLIP, NORM_EPSILON = 10.0, 1e-8
"""sb3's ``VecNormalize`` defaults: normalised values clipped to +-10, ``var + 1e-8`` under the
square root."""

RMS_EPSILON = 1e-4
"""sb3's ``RunningMeanStd`` starting count (its ``epsilon``): the prior weight of mean 0, var 1."""

ADV_EPSILON = 1e-8
"""Added to a minibatch's advantage std before dividing by it (sb3's PPO)."""


def scheduled(kind: str, initial: float, progress_remaining: float) -> float:
    """The value of a schedule at ``progress_remaining = 1 - steps / total_steps``: ``initial``
    (constant) or ``progress_remaining * initial`` (linear, the zoo's ``SimpleLinearSchedule``)."""
    if kind == "constant":
        return initial
    if kind == "linear":
        return progress_remaining * initial
    raise ValueError(f"schedule {kind!r}: choose one of {', '.join(SCHEDULES)}")


def gae(
    rewards: np.ndarray,
    values: np.ndarray,
    episode_starts: np.ndarray,
    last_values: np.ndarray,
    last_dones: np.ndarray,
    gamma: float,
    lam: float,
) -> tuple[np.ndarray, np.ndarray]:
    """GAE(lambda) advantages and lambda-returns (``A + V``) of a ``(steps, envs)`` rollout,
    as sb3's ``RolloutBuffer.compute_returns_and_advantage``: ``episode_starts[t]`` marks a
    state that began an episode (so ``t - 1`` ended one); ``last_values`` is ``V`` of the state
    after the rollout and ``last_dones`` whether the last step ended an episode. A truncated
    episode's bootstrap ``gamma V(s_T)`` is already in its last reward (the caller adds it).
    The recursion runs over time, every env at once:
    ``A_t = delta_t + gamma lam (1 - done_t) A_{t+1}``."""
    steps = len(rewards)
    advantages = np.zeros_like(values)
    next_values, next_live = last_values, 1.0 - last_dones.astype(values.dtype)
    last = np.zeros_like(last_values)
    for t in range(steps - 1, -1, -1):
        delta = rewards[t] + gamma * next_values * next_live - values[t]
        last = delta + gamma * lam * next_live * last
        advantages[t] = last
        next_values, next_live = values[t], 1.0 - episode_starts[t]
    return advantages, advantages + values


class RunningMeanStd:
    """The mean and variance of a stream of arrays (Chan et al.'s parallel update), starting
    from mean 0, variance 1 at weight :data:`RMS_EPSILON`, as sb3's ``RunningMeanStd``."""

    def __init__(self, shape: tuple[int, ...] = ()) -> None:
        self.mean = np.zeros(shape)
        self.var = np.ones(shape)
        self.count = RMS_EPSILON

    def update(self, batch: np.ndarray) -> None:
        """Fold in the rows of ``batch``."""
        n = batch.shape[0]
        delta = batch.mean(axis=0) - self.mean
        total = self.count + n
        m2 = self.var * self.count + batch.var(axis=0) * n + delta**2 * self.count * n / total
        self.mean = self.mean + delta * n / total
        self.var = m2 / total
        self.count = total


class Normaliser:
    """sb3's ``VecNormalize`` for ``envs`` sub-envs: observations scaled by their running mean
    and variance, rewards by the running variance of each env's discounted return
    (``R = gamma R + r``, zeroed where an episode ends); both clipped to +-:data:`NORM_CLIP`.
    Either part can be off (then it passes values through)."""

    def __init__(self, obs_dim: int, envs: int, gamma: float, obs: bool, reward: bool) -> None:
        self.norm_obs, self.norm_reward, self.gamma = obs, reward, gamma
        self.obs_rms, self.ret_rms = RunningMeanStd((obs_dim,)), RunningMeanStd()
        self.returns = np.zeros(envs)

    def observe(self, obs: np.ndarray) -> np.ndarray:
        """Fold a batch of the envs' observations into the statistics, then normalise it."""
        if self.norm_obs:
            self.obs_rms.update(obs)
        return self.obs(obs)

    def obs(self, obs: np.ndarray) -> np.ndarray:
        """``clip((obs - mean) / sqrt(var + eps))`` with the statistics as they are."""
        if not self.norm_obs:
            return obs
        scale = np.sqrt(self.obs_rms.var + NORM_EPSILON)
        return np.clip((obs - self.obs_rms.mean) / scale, -NORM_CLIP, NORM_CLIP)

    def reward(self, rewards: np.ndarray, dones: np.ndarray) -> np.ndarray:
        """One step's rewards of every env, normalised after updating the return statistics."""
        if not self.norm_reward:
            return rewards
        self.returns = self.returns * self.gamma + rewards
        self.ret_rms.update(self.returns)
        out = np.clip(rewards / np.sqrt(self.ret_rms.var + NORM_EPSILON), -NORM_CLIP, NORM_CLIP)
        self.returns[dones] = 0.0
        return out


class ActorCritic(torch.nn.Module):
    """sb3's ``MlpPolicy`` for ``n_actions`` discrete actions: separate tanh MLPs of ``hidden``
    units for the policy and the value, a linear head on each (logits; ``V``), orthogonal
    weights (gain sqrt 2 in the MLPs, 0.01 on the logits, 1 on ``V``) drawn from ``generator``,
    zero biases. The two MLPs are stored side by side (the first layers as one matrix, the
    others as a stack of two), so one matrix product computes a layer of both: the same
    functions as two networks, in fewer operations. :meth:`arrays` gives the weights as numpy
    arrays for :func:`act`, which plays without autograd's cost."""

    def __init__(
        self, obs_dim: int, n_actions: int, hidden: list[int], generator: torch.Generator
    ) -> None:
        super().__init__()
        if len(set(hidden)) > 1:
            raise ValueError(f"hidden={hidden}: this actor-critic takes layers of one width")
        self.depth, width = len(hidden), hidden[0] if hidden else obs_dim

        def weight(rows: int, cols: int, gain: float) -> Tensor:  # sb3's (out, in), transposed
            return torch.nn.init.orthogonal_(torch.empty(cols, rows), gain, generator).T

        root2 = math.sqrt(2)
        params = []
        if hidden:
            first = torch.cat([weight(obs_dim, width, root2) for _ in range(2)], dim=1)
            params += [first, torch.zeros(2 * width)]
        if self.depth > 1:
            params += [torch.stack([torch.stack([weight(width, width, root2) for _ in range(2)])
                                    for _ in range(self.depth - 1)]),
                       torch.zeros(self.depth - 1, 2, 1, width)]  # fmt: skip
        params += [weight(width, n_actions, 0.01), torch.zeros(n_actions),
                   weight(width, 1, 1.0), torch.zeros(1)]  # fmt: skip
        self.weights = torch.nn.ParameterList([torch.nn.Parameter(p.contiguous()) for p in params])

    def forward(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        """Log-probabilities of every action and ``V``, for a batch of observations."""
        w = list(self.weights)
        if self.depth == 0:
            pi = vf = obs
        else:
            h = torch.tanh(torch.addmm(w[1], obs, w[0]))
            h = h.view(len(obs), 2, -1).transpose(0, 1)  # (policy | value, batch, width)
            for k in range(self.depth - 1):
                h = torch.tanh(torch.baddbmm(w[3][k], h, w[2][k]))
            pi, vf = h[0], h[1]
        logits = torch.addmm(w[-3], pi, w[-4])
        return torch.log_softmax(logits, dim=-1), torch.addmm(w[-1], vf, w[-2])[:, 0]

    def arrays(self) -> list[np.ndarray]:
        """The weights as numpy arrays (copies), for :func:`act`."""
        return [p.detach().numpy().copy() for p in self.weights]


def act(weights: list[np.ndarray], depth: int, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:meth:`ActorCritic.forward` in numpy (float32) on ``weights`` (:meth:`ActorCritic.arrays`):
    for playing a few states at a time, where torch's per-operation cost dominates."""
    x = obs.astype(np.float32)
    w = weights
    if depth == 0:
        pi = vf = x
    else:
        h = np.tanh(x @ w[0] + w[1]).reshape(len(x), 2, -1).transpose(1, 0, 2)
        for k in range(depth - 1):
            h = np.tanh(h @ w[2][k] + w[3][k])
        pi, vf = h[0], h[1]
    logits = pi @ w[-4] + w[-3]
    return log_softmax(logits.T).T, (vf @ w[-2] + w[-1])[:, 0]


LOSS_TERMS = ("policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction")
"""What :func:`ppo_loss` reports of a minibatch, in its order."""


def ppo_loss(
    net: ActorCritic,
    batch: tuple[Tensor, ...],
    clip: float,
    ent_coef: float,
    vf_coef: float,
    normalise: bool,
) -> tuple[Tensor, Tensor]:
    """sb3's PPO loss on a minibatch ``(obs, actions, old_logp, advantages, returns)``:
    ``-mean(min(r A, clip(r, 1 -+ eps) A)) - ent_coef H + vf_coef mean((R - V)^2)`` (eq. 2.15
    with a value loss, no value clipping), ``A`` standardised in the minibatch when
    ``normalise`` (sample std, + :data:`ADV_EPSILON`). Returns the loss and, detached, the
    :data:`LOSS_TERMS` (the KL as sb3 estimates it, ``mean(r - 1 - log r)``)."""
    obs, actions, old_logp, adv, returns = batch
    logp_all, values = net(obs)
    logp = logp_all.gather(1, actions[:, None])[:, 0]
    if normalise and len(adv) > 1:
        adv = (adv - adv.mean()) / (adv.std() + ADV_EPSILON)
    log_ratio = logp - old_logp
    ratio = torch.exp(log_ratio)
    surrogate = torch.minimum(adv * ratio, adv * torch.clamp(ratio, 1 - clip, 1 + clip))
    policy_loss = -surrogate.mean()
    value_loss = torch.mean((returns - values) ** 2)
    with torch.set_grad_enabled(ent_coef > 0 and torch.is_grad_enabled()):
        entropy = -(logp_all.exp() * logp_all).sum(dim=1).mean()
    loss = policy_loss + vf_coef * value_loss
    if ent_coef > 0:
        loss = loss - ent_coef * entropy
    with torch.no_grad():
        kl = torch.mean(ratio - 1 - log_ratio)
        clipped = torch.mean((torch.abs(ratio - 1) > clip).float())
        terms = torch.stack([policy_loss, value_loss, entropy, kl, clipped])
    return loss, terms
