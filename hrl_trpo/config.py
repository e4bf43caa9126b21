"""Typed config schemas (registered in Hydra's ConfigStore) and the checks types cannot express.

A wrong key, a wrong type or an unknown group option fails at composition; a wrong *value*
(``algo.delta=-1``) fails in :func:`validate` with one line naming it.
"""

from __future__ import annotations

import dataclasses
import secrets
from dataclasses import dataclass, field
from typing import Any

from hydra.core.config_store import ConfigStore
from hydra.errors import CompactHydraException
from omegaconf import MISSING, SI, DictConfig, OmegaConf

ADVANTAGE_NORMS = ("none", "center", "standardize")
BASELINES = ("none", "knn", "linear", "mlp")
DISTANCES = ("symmetric_kl", "jensen_shannon", "total_variation", "wasserstein2")
OPTION_CHOICES = ("first_episode", "every_episode")


class ConfigError(CompactHydraException):
    """A user mistake in the configuration: Hydra prints just this message and exits 1."""


@dataclass
class EnvConfig:
    id: str = MISSING
    max_episode_steps: int | None = None
    kwargs: dict[str, Any] = field(default_factory=dict)  # passed to the env's constructor


@dataclass
class PolicyConfig:
    hidden_units: int = 10
    init_log_std: float = 0.0


@dataclass
class TRPOConfig:
    """Alg. 1 hyperparameters (SPEC 1)."""

    name: str = MISSING
    batch_steps: int = 5000
    delta: float = 0.01
    gamma: float = 0.99
    cg_iters: int = 10
    cg_damping: float = 1e-5
    backtrack_ratio: float = 0.8
    max_backtracks: int = 15
    advantage_norm: str = "none"


@dataclass
class BaselineTRPOConfig(TRPOConfig):
    """TRPO with ``A = Q - b(s)``: the KNN baseline of thesis 3.2 or a parametric one (SPEC 3)."""

    baseline: str = "knn"
    k: int = 50
    alpha: float = 10.0
    leave_one_out: bool = False


@dataclass
class WGPPIConfig(BaselineTRPOConfig):
    """WGPPI-TRPO (thesis 3.3, Alg. 2): gradients of the last ``memory`` batches, weighted by
    ``softmax(-beta d)`` of their policy distance ``d`` to the current policy."""

    baseline: str = "none"
    delta: float = 0.001
    beta: float = 500.0
    memory: int = 50
    distance: str = "symmetric_kl"


@dataclass
class HierConfig(TRPOConfig):
    """Hierarchical TRPO (thesis 4.2): Alg. 3 (``hier``: ``outer_steps``, ``option_choice``) and
    Alg. 4 (``hier_wgppi``: ``sub_buffer``, ``gate_buffer``, ``memory``, ``beta``, ``distance``).
    Sub-policies step within ``delta_sub``, the gating within ``delta_option``; both default to
    ``delta``, so one ``algo.delta`` sets every method of a mixed sweep. ``prune_threshold > 0``
    prunes starved options (thesis ch. 5)."""

    batch_steps: int = 100
    delta: float = 0.001
    options: int = 2
    delta_sub: float = SI("${.delta}")
    delta_option: float = SI("${.delta}")
    outer_steps: int = 50
    option_choice: str = "first_episode"
    sub_buffer: int = 100
    gate_buffer: int = 50
    memory: int = 50
    beta: float = 50.0
    distance: str = "symmetric_kl"
    prune_threshold: float = 0.0
    prune_min_updates: int = 10


@dataclass
class Config:
    algo: TRPOConfig = MISSING
    env: EnvConfig = MISSING
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    seed: int = 0
    iterations: int = 100
    torch_threads: int = 1
    progress_interval_s: float = 10.0


def register_configs() -> None:
    cs = ConfigStore.instance()
    cs.store(name="base_config", node=Config)
    cs.store(group="algo", name="trpo_schema", node=TRPOConfig)
    cs.store(group="algo", name="baseline_schema", node=BaselineTRPOConfig)
    cs.store(group="algo", name="wgppi_schema", node=WGPPIConfig)
    cs.store(group="algo", name="hier_schema", node=HierConfig)
    cs.store(group="env", name="env_schema", node=EnvConfig)


