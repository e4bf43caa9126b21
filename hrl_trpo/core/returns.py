"""Monte Carlo returns and advantages (Alg. 1, step 3)."""

from __future__ import annotations

import numpy as np


def discounted_returns(rewards: np.ndarray, lengths: np.ndarray, gamma: float) -> np.ndarray:
    """``Q_t = sum_l gamma^l r_{t+l}`` to the end of each episode (SPEC 1).

    The recursion ``Q_t = r_t + gamma Q_{t+1}`` runs backwards over time for every episode at
    once (episodes as rows, zero-padded), in the order of a per-episode IIR filter, so the result
    does not depend on how the batch is split into episodes.
    """
    rewards = np.asarray(rewards, dtype=np.float64)
    lengths = np.asarray(lengths, dtype=np.int64)
    if len(lengths) == 0:
        return np.empty(0)
    longest = int(lengths.max())
    inside = np.arange(longest) < lengths[:, None]
    padded = np.zeros(inside.shape)
    padded[inside] = rewards
    q = np.empty_like(padded)
    acc = np.zeros(len(lengths))
    for t in range(longest - 1, -1, -1):
        acc = padded[:, t] + gamma * acc
        q[:, t] = acc
    return q[inside]


def gae(
    rewards: np.ndarray, values: np.ndarray, lengths: np.ndarray, gamma: float, lam: float
) -> np.ndarray:
    """Generalised advantage estimates ``A_t = sum_l (gamma lam)^l delta_{t+l}`` with
    ``delta_t = r_t + gamma V(s_{t+1}) - V(s_t)`` (Schulman et al. 2016), ``V`` zero past each
    episode's end (its end is terminal, as for Q). ``lam = 1`` is ``Q - V`` and ``lam = 0`` the
    one-step TD error; ``values`` are ``V`` at every state of the batch, episode after episode."""
    rewards = np.asarray(rewards, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    following = np.append(values[1:], 0.0)
    following[np.cumsum(lengths) - 1] = 0.0  # an episode's last state has no successor in it
    deltas = rewards + gamma * following - values
    return discounted_returns(deltas, lengths, gamma * lam)


def normalize(adv: np.ndarray, how: str) -> np.ndarray:
    """``none`` keeps ``A = Q`` (vanilla TRPO); ``center``, ``standardize`` are options."""
    if how == "center":
        return adv - adv.mean()
    if how == "standardize":
        return (adv - adv.mean()) / (adv.std() + 1e-8)
    return adv
