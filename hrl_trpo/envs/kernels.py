"""The steps of CartPole, Acrobot and the puddle world as compiled loops over sub-envs (numba).

Each kernel is the env's ``step`` for every row: the same floating-point operations in the
same order, so each sub-env steps bit for bit like ``gym.make(id)`` (tests/test_vector.py).
Array code pays a numpy call per operation and step (~25 for CartPole, ~110 for Acrobot's four
RK4 stages), a gymnasium env ~30 calls a step for each env (the puddle world); a kernel pays one
call for all the sub-envs. Sines and cosines are the C library's, as numpy's are.
:func:`play_steps` goes further for linear-softmax (Gumbel) actors on CartPole and Acrobot:
many lockstep steps, the actions and the sampler's records included, in one call.
Imported only by the array backends (a run with one env never imports numba). numba's import
costs about half a second a process, and a kernel's first call as much again even when its
compiled code comes from numba's on-disk cache (a second or so when it is compiled, once per
machine): the backends make that call on no rows as they are built, so it is start-up, not
part of the first iteration.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numba
import numpy as np

from hrl_trpo.envs.puddle import GOAL_SUM, PUDDLE_RADIUS, PUDDLE_SCALE


def _compiled(fn: Callable) -> Callable:
    """``numba.njit`` with its on-disk cache (the compilation is paid once per machine, not per
    process), or without one where numba finds no writable cache directory."""
    try:
        return numba.njit(cache=True)(fn)
    except RuntimeError:  # numba's "cannot cache function ...: no locator available"
        return numba.njit(fn)


_GRAVITY, _MASSPOLE, _TOTAL_MASS, _LENGTH = 9.8, 0.1, 1.1, 0.5
_POLEMASS_LENGTH, _FORCE_MAG, _TAU = 0.05, 10.0, 0.02
_THETA_THRESHOLD, _X_THRESHOLD = 12 * 2 * math.pi / 360, 2.4

_ARM = (0.5 + 1.0) * 9.8
"""``(m1 lc1 + m2 l1) g``, as gymnasium's Python float maths computes it."""
_DT = 0.2
_MAX_VEL_1, _MAX_VEL_2 = 4 * math.pi, 9 * math.pi


@_compiled
def _cartpole(s: np.ndarray, i: int, a: int, out: np.ndarray, o: int) -> bool:
    """gymnasium's ``CartPoleEnv.step`` (Euler integrator) of row ``s[i]`` (``x, x_dot, theta,
    theta_dot``) under action ``a``: the next state into ``out[o]``, and gymnasium's ``x < -2.4
    or x > 2.4 or theta < -12 deg or theta > 12 deg`` returned (NaN: neither)."""
    x, x_dot, theta, theta_dot = s[i, 0], s[i, 1], s[i, 2], s[i, 3]
    force = _FORCE_MAG if a == 1 else -_FORCE_MAG
    costheta, sintheta = np.cos(theta), np.sin(theta)
    temp = (force + _POLEMASS_LENGTH * (theta_dot * theta_dot) * sintheta) / _TOTAL_MASS
    thetaacc = (_GRAVITY * sintheta - costheta * temp) / (
        _LENGTH * (4.0 / 3.0 - _MASSPOLE * (costheta * costheta) / _TOTAL_MASS)
    )
    xacc = temp - _POLEMASS_LENGTH * thetaacc * costheta / _TOTAL_MASS
    x, theta = x + _TAU * x_dot, theta + _TAU * theta_dot
    out[o, 0], out[o, 1] = x, x_dot + _TAU * xacc
    out[o, 2], out[o, 3] = theta, theta_dot + _TAU * thetaacc
    return abs(x) > _X_THRESHOLD or abs(theta) > _THETA_THRESHOLD


@_compiled
def cartpole_step(s: np.ndarray, a: np.ndarray, out: np.ndarray, terminated: np.ndarray) -> None:
    """:func:`_cartpole` for rows ``s (n, 4)`` under actions ``a (n,)``: next states into
    ``out``, terminations into ``terminated``."""
    for i in range(s.shape[0]):
        terminated[i] = _cartpole(s, i, a[i], out, i)


# Acrobot ("book" dynamics, no torque noise): one rk4 step of _dsdt over [0, 0.2], wrap of the
# angles, bound of the velocities, _terminal. Each square is the C library's pow(x, two), as
# gymnasium's x**2 calls it, with two = 2.0 passed in at run time: a 2 the compiler could see
# would become x * x, one ulp off pow for about 1 argument in 1000.


