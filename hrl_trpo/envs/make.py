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
    except (gym.error.Error, ImportError, TypeError, ValueError) as e:  # ImportError: mod:Env-v0
        raise UserError(f"env.id={cfg.id!r} cannot be made: {_first_line(e)}") from None
    if env.spec is None or env.spec.max_episode_steps is None:
        env.close()
        raise UserError(
            f"env.id={cfg.id!r} has no time limit: batches are whole episodes, so set "
            "env.max_episode_steps"
        )
    return env


def _first_line(error: BaseException) -> str:
    text = str(error).strip()
    return text.splitlines()[0] if text else type(error).__name__


def check_first_step(env: gym.Env, cfg: EnvSettings) -> None:
    """Reset ``env`` and take one step, so that an env that fails as it plays (a ``render_mode``
    without its renderer, ``env.kwargs`` its constructor takes but its steps cannot use) is
    refused in one line before a run writes anything."""
    try:
        env.reset(seed=0)
        env.action_space.seed(0)
        env.step(env.action_space.sample())
    except Exception as e:  # any env's own error: the env, as configured, cannot play
        kwargs = f" with env.kwargs={dict(cfg.kwargs)}" if cfg.kwargs else ""
        raise UserError(
            f"env.id={cfg.id!r}{kwargs} fails on its first step: {type(e).__name__}: "
            f"{_first_line(e)}"
        ) from None
