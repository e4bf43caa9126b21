"""The steps of CartPole, Acrobot, the puddle world and Swimmer as compiled loops over sub-envs
(numba; Swimmer's calls MuJoCo's own ``mj_step`` at its C address, :func:`swimmer_step`).

Each env's step is defined once, for one sub-env: CartPole's and Acrobot's here (dynamics,
observation, reward), the puddle world's in :mod:`hrl_trpo.envs.puddle` (plain Python that
its gymnasium env runs as it is and that is compiled here). The array backends' steps and
:func:`play_steps` call these same functions: the same floating-point operations in the same
order, so each sub-env steps bit for bit like ``gym.make(id)`` (tests/test_vector.py). Array
code pays a numpy call per operation and step (~25 for CartPole, ~110 for Acrobot's four RK4
stages), a gymnasium env ~30 calls a step for each env; a kernel pays one call for all the
sub-envs. Sines and cosines are the C library's, as numpy's are.
:func:`play_steps` goes further for linear-softmax (Gumbel) actors on CartPole and Acrobot:
many lockstep steps, the actions and the sampler's records included, in one call.
Imported only by the array backends (a short one-env run never imports numba). numba's import
costs time in every process, and so does a kernel's first call (numba's target context,
:mod:`hrl_trpo.jit`) even when its compiled code comes from numba's on-disk cache (more when it
is compiled, once per machine; benchmarks/bench_one_env.py measures both): the backends make
that call on no rows as they are built, so it is start-up, not part of the first iteration.
numba's cache of a function is renewed when its own file changes only, so a compiled function
calls only functions of its own file.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic, register_jitable

from hrl_trpo.envs import puddle
from hrl_trpo.jit import compiled

_GRAVITY, _MASSPOLE, _TOTAL_MASS, _LENGTH = 9.8, 0.1, 1.1, 0.5
_POLEMASS_LENGTH, _FORCE_MAG, _TAU = 0.05, 10.0, 0.02
_THETA_THRESHOLD, _X_THRESHOLD = 12 * 2 * math.pi / 360, 2.4

_ARM = (0.5 + 1.0) * 9.8
"""``(m1 lc1 + m2 l1) g``, as gymnasium's Python float maths computes it."""
_DT = 0.2
_MAX_VEL_1, _MAX_VEL_2 = 4 * math.pi, 9 * math.pi


CARTPOLE, ACROBOT = 0, 1
"""The envs :func:`step` and :func:`play_steps` step (``kind``)."""

_inlined = compiled(inline="always")
"""A helper of the kernels, inlined where it is called (numba's ``inline="always"``): a call
between compiled functions passes each array field by field, which the play loop would pay
several times a step."""


@_inlined
def _cartpole(s: np.ndarray, i: int, a: int) -> bool:
    """gymnasium's ``CartPoleEnv.step`` (Euler integrator) of row ``s[i]`` (``x, x_dot, theta,
    theta_dot``) under action ``a``, in place; gymnasium's ``x < -2.4 or x > 2.4 or theta <
    -12 deg or theta > 12 deg`` returned (NaN: neither)."""
    x, x_dot, theta, theta_dot = s[i, 0], s[i, 1], s[i, 2], s[i, 3]
    force = _FORCE_MAG if a == 1 else -_FORCE_MAG
    costheta, sintheta = np.cos(theta), np.sin(theta)
    temp = (force + _POLEMASS_LENGTH * (theta_dot * theta_dot) * sintheta) / _TOTAL_MASS
    thetaacc = (_GRAVITY * sintheta - costheta * temp) / (
        _LENGTH * (4.0 / 3.0 - _MASSPOLE * (costheta * costheta) / _TOTAL_MASS)
    )
    xacc = temp - _POLEMASS_LENGTH * thetaacc * costheta / _TOTAL_MASS
    x, theta = x + _TAU * x_dot, theta + _TAU * theta_dot
    s[i, 0], s[i, 1] = x, x_dot + _TAU * xacc
    s[i, 2], s[i, 3] = theta, theta_dot + _TAU * thetaacc
    return abs(x) > _X_THRESHOLD or abs(theta) > _THETA_THRESHOLD


