"""The checks of a run that need its env but neither torch nor a policy: room for its sub-envs
in this machine's memory, and a WGPPI distance its action space has. A run's preflight makes
them (:func:`hrl_trpo.app.run.preflight`), and the command line makes them for every env of a
sweep before anything is written (:func:`hrl_trpo.app.cli.check_env`), without importing torch."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
from gymnasium.spaces import Box, Space

from hrl_trpo.config import ConfigError
from hrl_trpo.shared import UserError

SUBENV_BYTES = 16 * 1024
"""The memory of one sub-env besides its episode, rounded up from what a run's peak resident
memory grows by per sub-env: about 9 KB for a gymnasium CartPole (:class:`GymVector`), about
4 KB in the array backends."""


def available_memory() -> int | None:
    """The memory this machine has available (``MemAvailable`` of ``/proc/meminfo``), in bytes;
    None where it is not known."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def env_memory(env_cfg: Any, env: gym.Env) -> int:
    """Bytes ``env.num_envs`` sub-envs may hold: each its env and a whole episode on the
    sampler's tape (observation, reward and action of every step, 8 bytes each, twice over for
    the tape's growth by copying)."""
    steps = env.spec.max_episode_steps if env.spec is not None else None
    width = math.prod(env.observation_space.shape or (1,)) + 1
    width += math.prod(env.action_space.shape or (1,))
    return env_cfg.num_envs * (SUBENV_BYTES + 2 * 8 * width * (steps or 1))


def have_text(available: int) -> str:
    return f"and this machine has {available / 2**30:.1f} GiB available"


def check_env_room(env_cfg: Any, env: gym.Env, available: int | None) -> None:
    """Refuse sub-envs that would not fit in ``available`` bytes (None: not known, not checked),
    naming the keys that size them."""
    if available is None:
        return
    envs = env_memory(env_cfg, env)
    if envs > available:
        steps = env.spec.max_episode_steps if env.spec is not None else None
        n = env_cfg.num_envs
        episodes = f"episodes of up to env.max_episode_steps={steps} steps"
        what = f"env.num_envs={n} is invalid: {n} sub-envs" if n > 1 else "one env"
        raise ConfigError(
            f"{what} with {episodes} may need about {envs / 2**30:.1f} GiB, {have_text(available)}"
        )


BATCH_VALUES = 4
"""Values a batch holds per step besides its observation and action: its reward, return,
advantage and time index."""


def batch_memory(algo: Any, env: gym.Env) -> tuple[list[str], int]:
    """The keys that size the batches a run holds at once, and the bytes those may take: each
    step's observation, action and :data:`BATCH_VALUES`, 8 bytes each, twice over for the copies
    an update makes; WGPPI keeps ``algo.memory`` earlier batches besides the current one. A run
    whose batches are not sized in steps (Alg. 3 and 4 update at episode ends) holds none:
    ``([], 0)``."""
    key = "batch_steps"
    if key not in algo:
        return [], 0
    width = math.prod(env.observation_space.shape or (1,)) + BATCH_VALUES
    width += math.prod(env.action_space.shape or (1,))
    keys, batches = [key], 1
    if "memory" in algo:
        keys, batches = [key, "memory"], 1 + int(algo.memory)
    return keys, 2 * 8 * width * int(algo[key]) * batches


def check_batch_room(algo: Any, env: gym.Env, available: int | None) -> None:
    """Refuse batches that would not fit in ``available`` bytes (None: not known, not checked),
    naming the keys that size them: a batch no machine can hold is a typo, not a run to start."""
    keys, needed = batch_memory(algo, env)
    if available is None or needed <= available:
        return
    named = " with ".join(f"algo.{k}={algo[k]}" for k in keys)
    raise ConfigError(
        f"{named} is invalid: its batches may need about {needed / 2**30:.3g} GiB, "
        f"{have_text(available)}"
    )


def check_distance(algo: Any, env_id: str, action_space: Space) -> None:
    """WGPPI's ``wasserstein2`` distance is defined for Gaussian policies only."""
    if algo.get("distance") == "wasserstein2" and not isinstance(action_space, Box):
        raise UserError(
            f"algo.distance='wasserstein2' needs continuous actions; {env_id} has {action_space}"
        )
