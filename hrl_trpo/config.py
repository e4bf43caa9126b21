"""Typed config schemas (registered in Hydra's ConfigStore) and the checks types cannot express.

A wrong key, a wrong type or an unknown group option fails at composition; a wrong *value*
(``algo.delta=-1``) fails in :func:`validate` with one line naming it. The launchers' and the
sweepers' schemas are their plugins' (``hydra_plugins/*/config.py``).
"""

from __future__ import annotations

import dataclasses
import math
import secrets
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any

from hydra.core.config_store import ConfigStore
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.errors import CompactHydraException, OverrideParseException
from omegaconf import MISSING, SI, DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from hrl_trpo.shared import UserError
from hrl_trpo.sweeps.objective import OBJECTIVES

ADVANTAGE_NORMS = ("none", "center", "standardize")
BASELINES = ("none", "knn", "linear", "mlp")
OPTIMISERS = ("adam", "sgd")  # algo.optimiser of the first-order algorithms
WGPPI_READINGS = ("gradient", "surrogate")  # algo.wgppi_reading of WGPPI's first-order algorithms
DISTANCES = ("symmetric_kl", "jensen_shannon", "total_variation", "wasserstein2")
OPTION_CHOICES = ("first_episode", "every_episode")
M_COUNTS = ("episodes", "steps")  # algo.m_counts of Alg. 3
SCHEDULES = ("constant", "linear")  # algo.lr_schedule, algo.clip_schedule of ppo_rollout
ON_FAULT = ("fail", "drop")  # env.on_fault (hrl_trpo.learners.loop)
RECORD_FREE = ("progress_interval_s", "checkpoint_interval_s", "resume", "objective")
"""Top-level keys that never change a run's records: a resumed run may differ from its start in
these, and the report never tells runs apart by them (conf/config.yaml keeps them out of job
directory names too)."""


def _conf_dir() -> Path:
    """The Hydra config directory: ``hrl_trpo/conf`` in an installed wheel, else the
    repository's top-level ``conf/`` (a source checkout or an editable install)."""
    here = Path(__file__).resolve().parent
    for candidate in (here / "conf", here.parent / "conf"):
        if (candidate / "config.yaml").is_file():
            return candidate
    raise FileNotFoundError(f"no conf/config.yaml next to or inside {here}")


CONF_DIR = _conf_dir()


class ConfigError(CompactHydraException, UserError):
    """A value of the configuration no run can use, found by :func:`validate` or at the Hydra
    edge (the CLI, the callbacks, the launchers, the search): a
    :class:`hrl_trpo.shared.UserError` that Hydra, reporting it, prints as just this message.
    The edges catch ``UserError``, so they catch these and what the lower layers raise alike."""


def typed(value: Any) -> str:
    """A default as a user types it in an override (``key=<this>``): YAML's spellings, every
    digit of a float kept, ``(required)`` for a key without one."""
    if value is MISSING or value == MISSING:
        return "(required)"
    if isinstance(value, Enum):
        return str(value.value)
    if isinstance(value, bool):
        return "true" if value else "false"
    if value is None:
        return "null"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}: {typed(v)}" for k, v in value.items()) + "}"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(typed(v) for v in value) + "]"
    return str(value)


@dataclass
class EnvConfig:
    id: str = MISSING
    max_episode_steps: int | None = None
    kwargs: dict[str, Any] = field(default_factory=dict)  # passed to the env's constructor
    num_envs: int = 1  # sub-envs stepped together in one run; 1 is one env played in turn
    on_fault: str = "fail"  # an episode with a non-finite or huge value: fail the run, or drop it


@dataclass
class PolicyConfig:
    hidden_units: int = 10
    init_log_std: float = 0.0
    # linear-softmax policies (sub-policies too; the gating network starts uniform): 0 is the
    # zero init [reading], > 0 draws each parameter from N(0, init_scale^2)
    init_scale: float = 0.0