# Acrobot ("book" dynamics, no torque noise): one rk4 step of _dsdt over [0, 0.2], wrap of the
# angles, bound of the velocities, _terminal. Each square is the C library's pow(x, two), as
# gymnasium's x**2 calls it, with two = 2.0 passed in at run time: a 2 the compiler could see
# would become x * x, one ulp off pow for about 1 argument in 1000.


@_inlined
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


@_inlined
def _wrap(x: float) -> float:
    """gymnasium's ``wrap(x, -pi, pi)``."""
    diff = np.pi - -np.pi
    while x > np.pi:
        x = x - diff
    while x < -np.pi:
        x = x + diff
    return x


@_inlined
def _bound(x: float, m: float, big: float) -> float:
    """gymnasium's ``bound``, ``min(max(x, m), big)`` as Python's builtins compare (NaN stays)."""
    if m > x:
        x = m
    if big < x:
        x = big
    return x


@_inlined
def _acrobot(s: np.ndarray, i: int, a: float, two: float, k: np.ndarray) -> bool:
    """Row ``s[i]`` (``theta1, theta2, dtheta1, dtheta2``) under torque ``a``, in place;
    ``_terminal`` of the next state returned. ``k`` is scratch of shape (5, 4); ``two`` must be
    2.0, passed by the caller (see above)."""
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
    s[i, 0], s[i, 1] = _wrap(y[0]), _wrap(y[1])
    s[i, 2] = _bound(y[2], -_MAX_VEL_1, _MAX_VEL_1)
    s[i, 3] = _bound(y[3], -_MAX_VEL_2, _MAX_VEL_2)
    return -np.cos(s[i, 0]) - np.cos(s[i, 1] + s[i, 0]) > 1.0


@register_jitable
def acrobot_observation(theta1: float, theta2: float, dtheta1: float, dtheta2: float) -> tuple:
    """gymnasium's ``AcrobotEnv._get_ob`` before its cast to float32: the cosines and sines of
    the two angles, then the two velocities, in the precision of the arguments. The play loop
    and the backends' steps call it compiled on a stepped state (float64 maths, :func:`_observe`);
    :class:`hrl_trpo.envs.vector.AcrobotVector` calls it as Python on a reset's float32 state
    (numpy's float32 maths, as gymnasium computes that observation)."""
    return np.cos(theta1), np.sin(theta1), np.cos(theta2), np.sin(theta2), dtheta1, dtheta2


@_inlined
def _observe(kind: int, s: np.ndarray, i: int, obs: np.ndarray, o: int) -> None:
    """Sub-env ``i``'s observation of its state ``s[i]`` into ``obs[o]``: gymnasium's float32
    observation, as float64. CartPole's is its state; Acrobot's :func:`acrobot_observation`."""
    if kind == CARTPOLE:
        for d in range(4):
            obs[o, d] = np.float32(s[i, d])
    else:
        ob = acrobot_observation(s[i, 0], s[i, 1], s[i, 2], s[i, 3])
        for d in range(6):
            obs[o, d] = np.float32(ob[d])


@_inlined
def _advance(
    kind: int, s: np.ndarray, i: int, a: int, two: float, k: np.ndarray, obs: np.ndarray, o: int
) -> tuple[float, bool]:
    """One step of sub-env ``i`` under action ``a`` (state ``s[i]``, in place): its observation
    into ``obs[o]``; its reward (CartPole: 1; Acrobot: -1, 0 on the terminal step) and
    termination returned. ``k`` and ``two`` as for :func:`_acrobot`."""
    if kind == CARTPOLE:
        terminated, reward = _cartpole(s, i, a), 1.0
    else:
        terminated = _acrobot(s, i, a - 1.0, two, k)  # torques -1, 0, 1
        reward = 0.0 if terminated else -1.0
    _observe(kind, s, i, obs, o)
    return reward, terminated


@compiled
def step(kind: int, s: np.ndarray, idx: np.ndarray, a: np.ndarray, two: float, out: tuple) -> None:
    """Sub-envs ``idx`` of ``kind`` (CartPole or Acrobot) one step each under actions ``a``
    (:func:`_advance`): the array backends' step. Row ``j``'s observation, reward and
    termination into row ``j`` of ``out``'s three arrays."""
    obs, reward, terminated = out
    k = np.empty((5, 4))
    for j in range(idx.shape[0]):
        reward[j], terminated[j] = _advance(kind, s, idx[j], a[j], two, k, obs, j)


