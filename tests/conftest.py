"""Shared fixtures: one torch thread, and CartPole-v0 (the thesis's main env) as runs make it."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator

import gymnasium as gym
import pytest
import torch


@pytest.fixture(autouse=True)
def environment_as_it_was() -> Iterator[None]:
    """Each test leaves the environment as it found it: the CLI run in process sets variables
    for itself (``HYDRA_FULL_ERROR``), which would reach a later test's subprocesses."""
    before = dict(os.environ)
    yield
    if dict(os.environ) != before:
        os.environ.clear()
        os.environ.update(before)


@pytest.fixture(autouse=True, scope="session")
def one_torch_thread() -> Iterator[None]:
    """Tiny tensors: extra threads only contend for the (shared) cores, as in the runs."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture
def make_cartpole() -> Iterator[Callable[[int], gym.Env]]:
    """``seed -> env``: a CartPole-v0 without the passive checker, seeded once; closed after."""
    envs: list[gym.Env] = []

    def make(seed: int) -> gym.Env:
        env = gym.make("CartPole-v0", disable_env_checker=True)
        env.reset(seed=seed)
        envs.append(env)
        return env

    yield make
    for env in envs:
        env.close()