@dataclass
class AlgoConfig:
    """What every algorithm has. ``name`` is fixed by the schema: the algorithm is chosen with
    ``algo=...``, never by editing ``algo.name``."""

    name: str = MISSING
    gamma: float = 0.99  # [reading] rllab's default; the thesis does not give gamma
    advantage_norm: str = "none"  # A = Q, as "vanilla TRPO without baseline"


@dataclass
class StepConfig(AlgoConfig):
    """Alg. 1's trust-region step (SPEC 1), shared by every TRPO algorithm."""

    delta: float = 0.01
    cg_iters: int = 10
    cg_damping: float = 1e-5
    backtrack_ratio: float = 0.8
    max_backtracks: int = 15


@dataclass
class KNNKeys:
    """The KNN baseline of thesis 3.2 (eq. 3.6, SPEC 3)."""

    k: int = 50
    alpha: float = 10.0
    leave_one_out: bool = False  # [reading] the thesis includes the sample itself


@dataclass
class WGPPIKeys:
    """WGPPI (thesis 3.3, Alg. 2): gradients of the last ``memory`` batches, weighted by
    ``softmax(-beta d)`` of their policy distance ``d`` to the current policy."""

    memory: int = 50
    beta: float = 500.0
    distance: str = "symmetric_kl"


@dataclass
class VanillaConfig(StepConfig):
    """Vanilla TRPO (Alg. 1): ``A = Q``, batches of whole episodes of >= ``batch_steps``."""

    name: str = "vanilla"
    batch_steps: int = 5000


@dataclass
class KNNConfig(VanillaConfig, KNNKeys):
    """TRPO with the KNN baseline ``A = Q - b(s)`` (thesis 3.2)."""

    name: str = "knn"


@dataclass
class LinearConfig(VanillaConfig):
    """TRPO with rllab's linear feature baseline."""

    name: str = "linear"


@dataclass
class MLPConfig(VanillaConfig):
    """TRPO with a fitted MLP value baseline."""

    name: str = "mlp"


@dataclass
class WGPPIConfig(VanillaConfig, KNNKeys, WGPPIKeys):
    """WGPPI-TRPO (Alg. 2), with any baseline (``k``, ``alpha``, ``leave_one_out`` apply to
    ``baseline=knn`` only)."""

    name: str = "wgppi"
    batch_steps: int = 100
    delta: float = 0.001
    baseline: str = "none"


@dataclass
class CentredConfig(VanillaConfig):
    """Advantage-centred TRPO, ``A = Q - mean(Q)``: README "Adding an algorithm"."""

    name: str = "centred"


@dataclass
class HierKeys:
    """Hierarchical TRPO (thesis 4.2): ``options`` sub-policies under a gating network.
    Sub-policies step within ``delta_sub``, the gating within ``delta_option``; both default to
    ``delta``, so one ``algo.delta`` sets every method of a mixed sweep. ``prune_threshold > 0``
    prunes starved options (thesis ch. 5)."""

    options: int = 2
    delta_sub: float = SI("${.delta}")
    delta_option: float = SI("${.delta}")
    prune_threshold: float = 0.0
    prune_min_updates: int = 10


@dataclass
class HierConfig(StepConfig, HierKeys):
    """Vanilla hierarchical TRPO (Alg. 3): one option per outer step of M whole episodes, as the
    pseudo-code counts (line 6, "If done: reset environment, j++"), M = ``batch_episodes``
    **[reading]**; or, with ``m_counts=steps``, of >= ``batch_steps`` steps. A gating update
    every ``outer_steps`` (N) outer steps."""

    name: str = "hier"
    delta: float = 0.001
    m_counts: str = "episodes"  # what Alg. 3's M counts: episodes (the pseudo-code) or steps
    batch_episodes: int = 5  # M with m_counts=episodes: ~100 steps at the start on CartPole
    batch_steps: int = 100  # M with m_counts=steps
    outer_steps: int = 50
    option_choice: str = "first_episode"