@compiled
def observe(kind: int, s: np.ndarray, i: int, out: np.ndarray) -> None:
    """:func:`_observe` of sub-env ``i`` into ``out[0]`` (a CartPole backend's reset)."""
    _observe(kind, s, i, out, 0)


_PUDDLE = (puddle.clip01, puddle.distance, puddle.penalty, puddle.goal, puddle.move)
for _scalar in (*_PUDDLE, puddle.step_reward, puddle.transition):
    register_jitable(_scalar)  # callable from compiled code, and still plain Python
puddle_step = compiled(puddle.step_rows)
"""The puddle world's array step (:func:`hrl_trpo.envs.puddle.step_rows`), compiled."""


@_inlined
def _gumbel_value(
    obs: np.ndarray, i: int, w: np.ndarray, b: np.ndarray, noise: np.ndarray, m: int, row: int,
    a: int,
) -> float:  # fmt: skip
    """Action ``a``'s logit plus its noise, the products added feature by feature in order, as
    :func:`hrl_trpo.core.policies.gumbel_max`'s einsum adds them."""
    z = obs[i, 0] * w[m, 0, a]
    for d in range(1, w.shape[1]):
        z = z + obs[i, d] * w[m, d, a]
    return (z + b[m, a]) + noise[m, row, a]


@_inlined
def _gumbel_action(
    obs: np.ndarray, i: int, w: np.ndarray, b: np.ndarray, noise: np.ndarray, m: int, row: int
) -> int:
    """Run ``m``'s Gumbel-max action for state ``obs[i]`` with noise row ``noise[m, row]``:
    :func:`hrl_trpo.core.policies.gumbel_max`, every actor's draw, compiled (the first maximum,
    or the first NaN); tests/test_kernels.py holds it to that one bit for bit. Selects rather
    than branches: the action is a coin flip to the branch predictor."""
    best, top = 0, _gumbel_value(obs, i, w, b, noise, m, row, 0)
    for a in range(1, w.shape[2]):
        v = _gumbel_value(obs, i, w, b, noise, m, row, a)
        take = (v > top or v != v) and top == top  # once the top is NaN it stays
        best = a if take else best
        top = v if take else top
    return best


@compiled
def play_steps(
    envs: tuple, rows: tuple, actors: tuple, tape: tuple, steps: int, ends: tuple
) -> int:
    """Up to ``steps`` lockstep steps of CartPole or Acrobot sub-envs, each row played by its
    run's Gumbel actor: what the sampler's step does (record the observation, the action and
    the reward at the sub-env's position, step the env with :func:`_advance`, count the step
    against the time limit as the backends do), in one call. Stops after the first step in
    which an episode ends; returns the steps taken, that step's ends in ``ends``.

    - ``envs``: ``kind, state, elapsed, max_steps, two`` (``two`` must be 2.0: see Acrobot
      above), the backend's;
    - ``rows``: ``idx, runs``, the sub-envs stepped and the run of each;
    - ``actors``: ``w, b, noise, first, stride``, the runs' stacked weights and noise blocks,
      row ``j`` taking noise row ``first[j] + t * stride[j]`` of its run at step ``t``;
    - ``tape``: ``obs_now, pos, obs, actions, rewards``, each sub-env's current observation and
      step, and its episode's records;
    - ``ends``: ``terminated, truncated``, one entry per row."""
    kind, state, elapsed, max_steps, two = envs
    idx, runs = rows
    w, b, noise, first, stride = actors
    obs_now, pos, obs_buf, act_buf, rew_buf = tape
    terminated, truncated = ends
    k = np.empty((5, 4))
    for t in range(steps):
        ended = False
        for j in range(idx.shape[0]):
            i, p = idx[j], pos[idx[j]]
            a = _gumbel_action(obs_now, i, w, b, noise, runs[j], first[j] + t * stride[j])
            for d in range(obs_now.shape[1]):
                obs_buf[i, p, d] = obs_now[i, d]
            act_buf[i, p] = a
            rew_buf[i, p], term = _advance(kind, state, i, a, two, k, obs_now, i)
            pos[i] = p + 1
            elapsed[i] += 1
            terminated[j], truncated[j] = term, elapsed[i] >= max_steps
            ended = ended or term or truncated[j]
        if ended:
            return t + 1
    return steps


