"""Monte Carlo returns and advantages (Alg. 1, step 3)."""

from __future__ import annotations

import numpy as np
from scipy.signal import lfilter


def discounted_returns(rewards: np.ndarray, lengths: np.ndarray, gamma: float) -> np.ndarray:
    """``Q_t = sum_l gamma^l r_{t+l}`` to the end of each episode (SPEC 1), one IIR filter each."""
    out = np.empty_like(rewards, dtype=np.float64)
    start = 0
    for n in lengths:
        seg = rewards[start : start + n][::-1]
        out[start : start + n] = lfilter([1.0], [1.0, -gamma], seg)[::-1]
        start += n
    return out


def normalize(adv: np.ndarray, how: str) -> np.ndarray:
    """``none`` keeps ``A = Q`` (vanilla TRPO); ``center``, ``standardize`` are options."""
    if how == "center":
        return adv - adv.mean()
    if how == "standardize":
        return (adv - adv.mean()) / (adv.std() + 1e-8)
    return adv
