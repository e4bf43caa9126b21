"""The compiled steps of CartPole and Acrobot (hrl_trpo/envs/kernels.py).

tests/test_vector.py compares the backends with gymnasium on visited states; here Acrobot's
kernel meets states drawn over its whole velocity range, where the squares' rounding shows.
"""

from __future__ import annotations

import gymnasium as gym
import numba
import numpy as np
import pytest

from hrl_trpo.envs import kernels

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


def test_acrobot_kernel_squares_like_gymnasiums_pow() -> None:
    """20,000 states with velocities anywhere within Acrobot's bounds, stepped by the kernel and
    by gymnasium's env set to each: the same next state and termination, bit for bit. Among
    them are states whose ``dtheta1 ** 2`` by ``pow`` is not ``dtheta1 * dtheta1``, so a kernel
    that squared by multiplying (as a compiler does for a visible exponent 2) fails here."""
    rng = np.random.default_rng(0)
    n = 20_000
    bounds = (np.pi, np.pi, 4 * np.pi, 9 * np.pi)
    states = np.column_stack([rng.uniform(-b, b, n) for b in bounds])
    actions = rng.integers(3, size=n)
    assert (np.float_power(states[:, 2], 2.0) != states[:, 2] * states[:, 2]).sum() > 5
    torques = np.array([-1.0, 0.0, 1.0])
    out, terminated = np.empty_like(states), np.empty(n, dtype=bool)
    kernels.acrobot_step(states, torques[actions], 2.0, out, terminated)
    env = gym.make("Acrobot-v1").unwrapped
    env.reset(seed=0)
    for i in range(n):
        env.state = states[i].copy()
        _, _, want_terminated, _, _ = env.step(int(actions[i]))
        assert np.array_equal(out[i], env.state), (i, states[i], actions[i])
        assert terminated[i] == want_terminated, (i, states[i], actions[i])
    assert terminated.any() and not terminated.all()


def test_kernels_compile_without_a_cache_directory(monkeypatch: pytest.MonkeyPatch) -> None:
    """Where numba finds no writable cache directory (it raises at decoration), a kernel is
    compiled without its cache instead of failing the import."""
    real_njit = numba.njit

    def njit(*args: object, cache: bool = False, **kwargs: object) -> object:
        if cache:
            raise RuntimeError("cannot cache function 'f': no locator available for file 'x'")
        return real_njit(*args, **kwargs)

    monkeypatch.setattr(numba, "njit", njit)

    def double(x: float) -> float:
        return 2.0 * x

    compiled = kernels._compiled(double)
    assert compiled(3.0) == 6.0
    assert isinstance(compiled, numba.core.registry.CPUDispatcher)
