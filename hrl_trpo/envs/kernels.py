"""The steps of CartPole, Acrobot and the puddle world as compiled loops over sub-envs (numba).

Each kernel is the env's ``step`` for every row: the same floating-point operations in the
same order, so each sub-env steps bit for bit like ``gym.make(id)`` (tests/test_vector.py).
Array code pays a numpy call per operation and step (~25 for CartPole, ~110 for Acrobot's four
RK4 stages), a gymnasium env ~30 calls a step for each env (the puddle world); a kernel pays one
call for all the sub-envs. Sines and cosines are the C library's, as numpy's are.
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
def cartpole_step(s: np.ndarray, a: np.ndarray, out: np.ndarray, terminated: np.ndarray) -> None:
    """gymnasium's ``CartPoleEnv.step`` (Euler integrator) for rows ``s (n, 4)`` (``x, x_dot,
    theta, theta_dot``) under actions ``a (n,)``: the next states into ``out``, gymnasium's
    ``x < -2.4 or x > 2.4 or theta < -12 deg or theta > 12 deg`` into ``terminated``."""
    for i in range(s.shape[0]):
        x, x_dot, theta, theta_dot = s[i, 0], s[i, 1], s[i, 2], s[i, 3]
        force = _FORCE_MAG if a[i] == 1 else -_FORCE_MAG
        costheta, sintheta = np.cos(theta), np.sin(theta)
        temp = (force + _POLEMASS_LENGTH * (theta_dot * theta_dot) * sintheta) / _TOTAL_MASS
        thetaacc = (_GRAVITY * sintheta - costheta * temp) / (
            _LENGTH * (4.0 / 3.0 - _MASSPOLE * (costheta * costheta) / _TOTAL_MASS)
        )
        xacc = temp - _POLEMASS_LENGTH * thetaacc * costheta / _TOTAL_MASS
        x, theta = x + _TAU * x_dot, theta + _TAU * theta_dot
        out[i, 0], out[i, 1] = x, x_dot + _TAU * xacc
        out[i, 2], out[i, 3] = theta, theta_dot + _TAU * thetaacc
        terminated[i] = abs(x) > _X_THRESHOLD or abs(theta) > _THETA_THRESHOLD  # NaN: neither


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
def acrobot_step(
    s: np.ndarray, torque: np.ndarray, two: float, out: np.ndarray, terminated: np.ndarray
) -> None:
    """Rows ``s (n, 4)`` (``theta1, theta2, dtheta1, dtheta2``) under ``torque (n,)``: the next
    states into ``out`` and ``_terminal`` of each into ``terminated``. ``two`` must be 2.0,
    passed by the caller (see above)."""
    dt2 = _DT / 2.0
    k1, k2, k3, k4, y = np.empty(4), np.empty(4), np.empty(4), np.empty(4), np.empty(4)
    for i in range(s.shape[0]):
        a = torque[i]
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
        out[i, 0], out[i, 1] = _wrap(y[0]), _wrap(y[1])
        out[i, 2] = _bound(y[2], -_MAX_VEL_1, _MAX_VEL_1)
        out[i, 3] = _bound(y[3], -_MAX_VEL_2, _MAX_VEL_2)
        terminated[i] = -np.cos(out[i, 0]) - np.cos(out[i, 1] + out[i, 0]) > 1.0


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