@dataclass
class HierWGPPIConfig(StepConfig, HierKeys, WGPPIKeys):
    """WGPPI-hierarchical TRPO (Alg. 4): sub-policy and gating buffers of ``sub_buffer`` and
    ``gate_buffer`` samples; ``beta`` = the Fig. 4.2 caption's "alpha size of 50" **[reading]**.
    Updates fire at episode ends; ``record_steps`` is only how often an ``/iteration`` record is
    written (whole episodes of >= that many steps)."""

    name: str = "hier_wgppi"
    delta: float = 0.001
    record_steps: int = 100
    sub_buffer: int = 100
    gate_buffer: int = 50
    beta: float = 50.0


@dataclass
class HierWGPPIControlConfig(HierWGPPIConfig):
    """Fig. 4.2's control arm: Alg. 4 as ``hier_wgppi`` (per-step options, per-option buffers,
    the same updates) with plain TRPO steps: a gradient memory of 1 leaves WGPPI's weighting only
    the current gradient. Against it, a comparison isolates what WGPPI does in Alg. 4."""

    name: str = "hier_wgppi_control"
    memory: int = 1


@dataclass
class FirstOrderConfig(AlgoConfig, KNNKeys):
    """A first-order policy gradient (beyond the thesis): ``A = Q - b(s)`` with any ``baseline``
    on whole-episode batches of >= ``batch_steps``, then ``epochs`` passes of ``optimiser``
    (adam|sgd) at ``lr`` over minibatches of ``minibatch_size`` states (0: the whole batch).
    Gradient-norm clipping (``max_grad_norm``) and an entropy bonus (``entropy_coef``): 0, off."""

    batch_steps: int = 5000  # [reading] vanilla TRPO's batch
    baseline: str = "none"
    gae_lambda: float = 1.0  # 1: A = Q - b(s); < 1: GAE(lambda) with the baseline as V
    optimiser: str = "adam"  # [reading]
    lr: float = 0.01  # [reading]
    epochs: int = 1
    minibatch_size: int = 0  # 0: the whole batch
    max_grad_norm: float = 0.0
    entropy_coef: float = 0.0


@dataclass
class ReinforceConfig(FirstOrderConfig):
    """REINFORCE (thesis 2.2.1): ascent on ``mean[log pi * A]``, one full-batch step a batch."""

    name: str = "reinforce"


@dataclass
class PPOBaseConfig(FirstOrderConfig):
    """What PPO's two objectives share: Stable-Baselines3's PPO optimisation **[reading]**."""

    lr: float = 3e-4  # [reading] Stable-Baselines3's PPO default
    epochs: int = 10  # [reading] Stable-Baselines3's PPO default
    minibatch_size: int = 64  # [reading] Stable-Baselines3's PPO default


@dataclass
class PPOConfig(PPOBaseConfig):
    """PPO with the clipped objective (eq. 2.15), ``clip`` its epsilon ("usually 0.1 or 0.2")."""

    name: str = "ppo"
    clip: float = 0.2


@dataclass
class PPOKLConfig(PPOBaseConfig):
    """PPO with the adaptive KL penalty (eq. 2.14): ``kl_coef`` (the thesis's alpha) to start,
    halved after a batch whose KL is below ``kl_target / 1.5``, doubled above ``1.5 kl_target``."""

    name: str = "ppo_kl"
    kl_coef: float = 1.0  # [reading] the PPO paper's
    kl_target: float = 0.01  # [reading] the PPO paper's


@dataclass
class FirstOrderWGPPIKeys(WGPPIKeys):
    """WGPPI (Alg. 2, eqs. 3.7-3.9) in a first-order step: with ``wgppi_reading=gradient`` the
    memory's raw gradients, weighted (eq. 3.9), join the current batch's in every gradient step;
    with ``surrogate``, each earlier batch's own objective (its ratios to its ``pi_theta_j``)
    does, weighted (docs/readings.md)."""

    wgppi_reading: str = "gradient"  # [reading] eq. 3.9's raw gradients, as Alg. 2 stores them