@_compiled
def _dsdt(
    theta1: float,
    theta2: float,
    dtheta1: float,
    dtheta2: float,
    a: float,
    two: float,
    out: np.ndarray,
) -> None:
    """gymnasium's ``_dsdt`` into ``out``, its constants folded where that is exact
    (``m2 = l1 = I1 = I2 = 1``, ``lc1 = lc2 = 0.5``, ``g = 9.8``; a product by 1 is its factor)."""
    cos2, sin2 = np.cos(theta2), np.sin(theta2)
    d1 = 0.25 + (1.25 + cos2) + 1.0 + 1.0
    d2 = (0.25 + 0.5 * cos2) + 1.0
    phi2 = 4.9 * np.cos(theta1 + theta2 - np.pi / 2.0)  # m2 lc2 g
    phi1 = (
        -0.5 * math.pow(dtheta2, two) * sin2  # -m2 l1 lc2 dtheta2^2 sin(theta2)
        - dtheta2 * dtheta1 * sin2  # 2 m2 l1 lc2 = 1
        + _ARM * np.cos(theta1 - np.pi / 2)
        + phi2
    )
    ddtheta2 = (a + d2 / d1 * phi1 - 0.5 * math.pow(dtheta1, two) * sin2 - phi2) / (
        1.25 - math.pow(d2, two) / d1  # m2 lc2^2 + I2
    )
    out[0], out[1] = dtheta1, dtheta2
    out[2], out[3] = -(d2 * ddtheta2 + phi1) / d1, ddtheta2


@_compiled
def _wrap(x: float) -> float:
    """gymnasium's ``wrap(x, -pi, pi)``."""
    diff = np.pi - -np.pi
    while x > np.pi:
        x = x - diff
    while x < -np.pi:
        x = x + diff
    return x


@_compiled
def _bound(x: float, m: float, big: float) -> float:
    """gymnasium's ``bound``, ``min(max(x, m), big)`` as Python's builtins compare (NaN stays)."""
    if m > x:
        x = m
    if big < x:
        x = big
    return x


@_compiled
def _acrobot(
    s: np.ndarray, i: int, a: float, two: float, k: np.ndarray, out: np.ndarray, o: int
) -> bool:
    """Row ``s[i]`` (``theta1, theta2, dtheta1, dtheta2``) under torque ``a``: the next state
    into ``out[o]`` and ``_terminal`` of it returned. ``k`` is scratch of shape (5, 4); ``two``
    must be 2.0, passed by the caller (see above)."""
    k1, k2, k3, k4, y = k[0], k[1], k[2], k[3], k[4]
    dt2 = _DT / 2.0
    _dsdt(s[i, 0], s[i, 1], s[i, 2], s[i, 3], a, two, k1)
    for j in range(4):
        y[j] = s[i, j] + dt2 * k1[j]
    _dsdt(y[0], y[1], y[2], y[3], a, two, k2)
    for j in range(4):
        y[j] = s[i, j] + dt2 * k2[j]
    _dsdt(y[0], y[1], y[2], y[3], a, two, k3)
    for j in range(4):
        y[j] = s[i, j] + _DT * k3[j]
    _dsdt(y[0], y[1], y[2], y[3], a, two, k4)
    for j in range(4):
        y[j] = s[i, j] + _DT / 6.0 * (k1[j] + 2 * k2[j] + 2 * k3[j] + k4[j])
    out[o, 0], out[o, 1] = _wrap(y[0]), _wrap(y[1])
    out[o, 2] = _bound(y[2], -_MAX_VEL_1, _MAX_VEL_1)
    out[o, 3] = _bound(y[3], -_MAX_VEL_2, _MAX_VEL_2)
    return -np.cos(out[o, 0]) - np.cos(out[o, 1] + out[o, 0]) > 1.0


@_compiled
def acrobot_step(
    s: np.ndarray, torque: np.ndarray, two: float, out: np.ndarray, terminated: np.ndarray
) -> None:
    """:func:`_acrobot` for rows ``s (n, 4)`` under ``torque (n,)``: next states into ``out``,
    terminations into ``terminated``."""
    k = np.empty((5, 4))
    for i in range(s.shape[0]):
        terminated[i] = _acrobot(s, i, torque[i], two, k, out, i)


@_compiled
def _clip01(v: float) -> float:
    """``np.minimum(np.maximum(v, 0.0), 1.0)``, NaN kept as numpy keeps it."""
    v = v if v >= 0.0 or np.isnan(v) else 0.0
    return v if v <= 1.0 or np.isnan(v) else 1.0


