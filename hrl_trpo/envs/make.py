"""Environment construction with a clear error for an id gymnasium does not know."""

from __future__ import annotations

import warnings

import gymnasium as gym

from hrl_trpo.envs import faulty, puddle  # noqa: F401 - register their envs
from hrl_trpo.shared import EnvSettings, UserError


def make_env(cfg: EnvSettings) -> gym.Env:
    """``gym.make`` without the passive checker (it costs per step); errors name ``env.id``.

    Every env needs a time limit: a batch is made of whole episodes (SPEC 1)."""
    kwargs = dict(cfg.kwargs)
    if cfg.max_episode_steps is not None:
        kwargs["max_episode_steps"] = cfg.max_episode_steps
    try:
        with warnings.catch_warnings():  # the thesis's CartPole-v0 is "out of date" to gymnasium
            warnings.filterwarnings("ignore", message=".*is out of date.*")
            env = gym.make(cfg.id, disable_env_checker=True, **kwargs)
    except (gym.error.Error, TypeError, ValueError) as e:
        raise UserError(f"env.id={cfg.id!r} cannot be made: {e}") from None
    if env.spec is None or env.spec.max_episode_steps is None:
        env.close()
        raise UserError(
            f"env.id={cfg.id!r} has no time limit: batches are whole episodes, so set "
            "env.max_episode_steps"
        )
    return env
