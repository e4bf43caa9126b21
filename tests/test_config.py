"""Every config group option composes against the typed schemas; bad values fail clearly."""

from __future__ import annotations

import re

import gymnasium as gym
import numpy as np
import pytest
import torch
import yaml
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from omegaconf import OmegaConf
from omegaconf.errors import ConfigAttributeError, ValidationError

from hrl_trpo.app.cli import CONF_DIR
from hrl_trpo.config import ALGO_SCHEMAS, ROLLOUT_SCHEMAS, ConfigError, validate
from hrl_trpo.envs.make import make_env
from hrl_trpo.learners import LEARNERS
from hrl_trpo.shared import UserError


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
    if name.startswith("tune_"):  # a search: its seeds are hydra.sweeper.seeds
        assert cfg.hydra.sweeper._target_.endswith(".SearchSweeper") and cfg.hydra.sweeper.seeds
    else:
        assert "seed" in cfg.hydra.sweeper.params, f"experiment={name} sweeps no seeds"
    validate(compose("config", overrides=[f"experiment={name}"]))


@pytest.mark.parametrize(
    "launcher",
    ["joblib", "submitit_local", "submitit_slurm", "slurm", "groups", "groups_submitit_local"],
)
def test_launcher_presets_compose(launcher: str) -> None:
    cfg = compose("config", overrides=[f"hydra/launcher={launcher}"], return_hydra_config=True)
    assert "_target_" in cfg.hydra.launcher


def test_slurm_preset_asks_for_one_cpu_and_no_gpu() -> None:
    cfg = compose("config", overrides=["hydra/launcher=slurm"], return_hydra_config=True)
    assert cfg.hydra.launcher.cpus_per_task == 1 and not cfg.hydra.launcher.gpus_per_node
    assert cfg.hydra.launcher._target_.endswith("GroupsSlurmLauncher")  # a seed group per task


def test_multirun_defaults_to_seed_groups() -> None:
    cfg = compose("config", return_hydra_config=True)
    assert cfg.hydra.launcher._target_.endswith(".GroupsLauncher")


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
        ("policy.init_scale=-0.1", "policy.init_scale=-0.1"),
        ("checkpoint_interval_s=-1", "checkpoint_interval_s=-1.0"),
        ("checkpoint_interval_s=inf", "checkpoint_interval_s=inf"),
        ("+algo.delt=0.1", "algo.delt"),
    ],
)
def test_validate_names_the_bad_value(override: str, needle: str) -> None:
    cfg = compose("config", overrides=[override])
    with pytest.raises(ConfigError, match=needle.replace("(", r"\(").replace("+", r"\+")):
        validate(cfg)


def test_gamma_one_is_allowed() -> None:
    validate(compose("config", overrides=["algo.gamma=1"]))


def test_unknown_env_id_is_a_user_error() -> None:
    cfg = compose("config", overrides=["env.id=NoSuchEnv-v3"])
    with pytest.raises(UserError, match=r"env\.id='NoSuchEnv-v3'"):
        make_env(cfg.env)


def test_env_without_a_time_limit_is_refused() -> None:
    cfg = compose("config", overrides=["env.id=CartPole-v1", "env.max_episode_steps=-1"])
    with pytest.raises(UserError, match="no time limit"):
        make_env(cfg.env)


def test_resolved_config_round_trips_as_yaml() -> None:
    cfg = compose("config", overrides=["experiment=fig2_3"])
    text = OmegaConf.to_yaml(cfg, resolve=True)
    assert OmegaConf.create(text) == cfg


# -- one schema per algorithm: explicit choices, every default once --------------------------


@pytest.mark.parametrize("algo", sorted(ALGO_SCHEMAS))
@pytest.mark.parametrize("env", options("env"))
def test_every_algo_composes_with_every_env(algo: str, env: str) -> None:
    """Each pair composes, validates and builds its learner (Wasserstein-free defaults)."""
    cfg = compose("config", overrides=[f"algo={algo}", f"env={env}"])
    validate(cfg)
    assert cfg.algo.name == algo and OmegaConf.get_type(cfg.algo) is ALGO_SCHEMAS[algo]
    made = make_env(cfg.env)
    learner = LEARNERS[algo](cfg, made, np.random.default_rng(0), torch.Generator().manual_seed(0))
    made.close()
    assert learner.batch_steps >= 1