@_compiled
def puddle_step(
    s: np.ndarray,
    a: np.ndarray,
    z: np.ndarray,
    moves: np.ndarray,
    noise_sd: float,
    puddles: np.ndarray,
    sum_overlap: bool,
    out: np.ndarray,
    reward: np.ndarray,
    terminated: np.ndarray,
) -> None:
    """:class:`hrl_trpo.envs.puddle.PuddleWorld`'s ``step`` for rows ``s (n, 2)`` under actions
    ``a (n,)`` with the standard normal draws ``z (n, 2)`` of each env's step: the clipped move
    into ``out``, the reward into ``reward`` and whether it ends in the goal into
    ``terminated``. ``puddles`` is :data:`hrl_trpo.envs.puddle.SEGMENTS`."""
    for i in range(s.shape[0]):
        for j in range(2):
            out[i, j] = _clip01(s[i, j] + moves[a[i], j] + noise_sd * z[i, j])
        x, y = out[i, 0], out[i, 1]
        penalty = 0.0
        for p in range(puddles.shape[0]):
            apx, apy = x - puddles[p, 0], y - puddles[p, 1]
            t = _clip01((apx * puddles[p, 2] + apy * puddles[p, 3]) / puddles[p, 4])
            d = np.hypot(apx - t * puddles[p, 2], apy - t * puddles[p, 3])
            depth = PUDDLE_RADIUS - d
            depth = depth if depth >= 0.0 or np.isnan(depth) else 0.0
            if sum_overlap:
                penalty = penalty + depth
            elif depth > penalty or np.isnan(depth):
                penalty = depth
        reward[i] = -1.0 - PUDDLE_SCALE * penalty
        terminated[i] = x + y > GOAL_SUM


CARTPOLE, ACROBOT = 0, 1
"""The envs :func:`play_steps` steps (``kind``)."""


@_compiled
def _gumbel_action(
    obs: np.ndarray, i: int, w: np.ndarray, b: np.ndarray, noise: np.ndarray, m: int, row: int
) -> int:
    """Run ``m``'s Gumbel-max action for state ``obs[i]`` with noise row ``noise[m, row]``:
    :func:`hrl_trpo.core.policies.gumbel_max`, every actor's draw, compiled (the products added
    feature by feature in order, as its einsum adds them; the first maximum, or the first NaN);
    tests/test_kernels.py holds it to that one bit for bit."""
    best, top = 0, 0.0
    for a in range(w.shape[2]):
        z = obs[i, 0] * w[m, 0, a]
        for d in range(1, w.shape[1]):
            z = z + obs[i, d] * w[m, d, a]
        v = (z + b[m, a]) + noise[m, row, a]
        if a == 0 or v > top or np.isnan(v):
            best, top = a, v
        if np.isnan(top):
            break
    return best


@_compiled
def play_steps(
    kind: int,
    state: np.ndarray,
    elapsed: np.ndarray,
    max_steps: int,
    obs_now: np.ndarray,
    idx: np.ndarray,
    runs: np.ndarray,
    w: np.ndarray,
    b: np.ndarray,
    noise: np.ndarray,
    rows: np.ndarray,
    per_row: np.ndarray,
    pos: np.ndarray,
    obs_buf: np.ndarray,
    act_buf: np.ndarray,
    rew_buf: np.ndarray,
    steps: int,
    two: float,
    terminated: np.ndarray,
    truncated: np.ndarray,
) -> int:
    """Up to ``steps`` lockstep steps of sub-envs ``idx`` (CartPole or Acrobot, ``kind``), row
    ``j`` played by run ``runs[j]``'s Gumbel actor with its noise row ``rows[j] + t *
    per_row[j]`` at step ``t``: what the sampler's step does (record the state, the action and
    the reward at ``pos``, step the env, round the observation through float32), in one call.
    Stops after the first step in which an episode ends; returns the steps taken, that step's
    ends in ``terminated`` and ``truncated``. ``two`` must be 2.0 (see Acrobot above)."""
    k = np.empty((5, 4))
    for t in range(steps):
        ended = False
        for j in range(idx.shape[0]):
            i, p = idx[j], pos[idx[j]]
            a = _gumbel_action(obs_now, i, w, b, noise, runs[j], rows[j] + t * per_row[j])
            for d in range(obs_now.shape[1]):
                obs_buf[i, p, d] = obs_now[i, d]
            act_buf[i, p] = a
            if kind == CARTPOLE:
                term = _cartpole(state, i, a, state, i)
                rew_buf[i, p] = 1.0
                for d in range(4):
                    obs_now[i, d] = np.float32(state[i, d])
            else:
                term = _acrobot(state, i, a - 1.0, two, k, state, i)  # torques -1, 0, 1
                rew_buf[i, p] = 0.0 if term else -1.0
                obs_now[i, 0], obs_now[i, 1] = (
                    np.float32(np.cos(state[i, 0])),
                    np.float32(np.sin(state[i, 0])),
                )
                obs_now[i, 2], obs_now[i, 3] = (
                    np.float32(np.cos(state[i, 1])),
                    np.float32(np.sin(state[i, 1])),
                )
                obs_now[i, 4], obs_now[i, 5] = np.float32(state[i, 2]), np.float32(state[i, 3])
            pos[i] = p + 1
            elapsed[i] += 1
            terminated[j], truncated[j] = term, elapsed[i] >= max_steps
            ended = ended or term or truncated[j]
        if ended:
            return t + 1
    return steps