@dataclass
class WGPPIReinforceConfig(ReinforceConfig, FirstOrderWGPPIKeys):
    """REINFORCE with WGPPI (beyond the thesis): eq. 3.9's weighted gradient in its step."""

    name: str = "wgppi_reinforce"


@dataclass
class WGPPIPPOConfig(PPOConfig, FirstOrderWGPPIKeys):
    """PPO (eq. 2.15) with WGPPI (beyond the thesis): every minibatch step maximises ``w_n``
    times the minibatch's clipped surrogate plus, for each earlier batch j, ``w_j`` times its
    whole clipped surrogate with its own ratios ``pi_theta / pi_theta_j``."""

    name: str = "wgppi_ppo"
    wgppi_reading: str = "surrogate"  # [reading] PPO's objective is its clipped surrogate


@dataclass
class PPORolloutConfig(AlgoConfig):
    """PPO as Stable-Baselines3 runs it (beyond the thesis: our PPO's external anchor): each
    iteration ``n_steps`` steps of every one of ``env.num_envs`` sub-envs, episodes carried
    across iterations (a sub-env restarts when its episode ends), a truncated episode's last
    reward plus ``gamma V(s_T)``; GAE(``gae_lambda``) with a value net; then ``epochs`` passes
    of one Adam (eps 1e-5) over both networks in shuffled minibatches of ``minibatch_size``,
    loss ``-clipped surrogate (eq. 2.15) - ent_coef H + vf_coef MSE(R, V)``, the gradient's norm
    clipped to ``max_grad_norm`` (0: off). ``lr`` and ``clip`` follow ``lr_schedule`` and
    ``clip_schedule`` (linear: to 0 over the run's ``iterations``). sb3's ``MlpPolicy``:
    separate tanh MLPs of ``net_arch`` for the policy and the value (``policy.*`` unused).
    ``normalize_obs`` / ``normalize_reward``: sb3's ``VecNormalize``. ``advantage_norm``:
    ``standardize`` per minibatch (sb3's), or ``none``. Defaults: sb3's PPO."""

    name: str = "ppo_rollout"
    advantage_norm: str = "standardize"  # per minibatch, sample std + 1e-8: sb3's
    n_steps: int = 2048
    minibatch_size: int = 64
    epochs: int = 10
    gae_lambda: float = 0.95
    lr: float = 3e-4
    lr_schedule: str = "constant"  # constant | linear (to 0 over the run)
    clip: float = 0.2
    clip_schedule: str = "constant"  # constant | linear (to 0 over the run)
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    net_arch: list[int] = field(default_factory=lambda: [64, 64])
    normalize_obs: bool = False
    normalize_reward: bool = False


ROLLOUT_SCHEMAS: dict[str, type[AlgoConfig]] = {PPORolloutConfig.name: PPORolloutConfig}
"""Algorithms on fixed-length rollouts (:mod:`hrl_trpo.learners.rollout`), outside the episode
loop: registered as ``algo/<name>_schema`` like :data:`ALGO_SCHEMAS`, run by their own loop."""


ALGO_SCHEMAS: dict[str, type[AlgoConfig]] = {
    schema.name: schema
    for schema in (
        VanillaConfig,
        KNNConfig,
        LinearConfig,
        MLPConfig,
        WGPPIConfig,
        CentredConfig,
        HierConfig,
        HierWGPPIConfig,
        HierWGPPIControlConfig,
        ReinforceConfig,
        PPOConfig,
        PPOKLConfig,
        WGPPIReinforceConfig,
        WGPPIPPOConfig,
    )
}
"""``algo=<name>``'s schema; ``conf/algo/<name>.yaml`` extends ``<name>_schema``."""


@dataclass
class Config:
    algo: AlgoConfig = MISSING
    env: EnvConfig = MISSING
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    seed: int = 0
    iterations: int = 100
    torch_threads: int = 1
    progress_interval_s: float = 10.0
    # a checkpoint (for resume=true) after an iteration this long after the last; null: none
    checkpoint_interval_s: float | None = 60.0
    resume: bool = False  # continue a killed run (or sweep) in its directory; skip finished ones
    # what the run returns to Hydra and writes to objective.json (a search optimises it)
    objective: str = "auc"  # auc | final | iters_to_threshold | steps_to_threshold


