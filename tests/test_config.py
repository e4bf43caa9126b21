"""Every config group option composes against the typed schemas; bad values fail clearly."""

from __future__ import annotations

import pytest
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf
from omegaconf.errors import ConfigAttributeError, ValidationError

from hrl_trpo.cli import CONF_DIR
from hrl_trpo.config import ConfigError, validate
from hrl_trpo.envs import make_env


def options(group: str) -> list[str]:
    return sorted(p.stem for p in (CONF_DIR / group).glob("*.yaml"))


@pytest.fixture(scope="module", autouse=True)
def hydra_conf():
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        yield


def test_defaults_are_thesis_vanilla_trpo() -> None:
    cfg = compose("config")
    assert cfg.algo.name == "vanilla" and cfg.env.id == "CartPole-v0"
    assert (cfg.algo.delta, cfg.algo.gamma, cfg.algo.cg_iters, cfg.algo.cg_damping) == (
        0.01,
        0.99,
        10,
        1e-5,
    )
    assert (cfg.algo.backtrack_ratio, cfg.algo.max_backtracks) == (0.8, 15)
    assert cfg.algo.advantage_norm == "none" and cfg.policy.hidden_units == 10
    validate(cfg)


@pytest.mark.parametrize("group", ["algo", "env"])
def test_every_group_option_composes(group: str) -> None:
    assert options(group), f"conf/{group} is empty"
    for name in options(group):
        cfg = compose("config", overrides=[f"{group}={name}"])
        validate(cfg)
        if group == "env":
            make_env(cfg.env).close()


@pytest.mark.parametrize("name", options("experiment"))
def test_every_experiment_preset_composes(name: str) -> None:
    cfg = compose("config", overrides=[f"experiment={name}"], return_hydra_config=True)
    assert "seed" in cfg.hydra.sweeper.params, f"experiment={name} sweeps no seeds"
    validate(compose("config", overrides=[f"experiment={name}"]))


@pytest.mark.parametrize("launcher", ["joblib", "submitit_local", "submitit_slurm", "slurm"])
def test_launcher_presets_compose(launcher: str) -> None:
    cfg = compose("config", overrides=[f"hydra/launcher={launcher}"], return_hydra_config=True)
    assert "_target_" in cfg.hydra.launcher


def test_slurm_preset_asks_for_one_cpu_and_no_gpu() -> None:
    cfg = compose("config", overrides=["hydra/launcher=slurm"], return_hydra_config=True)
    assert cfg.hydra.launcher.cpus_per_task == 1 and not cfg.hydra.launcher.gpus_per_node


@pytest.mark.parametrize(
    ("override", "error"),
    [
        ("algo.delt=0.1", ConfigCompositionException),
        ("algo.delta=abc", ConfigCompositionException),
        ("seed=1.5", ConfigCompositionException),
        ("algo=nope", ConfigCompositionException),
        ("env=nope", ConfigCompositionException),
    ],
)
def test_wrong_key_type_or_option_fails_at_composition(override: str, error: type) -> None:
    with pytest.raises(error):
        compose("config", overrides=[override])


def test_schema_rejects_wrong_types_on_assignment() -> None:
    cfg = compose("config")
    with pytest.raises(ValidationError):
        cfg.algo.batch_steps = "many"
    with pytest.raises(ConfigAttributeError):
        cfg.algo.bogus = 1


@pytest.mark.parametrize(
    ("override", "needle"),
    [
        ("algo.delta=0", "algo.delta=0.0"),
        ("algo.delta=-0.1", "algo.delta=-0.1"),
        ("algo.batch_steps=0", "algo.batch_steps=0"),
        ("algo.gamma=0", "algo.gamma=0.0"),
        ("algo.gamma=1.01", "algo.gamma=1.01"),
        ("algo.backtrack_ratio=1", "algo.backtrack_ratio=1.0"),
        ("algo.advantage_norm=whiten", "algo.advantage_norm='whiten'"),
        ("iterations=0", "iterations=0"),
        ("+algo.delt=0.1", "algo.delt"),
    ],
)
def test_validate_names_the_bad_value(override: str, needle: str) -> None:
    cfg = compose("config", overrides=[override])
    with pytest.raises(ConfigError, match=needle.replace("(", r"\(").replace("+", r"\+")):
        validate(cfg)


def test_gamma_one_is_allowed() -> None:
    validate(compose("config", overrides=["algo.gamma=1"]))


def test_unknown_env_id_is_a_config_error() -> None:
    cfg = compose("config", overrides=["env.id=NoSuchEnv-v3"])
    with pytest.raises(ConfigError, match=r"env\.id='NoSuchEnv-v3'"):
        make_env(cfg.env)


def test_env_without_a_time_limit_is_refused() -> None:
    cfg = compose("config", overrides=["env.id=CartPole-v1", "env.max_episode_steps=-1"])
    with pytest.raises(ConfigError, match="no time limit"):
        make_env(cfg.env)


def test_resolved_config_round_trips_as_yaml() -> None:
    cfg = compose("config", overrides=["experiment=fig2_3"])
    text = OmegaConf.to_yaml(cfg, resolve=True)
    assert OmegaConf.create(text) == cfg
