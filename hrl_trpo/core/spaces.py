"""Which policy an env's spaces take (SPEC 1), without torch: the command line checks a sweep's
envs with it before anything is written, and :func:`hrl_trpo.core.policies.make_policy` builds
the policy it names."""

from __future__ import annotations

import gymnasium as gym

from hrl_trpo.shared import UserError


def policy_kind(observation_space: gym.Space, action_space: gym.Space) -> str:
    """``"softmax"`` (a linear softmax) for discrete actions, ``"gaussian"`` (a Gaussian MLP)
    for continuous ones, both on flat Box observations; ValueError for any other spaces."""
    if not isinstance(observation_space, gym.spaces.Box) or len(observation_space.shape) != 1:
        raise ValueError(f"only flat Box observations are supported, got {observation_space}")
    if isinstance(action_space, gym.spaces.Discrete):
        return "softmax"
    if isinstance(action_space, gym.spaces.Box) and len(action_space.shape) == 1:
        return "gaussian"
    raise ValueError(f"unsupported action space {action_space}")


def check_learnable(env_id: str, env: gym.Env) -> str:
    """:func:`policy_kind` of ``env``'s spaces, or one line naming ``env.id`` (a user error)."""
    try:
        return policy_kind(env.observation_space, env.action_space)
    except ValueError as e:
        raise UserError(f"env.id={env_id!r} cannot be learned here: {e}") from None