# Swimmer: MuJoCo's own mj_step, called from compiled code at its C address (no Python per
# sub-env), on each sub-env's MjData through the addresses of its arrays.


def mj_step_address() -> int:
    """The C address of MuJoCo's ``mj_step``, in the library the ``mujoco`` package loaded
    (the same one: a library is loaded once per process)."""
    import ctypes
    from pathlib import Path

    import mujoco

    (path,) = Path(mujoco.__file__).parent.glob("libmujoco.so*")
    return ctypes.cast(ctypes.CDLL(str(path)).mj_step, ctypes.c_void_p).value


@intrinsic
def _call_with_two_pointers(typingctx, fn, a, b):
    """``fn(a, b)`` for the address ``fn`` of a C function ``void (void *, void *)`` and two
    addresses ``a`` and ``b``."""

    def codegen(context, builder, signature, args):
        pointer = ir.IntType(8).as_pointer()
        function = ir.FunctionType(ir.VoidType(), [pointer, pointer])
        callee = builder.inttoptr(args[0], function.as_pointer())
        builder.call(
            callee, [builder.inttoptr(args[1], pointer), builder.inttoptr(args[2], pointer)]
        )
        return context.get_dummy_value()

    return types.void(types.uint64, types.uint64, types.uint64), codegen


@intrinsic
def _doubles_at(typingctx, address):
    """The float64 array that starts at ``address`` (for :func:`numba.carray`)."""

    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], ir.DoubleType().as_pointer())

    return types.CPointer(types.float64)(types.uint64), codegen


@compiled
def swimmer_step(sim: tuple, datas: np.ndarray, idx: np.ndarray, actions: np.ndarray,
                 reward_weights: tuple, elapsed: np.ndarray, out: tuple) -> None:  # fmt: skip
    """Sub-envs ``idx`` of :class:`hrl_trpo.envs.vector.SwimmerVector` one step each under
    ``actions``: gymnasium's Swimmer-v5 step without its Python, what its ``step`` computes in
    the same order. Per sub-env: its control set, ``frame_skip`` calls of ``mj_step`` on its
    MjData, its observation (the positions but the first two, then the velocities) and reward
    ``forward_weight * (x after - x before) / dt - ctrl_weight * |a|^2`` (the squares added in
    order, as numpy's sum of fewer than 8 terms adds them), one more step against its time
    limit.

    - ``sim``: ``mj_step, model, frame_skip, nq, nv, max_steps``: ``mj_step``'s address
      (:func:`mj_step_address`), the MjModel's, the substeps, sizes and the time limit;
    - ``datas``: per sub-env the addresses of its MjData, its ``qpos``, ``qvel`` and ``ctrl``;
    - ``reward_weights``: ``forward_weight, dt, ctrl_weight``;
    - ``out``: ``obs, reward, truncated``, row ``j`` for sub-env ``idx[j]``."""
    mj_step, model, frame_skip, nq, nv, max_steps = sim
    forward_weight, dt, ctrl_weight = reward_weights
    obs, reward, truncated = out
    nu = actions.shape[1]
    for j in range(idx.shape[0]):
        i = idx[j]
        qpos = numba.carray(_doubles_at(datas[i, 1]), (nq,))
        qvel = numba.carray(_doubles_at(datas[i, 2]), (nv,))
        ctrl = numba.carray(_doubles_at(datas[i, 3]), (nu,))
        x_before = qpos[0]
        for k in range(nu):
            ctrl[k] = actions[j, k]
        for _ in range(frame_skip):
            _call_with_two_pointers(mj_step, model, datas[i, 0])
        for k in range(2, nq):
            obs[j, k - 2] = qpos[k]
        for k in range(nv):
            obs[j, nq - 2 + k] = qvel[k]
        cost = actions[j, 0] * actions[j, 0]
        for k in range(1, nu):
            cost = cost + actions[j, k] * actions[j, k]
        reward[j] = forward_weight * ((qpos[0] - x_before) / dt) - ctrl_weight * cost
        elapsed[i] += 1
        truncated[j] = elapsed[i] >= max_steps