@pytest.mark.parametrize("env", options("env"))
def test_the_rollout_algo_composes_with_every_env_and_refuses_continuous_actions(env: str) -> None:
    """``algo=ppo_rollout`` builds its run on every discrete-action env and refuses the others
    in one line (its actor is categorical)."""
    from hrl_trpo.learners.rollout import start_run

    cfg = compose("config", overrides=["algo=ppo_rollout", f"env={env}"])
    validate(cfg)
    assert OmegaConf.get_type(cfg.algo) is ROLLOUT_SCHEMAS["ppo_rollout"]
    made = make_env(cfg.env)
    discrete = isinstance(made.action_space, gym.spaces.Discrete)
    made.close()
    if not discrete:
        with pytest.raises(UserError, match=r"^algo=ppo_rollout takes discrete actions"):
            start_run(cfg.algo, cfg.env, 1, 0, 1)
        return
    ppo = start_run(cfg.algo, cfg.env, 2, 0, 1)
    ppo.venv.close()
    assert ppo.total_steps == 2 * cfg.algo.n_steps


def test_every_algo_option_is_a_schema_and_a_learner() -> None:
    assert options("algo") == sorted({**ALGO_SCHEMAS, **ROLLOUT_SCHEMAS})
    assert sorted(ALGO_SCHEMAS) == sorted(LEARNERS)


@pytest.mark.parametrize(
    "override",
    [
        "algo.k=5",  # vanilla has no baseline
        "algo.memory=3",  # nor a gradient memory
        "algo.baseline=knn",  # the baseline is a choice of algo=knn|linear|mlp|wgppi
        "algo.options=3",
    ],
)
def test_a_key_the_algorithm_does_not_have_fails_at_composition(override: str) -> None:
    with pytest.raises(ConfigCompositionException):
        compose("config", overrides=["algo=vanilla", override])


@pytest.mark.parametrize(
    ("algo", "override"),
    [
        ("linear", "algo.k=5"),
        ("hier", "algo.memory=3"),
        ("hier", "algo.sub_buffer=10"),
        ("hier", "algo.beta=1"),
        ("hier_wgppi", "algo.outer_steps=3"),
        ("hier_wgppi", "algo.batch_steps=100"),
        ("wgppi", "algo.options=2"),
    ],
)
def test_keys_of_another_algorithm_fail_at_composition(algo: str, override: str) -> None:
    with pytest.raises(ConfigCompositionException):
        compose("config", overrides=[f"algo={algo}", override])


@pytest.mark.parametrize(
    ("overrides", "needle"),
    [
        (
            ["algo=vanilla", "algo.name=knn"],
            "algo.name='knn' does not match the chosen algo=vanilla",
        ),
        (["algo=vanilla", "algo.name=hier"], "algo.name='hier' does not match"),
        (["algo=wgppi", "algo.k=5"], "algo.k=5 is invalid: applies to algo.baseline=knn only"),
        (["algo=wgppi", "algo.baseline=linear", "algo.alpha=2"], "algo.alpha=2.0 is invalid"),
        (["algo.delta=inf"], "algo.delta=inf is invalid: must be finite"),
        (["algo.cg_damping=inf"], "algo.cg_damping=inf is invalid"),
        (["policy.init_log_std=nan"], "policy.init_log_std=nan is invalid"),
        (["algo=hier_wgppi", "algo.record_steps=0"], "algo.record_steps=0 is invalid"),
        (["env.num_envs=0"], "env.num_envs=0 is invalid: must be >= 1"),
        (["algo=hier", "env.num_envs=2"], "env.num_envs=2 is invalid: must be 1 for algo=hier"),
        (["algo=hier_wgppi", "env.num_envs=4"], "must be 1 for algo=hier_wgppi"),
        (["progress_interval_s=-1"], "progress_interval_s=-1.0 is invalid: must be finite and > 0"),
        (["progress_interval_s=nan"], "progress_interval_s=nan is invalid: must be finite"),
        (["progress_interval_s=inf"], "progress_interval_s=inf is invalid: must be finite"),
        (["progress_interval_s=0"], "progress_interval_s=0.0 is invalid: must be finite and > 0"),
        (["env.max_episode_steps=0"], "env.max_episode_steps=0 is invalid: must be >= 1, or null"),
        (["~seed"], "seed is missing: Config's keys cannot be deleted (~seed)"),
        (["objective=${nosuch}"], "objective=${nosuch} is invalid: Interpolation key 'nosuch'"),
        (["env.id=???"], "env.id=??? is invalid: Missing mandatory value"),
        (["algo.max_backtracks=163"], "algo.max_backtracks=163 is invalid: must be <= 162 with"),
        (["algo.backtrack_ratio=0.01"], "algo.max_backtracks=15 is invalid: must be <= 8 with"),
        (
            ["algo=wgppi_ppo", "algo.wgppi_reading=both"],
            "algo.wgppi_reading='both' is invalid: must be one of gradient, surrogate",
        ),
        (["algo=wgppi_reinforce", "algo.memory=0"], "algo.memory=0 is invalid: must be >= 1"),
        (
            ["algo=wgppi_ppo", "algo.beta=-1"],
            "algo.beta=-1.0 is invalid: must be >= 0 (inf gives the plain method)",
        ),
        (["algo=wgppi_ppo", "algo.distance=l2"], "algo.distance='l2' is invalid: must be one of"),
        (["algo=wgppi_reinforce", "algo.lr=0"], "algo.lr=0.0 is invalid: must be finite and > 0"),
    ],
)
def test_values_that_mean_nothing_are_refused(overrides: list[str], needle: str) -> None:
    cfg = compose("config", overrides=overrides)
    with pytest.raises(ConfigError, match=re.escape(needle)):
        validate(cfg)


