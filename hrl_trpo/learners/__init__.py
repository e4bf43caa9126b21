"""The algorithms, each a learner plugged into the one loop (:func:`hrl_trpo.learners.loop.train`),
by ``algo.name``."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import gymnasium as gym
import numpy as np
from omegaconf import DictConfig

from hrl_trpo.learners.base import Learner
from hrl_trpo.learners.centred import CentredLearner
from hrl_trpo.learners.first_order import FirstOrderLearner, FirstOrderWGPPILearner
from hrl_trpo.learners.flat import TRPOLearner
from hrl_trpo.learners.hier import HierLearner
from hrl_trpo.learners.hier_wgppi import HierWGPPILearner

if TYPE_CHECKING:
    import torch

    from hrl_trpo.lazy import SeededGenerator

MakeLearner = Callable[
    [DictConfig, gym.Env, np.random.Generator, "torch.Generator | SeededGenerator"], Learner
]

LEARNERS: dict[str, MakeLearner] = {
    "vanilla": TRPOLearner,
    "knn": TRPOLearner,
    "linear": TRPOLearner,
    "mlp": TRPOLearner,
    "wgppi": TRPOLearner,
    "centred": CentredLearner,
    "hier": HierLearner,
    "hier_wgppi": HierWGPPILearner,
    "hier_wgppi_control": HierWGPPILearner,  # memory 1: plain TRPO steps
    "reinforce": FirstOrderLearner,
    "ppo": FirstOrderLearner,
    "ppo_kl": FirstOrderLearner,
    "wgppi_reinforce": FirstOrderWGPPILearner,
    "wgppi_ppo": FirstOrderWGPPILearner,
}
"""``algo.name`` -> ``(cfg, env, rng, generator) -> learner``."""