def register_configs() -> None:
    """The schemas above, in Hydra's ConfigStore; and the plugins' (``hydra/launcher=groups``,
    ``hydra/sweeper=search``, ...), which each plugin's ``config`` module registers as it is
    imported: importing them here makes the configs compose even where an install hides the
    plugins from Hydra's discovery (docs/sweeps.md)."""
    import hydra_plugins.hrl_trpo_launcher.config
    import hydra_plugins.hrl_trpo_sweeper.config  # noqa: F401

    cs = ConfigStore.instance()
    cs.store(name="base_config", node=Config)
    for name, schema in {**ALGO_SCHEMAS, **ROLLOUT_SCHEMAS}.items():
        cs.store(group="algo", name=f"{name}_schema", node=schema)
    cs.store(group="env", name="env_schema", node=EnvConfig)


if not OmegaConf.has_resolver("uid"):
    # One random token per launch (cached, and copied into every job of a sweep), so two sweeps
    # started in the same second never share an output directory.
    OmegaConf.register_new_resolver("uid", lambda: secrets.token_hex(3), use_cache=True)

register_configs()


def flatten_config(config: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """A nested config as ``{"algo.delta": 0.01, ...}`` (lists as tuples: hashable)."""
    out: dict[str, Any] = {}
    for key, value in config.items():
        if isinstance(value, Mapping):
            out |= flatten_config(value, f"{prefix}{key}.")
        else:
            out[f"{prefix}{key}"] = tuple(value) if isinstance(value, list) else value
    return out


def with_schema_defaults(config: Mapping[str, Any]) -> dict[str, Any]:
    """A logged config with the keys added to the schema since it was logged, at their schema
    defaults: a run logged before a setting existed ran as its default (the thesis-faithful
    behaviour a new setting keeps), so resume and the report treat it so."""
    node = config.get("algo")
    algo = ALGO_SCHEMAS.get(str(node.get("name"))) if isinstance(node, Mapping) else None
    if algo is None:  # not a run's config: nothing to complete
        return dict(config)
    defaults = OmegaConf.to_container(OmegaConf.structured(Config))
    defaults["env"] = OmegaConf.to_container(OmegaConf.structured(EnvConfig))
    defaults["algo"] = OmegaConf.to_container(OmegaConf.structured(algo))
    return _merge_missing(dict(config), defaults)


def _merge_missing(config: dict[str, Any], defaults: Mapping[str, Any]) -> dict[str, Any]:
    for key, value in defaults.items():
        if key not in config:
            if value != "???":
                config[key] = value
        elif isinstance(value, Mapping) and isinstance(config[key], Mapping):
            config[key] = _merge_missing(dict(config[key]), value)
    return config


def _check(ok: bool, key: str, value: Any, rule: str) -> None:
    if not ok:
        raise ConfigError(f"{key}={value!r} is invalid: {rule}")


def _check_choice(value: str, key: str, choices: tuple[str, ...]) -> None:
    _check(value in choices, key, value, f"must be one of {', '.join(choices)}")


def _check_keys(node: DictConfig, prefix: str) -> None:
    """Keys forced in with ``+key=...`` bypass the schema, as ``~key`` deletes one of its
    keys: reject both."""
    schema = OmegaConf.get_type(node)
    if dataclasses.is_dataclass(schema):
        known = [f.name for f in dataclasses.fields(schema)]
        for key in node:
            if key not in known:
                raise ConfigError(f"{prefix}{key} is not a known key of {schema.__name__}")
        present = set(node.keys())  # a key at ??? is there, though ``in`` says not
        for key in known:
            if key not in present:
                raise ConfigError(
                    f"{prefix}{key} is missing: {schema.__name__}'s keys cannot be deleted "
                    f"(~{prefix}{key})"
                )


def _positive_int(a: DictConfig, key: str, least: int = 1) -> None:
    _check(a[key] >= least, f"algo.{key}", a[key], f"must be >= {least}")


def _finite_positive(a: DictConfig, key: str) -> None:
    _check(0 < a[key] < math.inf, f"algo.{key}", a[key], "must be finite and > 0")


def _check_step(a: DictConfig) -> None:
    """The trust-region step's values (SPEC 1)."""
    _finite_positive(a, "delta")
    _positive_int(a, "cg_iters")
    _check(0 <= a.cg_damping < math.inf, "algo.cg_damping", a.cg_damping, "must be finite, >= 0")
    _check(
        0 < a.backtrack_ratio < 1, "algo.backtrack_ratio", a.backtrack_ratio, "must be in (0, 1)"
    )
    _positive_int(a, "max_backtracks")
    most = math.ceil(math.log(2.0**-52) / math.log(a.backtrack_ratio))
    _check(
        a.max_backtracks <= most,
        "algo.max_backtracks",
        a.max_backtracks,
        f"must be <= {most} with algo.backtrack_ratio={a.backtrack_ratio}: its {most}th power is "
        "below float64's resolution, so more backtracks leave the parameters as they are",
    )


def _check_first_order(a: DictConfig) -> None:
    """A first-order step's values (REINFORCE, PPO)."""
    _check_choice(a.optimiser, "algo.optimiser", OPTIMISERS)
    _finite_positive(a, "lr")
    _positive_int(a, "epochs")
    _positive_int(a, "minibatch_size", 0)
    _check(0 <= a.gae_lambda <= 1, "algo.gae_lambda", a.gae_lambda, "must be in [0, 1]")
    _check(
        a.gae_lambda == 1 or a.baseline != "none",
        "algo.gae_lambda",
        a.gae_lambda,
        "needs a value function: algo.baseline=linear|mlp|knn",
    )
    for key in ("max_grad_norm", "entropy_coef"):
        _check(0 <= a[key] < math.inf, f"algo.{key}", a[key], "must be finite, >= 0 (0: off)")
    for key in ("clip", "kl_target"):
        if key in a:
            _finite_positive(a, key)
    if "kl_coef" in a:
        _check(0 <= a.kl_coef < math.inf, "algo.kl_coef", a.kl_coef, "must be finite, >= 0")


def _check_rollout(a: DictConfig) -> None:
    """PPO on fixed-length rollouts (:class:`PPORolloutConfig`)."""
    for key in ("n_steps", "minibatch_size", "epochs"):
        _positive_int(a, key)
    for key in ("lr", "clip"):
        _finite_positive(a, key)
    for key in ("lr_schedule", "clip_schedule"):
        _check_choice(a[key], f"algo.{key}", SCHEDULES)
    _check(0 <= a.gae_lambda <= 1, "algo.gae_lambda", a.gae_lambda, "must be in [0, 1]")
    for key in ("ent_coef", "vf_coef", "max_grad_norm"):
        _check(0 <= a[key] < math.inf, f"algo.{key}", a[key], "must be finite, >= 0")
    _check(
        all(units >= 1 for units in a.net_arch), "algo.net_arch", list(a.net_arch),
        "every layer needs >= 1 unit",
    )  # fmt: skip
    _check_choice(a.advantage_norm, "algo.advantage_norm", ("none", "standardize"))


def _check_algo(a: DictConfig) -> None:
    """The algorithm's name is its schema's, and every value is one the algorithm can use."""
    schema = OmegaConf.get_type(a)
    expected = getattr(schema, "name", None)
    if a.name != expected:
        raise ConfigError(
            f"algo.name={a.name!r} does not match the chosen algo={expected}: choose the algorithm "
            f"with algo={a.name}, not by renaming it"
        )
    _check(0 < a.gamma <= 1, "algo.gamma", a.gamma, "must be in (0, 1]")
    if issubclass(schema, StepConfig):
        _check_step(a)
    if issubclass(schema, FirstOrderConfig):
        _check_first_order(a)
    if issubclass(schema, PPORolloutConfig):
        _check_rollout(a)
    _check_choice(a.advantage_norm, "algo.advantage_norm", ADVANTAGE_NORMS)
    for key in ("batch_steps", "record_steps", "outer_steps", "sub_buffer", "gate_buffer"):
        if key in a:
            _positive_int(a, key)
    _check_baseline(a, schema)
    if issubclass(schema, WGPPIKeys):
        _positive_int(a, "memory")
        plain = "the plain method" if issubclass(schema, FirstOrderConfig) else "vanilla TRPO"
        _check(a.beta >= 0, "algo.beta", a.beta, f"must be >= 0 (inf gives {plain})")
        _check_choice(a.distance, "algo.distance", DISTANCES)
    if issubclass(schema, FirstOrderWGPPIKeys):
        _check_choice(a.wgppi_reading, "algo.wgppi_reading", WGPPI_READINGS)
    if issubclass(schema, HierKeys):
        _check_hier(a, schema)


def _check_baseline(a: DictConfig, schema: type) -> None:
    """The baseline is one we have, and the KNN keys are set only for the KNN baseline."""
    if issubclass(schema, KNNKeys):
        _positive_int(a, "k")
        _check(0 <= a.alpha < math.inf, "algo.alpha", a.alpha, "must be finite, >= 0")
    if "baseline" not in a:
        return
    _check_choice(a.baseline, "algo.baseline", BASELINES)
    if a.baseline != "knn":
        for f in dataclasses.fields(KNNKeys):
            _check(
                a[f.name] == f.default,
                f"algo.{f.name}",
                a[f.name],
                f"applies to algo.baseline=knn only (algo.baseline={a.baseline})",
            )


def _check_hier(a: DictConfig, schema: type) -> None:
    """Algs. 3 and 4: their options, step sizes, pruning, option choice and M count."""
    _positive_int(a, "options")
    _finite_positive(a, "delta_sub")
    _finite_positive(a, "delta_option")
    _check(
        0 <= a.prune_threshold < 1,
        "algo.prune_threshold",
        a.prune_threshold,
        "must be in [0, 1) (0 turns pruning off)",
    )
    _positive_int(a, "prune_min_updates", 0)
    if issubclass(schema, WGPPIKeys):
        _check(
            a.distance != "wasserstein2",
            "algo.distance",
            a.distance,
            "undefined for the categorical gating network",
        )
    if "option_choice" in a:
        _check_choice(a.option_choice, "algo.option_choice", OPTION_CHOICES)
    if "m_counts" in a:
        _check_choice(a.m_counts, "algo.m_counts", M_COUNTS)
        _positive_int(a, "batch_episodes")


EPISODEWISE = ("hier", "hier_wgppi", "hier_wgppi_control")
"""Algorithms whose actor keeps state across an episode (Alg. 3's option for the outer step,
Alg. 4's option per step and its updates between episodes): one sub-env only."""


def validate(cfg: DictConfig, overrides: Sequence[str] = ()) -> None:
    """Reject keys and values no run can use, naming the key and the value; ``overrides``: the
    command line that made ``cfg``, whose typed values are checked too (:func:`check_overrides`)."""
    _check_keys(cfg, "")
    for name in ("algo", "env", "policy"):
        _check_keys(cfg[name], f"{name}.")
    _check_resolves(cfg)
    check_overrides(cfg, overrides)
    _check_algo(cfg.algo)
    _check(cfg.iterations >= 1, "iterations", cfg.iterations, "must be >= 1")
    _check(cfg.seed >= 0, "seed", cfg.seed, "must be >= 0 (numpy's seed sequences take no sign)")
    _check(cfg.torch_threads >= 1, "torch_threads", cfg.torch_threads, "must be >= 1")
    _check_choice(cfg.objective, "objective", tuple(OBJECTIVES))
    _check(
        0 < cfg.progress_interval_s < math.inf,
        "progress_interval_s",
        cfg.progress_interval_s,
        "must be finite and > 0 (seconds between progress lines)",
    )
    interval = cfg.checkpoint_interval_s
    _check(
        interval is None or 0 <= interval < math.inf,
        "checkpoint_interval_s",
        interval,
        "must be finite and >= 0 (0: after every iteration), or null (never)",
    )
    steps = cfg.env.max_episode_steps
    _check(steps is None or steps >= 1, "env.max_episode_steps", steps, "must be >= 1, or null")
    _check(cfg.env.num_envs >= 1, "env.num_envs", cfg.env.num_envs, "must be >= 1")
    _check_choice(cfg.env.on_fault, "env.on_fault", ON_FAULT)
    _check(
        cfg.env.on_fault == "fail" or cfg.algo.name not in ROLLOUT_SCHEMAS,
        "env.on_fault",
        cfg.env.on_fault,
        f"must be fail for algo={cfg.algo.name} (its episodes run across iterations: "
        "a bad value fails the run)",
    )
    _check(
        cfg.env.num_envs == 1 or cfg.algo.name not in EPISODEWISE,
        "env.num_envs",
        cfg.env.num_envs,
        f"must be 1 for algo={cfg.algo.name} (its actor follows one episode at a time)",
    )
    _check(cfg.policy.hidden_units >= 1, "policy.hidden_units", cfg.policy.hidden_units, ">= 1")
    _check(
        0 <= cfg.policy.init_scale < math.inf,
        "policy.init_scale",
        cfg.policy.init_scale,
        "must be finite and >= 0 (0: zero init)",
    )
    _check(
        math.isfinite(cfg.policy.init_log_std),
        "policy.init_log_std",
        cfg.policy.init_log_std,
        "must be finite",
    )


def _check_resolves(cfg: DictConfig) -> None:
    """Every interpolation resolves (``objective=${nosuch}`` does not), to a value of its key's
    type: what the checks below read must be a value."""
    try:
        OmegaConf.to_container(cfg, resolve=True, throw_on_missing=True)
    except OmegaConfBaseException as e:
        key = getattr(e, "full_key", None)
        value = OmegaConf.to_container(cfg, resolve=False)
        for part in str(key or "").split("."):
            value = value.get(part) if isinstance(value, dict) else None
        where = f"{key}={value}" if key else "the config"
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise ConfigError(f"{where} is invalid: {first}") from None


def _schema_type(cfg: DictConfig, key: str) -> Any:
    """The schema's type of the field ``key`` (``algo.leave_one_out``) in ``cfg``, or None for a
    key no dataclass schema types (a dict entry, a group choice, a key ``cfg`` lacks)."""
    parent_key, _, leaf = key.rpartition(".")
    parent = OmegaConf.select(cfg, parent_key) if parent_key else cfg
    schema = OmegaConf.get_type(parent) if isinstance(parent, DictConfig) else None
    if not dataclasses.is_dataclass(schema):
        return None
    return typing.get_type_hints(schema).get(leaf)


def check_overrides(cfg: DictConfig, overrides: Sequence[str]) -> None:
    """A bool key takes only a bool: OmegaConf turns any other number into one (``7`` becomes
    true), so ``algo.leave_one_out=7`` is refused here, from the command line that typed it."""
    try:
        parsed = OverridesParser.create().parse_overrides(list(overrides))
    except OverrideParseException:  # not Hydra's overrides (an API caller's note): nothing typed
        return
    for override in parsed:
        key = override.key_or_group
        if override.is_delete() or override.is_sweep_override() or key.startswith("hydra."):
            continue
        kind = _schema_type(cfg, key)
        value = override.value()
        if kind in (bool, bool | None) and not isinstance(value, bool):
            if value is None and kind is not bool:
                continue
            typed_value = override.get_value_element_as_str()
            raise ConfigError(f"{key}={typed_value} is invalid: must be true or false")