@pytest.mark.parametrize(
    ("override", "typed"),
    [("algo.leave_one_out=7", "7"), ("algo.leave_one_out=0", "0"),
     ("algo.leave_one_out='true'", "'true'"), ("resume=1", "1")],
)  # fmt: skip
def test_a_bool_key_takes_only_true_or_false(override: str, typed: str) -> None:
    """OmegaConf turns any number into a bool (7 becomes true): the command line that typed it
    is refused, naming the value as typed."""
    overrides = ["algo=knn", override]
    cfg = compose("config", overrides=overrides)
    validate(cfg)  # the config alone holds a bool by now
    key = override.split("=")[0]
    with pytest.raises(ConfigError, match=re.escape(f"{key}={typed} is invalid: must be true")):
        validate(cfg, overrides)


@pytest.mark.parametrize("value", ["true", "false", "True", "FALSE"])
def test_a_bool_key_takes_true_and_false(value: str) -> None:
    overrides = ["algo=knn", f"algo.leave_one_out={value}", f"resume={value}"]
    validate(compose("config", overrides=overrides), overrides)


def test_wgppi_takes_knn_settings_with_the_knn_baseline() -> None:
    validate(compose("config", overrides=["algo=wgppi", "algo.baseline=knn", "algo.k=5"]))


def test_defaults_live_in_the_schemas_only() -> None:
    """``conf/algo/*.yaml`` only extend their schema: no value is restated there."""
    for path in (CONF_DIR / "algo").glob("*.yaml"):
        node = OmegaConf.load(path)
        assert list(node) == ["defaults"], (
            f"{path.name} restates {sorted(set(node) - {'defaults'})}"
        )
        assert list(node.defaults) == [f"{path.stem}_schema", "_self_"]


def test_presets_state_only_what_differs_from_the_schemas() -> None:
    """Every ``algo.*`` value a preset (or its per-algorithm file) sets differs from the
    default of at least one algorithm it sweeps."""
    for path in (CONF_DIR / "experiment").glob("*.yaml"):
        node = OmegaConf.load(path)
        swept = compose("config", overrides=[f"experiment={path.stem}"], return_hydra_config=True)
        algos = str(swept.hydra.sweeper.params.get("algo", swept.algo.name)).split(",")
        for key, value in node.get("algo", {}).items():
            defaults = {getattr(ALGO_SCHEMAS[a], key, None) for a in algos}
            assert defaults != {value}, f"{path.name} restates algo.{key}={value}"