if not OmegaConf.has_resolver("uid"):
    # One random token per launch (cached, and copied into every job of a sweep), so two sweeps
    # started in the same second never share an output directory.
    OmegaConf.register_new_resolver("uid", lambda: secrets.token_hex(3), use_cache=True)

register_configs()


def _check(ok: bool, key: str, value: Any, rule: str) -> None:
    if not ok:
        raise ConfigError(f"{key}={value!r} is invalid: {rule}")


def _check_choice(value: str, key: str, choices: tuple[str, ...]) -> None:
    _check(value in choices, key, value, f"must be one of {', '.join(choices)}")


def _check_keys(node: DictConfig, prefix: str) -> None:
    """Keys forced in with ``+key=...`` bypass the schema; reject those the schema lacks."""
    schema = OmegaConf.get_type(node)
    if dataclasses.is_dataclass(schema):
        known = {f.name for f in dataclasses.fields(schema)}
        for key in node:
            if key not in known:
                raise ConfigError(f"{prefix}{key} is not a known key of {schema.__name__}")


def validate(cfg: DictConfig) -> None:
    """Reject keys and values no run can use, naming the key and the value."""
    for name in ("algo", "env", "policy"):
        _check_keys(cfg[name], f"{name}.")
    _check_keys(cfg, "")
    a = cfg.algo
    _check(a.batch_steps > 0, "algo.batch_steps", a.batch_steps, "must be > 0")
    _check(a.delta > 0, "algo.delta", a.delta, "must be > 0")
    _check(0 < a.gamma <= 1, "algo.gamma", a.gamma, "must be in (0, 1]")
    _check(a.cg_iters >= 1, "algo.cg_iters", a.cg_iters, "must be >= 1")
    _check(a.cg_damping >= 0, "algo.cg_damping", a.cg_damping, "must be >= 0")
    _check(
        0 < a.backtrack_ratio < 1, "algo.backtrack_ratio", a.backtrack_ratio, "must be in (0, 1)"
    )
    _check(a.max_backtracks >= 1, "algo.max_backtracks", a.max_backtracks, "must be >= 1")
    _check_choice(a.advantage_norm, "algo.advantage_norm", ADVANTAGE_NORMS)
    if "baseline" in a:
        _check_choice(a.baseline, "algo.baseline", BASELINES)
        _check(a.k >= 1, "algo.k", a.k, "must be >= 1")
        _check(a.alpha >= 0, "algo.alpha", a.alpha, "must be >= 0")
    if "memory" in a:
        _check(a.memory >= 1, "algo.memory", a.memory, "must be >= 1")
        _check(a.beta >= 0, "algo.beta", a.beta, "must be >= 0 (inf gives vanilla TRPO)")
        _check_choice(a.distance, "algo.distance", DISTANCES)
    if "options" in a:
        _check(a.options >= 1, "algo.options", a.options, "must be >= 1")
        _check(a.delta_sub > 0, "algo.delta_sub", a.delta_sub, "must be > 0")
        _check(a.delta_option > 0, "algo.delta_option", a.delta_option, "must be > 0")
        _check(a.outer_steps >= 1, "algo.outer_steps", a.outer_steps, "must be >= 1")
        _check(a.sub_buffer >= 1, "algo.sub_buffer", a.sub_buffer, "must be >= 1")
        _check(a.gate_buffer >= 1, "algo.gate_buffer", a.gate_buffer, "must be >= 1")
        _check_choice(a.option_choice, "algo.option_choice", OPTION_CHOICES)
        _check(
            0 <= a.prune_threshold < 1,
            "algo.prune_threshold",
            a.prune_threshold,
            "must be in [0, 1) (0 turns pruning off)",
        )
        _check(
            a.prune_min_updates >= 0, "algo.prune_min_updates", a.prune_min_updates, "must be >= 0"
        )
        _check(
            a.distance != "wasserstein2",
            "algo.distance",
            a.distance,
            "undefined for the categorical gating network",
        )
    _check(cfg.iterations >= 1, "iterations", cfg.iterations, "must be >= 1")
    _check(cfg.torch_threads >= 1, "torch_threads", cfg.torch_threads, "must be >= 1")
    _check(cfg.policy.hidden_units >= 1, "policy.hidden_units", cfg.policy.hidden_units, ">= 1")