def test_help_lists_every_choice_there_is() -> None:
    """``--help`` writes its choices out (Hydra's own list shows the internal ``*_schema``
    entries): they must be exactly the options Hydra can compose, so none can go missing."""
    from hydra.core.global_hydra import GlobalHydra

    template = yaml.safe_load((CONF_DIR / "hydra" / "help" / "hrl_trpo.yaml").read_text())
    lines = template["template"].split("Choices (group=option):")[1].split("\n\n")[0]
    listed: dict[str, set[str]] = {}
    group = ""
    for line in lines.strip().splitlines():
        head, _, rest = line.partition(":  ")
        if rest:
            group = head.strip()
        options = re.sub(r"\([^)]*\)", "", rest or head)  # drop the remarks in brackets
        listed.setdefault(group, set()).update(o.strip() for o in options.split(",") if o.strip())
    loader = GlobalHydra.instance().config_loader()  # the module's hydra_conf fixture
    for name, options in listed.items():
        real = {o for o in loader.get_group_options(name) if not o.endswith("_schema")}
        assert options == real, name
    assert set(listed) == {"algo", "env", "experiment", "hydra/launcher", "hydra/sweeper"}


FIXTURE_CHECK = HealthCheck.function_scoped_fixture  # tmp_path is shared: each run gets its own dir
NUMBERS = st.one_of(
    st.integers(-3, 300),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, 1, -1, 0.5, 1e-300, 1e300]),
)
VALUES = st.one_of(NUMBERS, st.sampled_from(["abc", "true", "null", "''", "[1,2]", "{a: 1}"]))
KEYS = [
    "algo.delta", "algo.gamma", "algo.cg_iters", "algo.cg_damping", "algo.backtrack_ratio",
    "algo.max_backtracks", "algo.batch_steps", "algo.advantage_norm", "algo.k", "algo.alpha",
    "algo.beta", "algo.memory", "algo.distance", "algo.baseline", "algo.options",
    "algo.delta_sub", "algo.record_steps", "algo.prune_threshold", "iterations", "seed",
    "torch_threads", "env.num_envs", "env.on_fault", "env.max_episode_steps",
    "policy.hidden_units", "policy.init_log_std", "+algo.no_such_key", "env.id",
]  # fmt: skip
OVERRIDES = st.lists(
    st.tuples(st.sampled_from(KEYS), VALUES).map(lambda kv: f"{kv[0]}={kv[1]}"), max_size=4
)


@pytest.mark.slow
@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    algo=st.sampled_from(sorted(LEARNERS)),
    env=st.sampled_from(["cartpole", "acrobot", "puddle"]),
    overrides=OVERRIDES,
)
def test_random_overrides_run_or_are_refused_in_one_line(tmp_path, algo, env, overrides) -> None:
    """Whatever the values, a run either runs (one short iteration here) or is refused with one
    line naming the problem: never a traceback."""
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    from hrl_trpo.app.errors import one_line
    from hrl_trpo.app.run import preflight, run
    from hrl_trpo.shared import RunFault

    small = ["iterations=1", "env.max_episode_steps=30"]
    small += [] if algo == "hier_wgppi" else ["algo.batch_steps=40"]
    try:
        cfg = compose("config", overrides=[f"algo={algo}", f"env={env}", *small, *overrides])
    except (HydraException, OmegaConfBaseException) as e:
        assert "\n" not in one_line(e)
        event("refused at composition")
        return
    try:
        preflight(cfg)
    except UserError as e:
        assert "\n" not in str(e) and str(e)
        event("refused by validation")
        return
    out = tmp_path / f"run_{abs(hash(tuple(overrides)))}_{algo}_{env}"
    try:
        run(cfg, out, progress=False)
        event("ran")
    except (UserError, RunFault) as e:
        assert "\n" not in str(e)
        event("refused or failed in one line")


def test_a_user_error_stays_plain_and_a_config_error_is_one() -> None:
    """The envs and learners raise the plain :class:`hrl_trpo.shared.UserError`, whatever the app
    has imported; the config's ``ConfigError`` is a UserError too (and Hydra's compact
    exception), so the edges' ``except UserError`` catches both."""
    import pickle

    from hydra.errors import CompactHydraException

    error = UserError("env.id='Nope-v0' cannot be made")
    assert type(error) is UserError and isinstance(error, ValueError)
    assert type(pickle.loads(pickle.dumps(error))) is UserError
    assert isinstance(ConfigError("x"), UserError) and isinstance(ConfigError("x"), ValueError)
    assert isinstance(ConfigError("x"), CompactHydraException)
    with pytest.raises(UserError, match="Nope-v9") as made:
        make_env(OmegaConf.create({"id": "Nope-v9", "max_episode_steps": None, "kwargs": {}}))
    assert type(made.value) is UserError
