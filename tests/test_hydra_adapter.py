"""The Hydra adapter (``hrl_trpo/app/hydra_adapter.py``) holds every use of Hydra's private API,
and is written for one hydra-core release: on another, these tests name what to re-check."""

from __future__ import annotations

import ast
import dataclasses
import inspect
import re
from pathlib import Path
from typing import Any

import hydra
import pytest
from omegaconf import OmegaConf

from hrl_trpo.app import hydra_adapter
from hrl_trpo.app.hydra_adapter import HYDRA_VERSION

ROOT = Path(__file__).resolve().parent.parent

PRIVATE = {
    "hydra._internal.hydra.Hydra.get_mode": "(self, config_name, overrides)",
    "hydra._internal.hydra.Hydra.run": (
        "(self, config_name, task_function, overrides, with_log_configuration=True)"
    ),
    "hydra._internal.hydra.Hydra.multirun": (
        "(self, config_name, task_function, overrides, with_log_configuration=True)"
    ),
    "hydra._internal.hydra.Hydra.compose_config": (
        "(self, config_name, overrides, run_mode, with_log_configuration=False, "
        "from_shell=True, validate_sweep_overrides=True)"
    ),
    "hydra._internal.utils.get_args_parser": "()",
    "hydra._internal.core_plugins.basic_sweeper.BasicSweeper.split_arguments": (
        "(overrides, max_batch_size)"
    ),
    "hydra._internal.core_plugins.basic_sweeper.BasicSweeper.__init__": (
        "(self, max_batch_size, params=None)"
    ),
    "hydra._internal.config_loader_impl.ConfigLoaderImpl._apply_overrides_to_config": (
        "(overrides, cfg)"
    ),
    "hydra._internal.config_loader_impl.get_overrides_dirname": (
        "(overrides, exclude_keys, item_sep, kv_sep)"
    ),
    "hydra._internal.callbacks.Callbacks.__init__": "(self, config=None)",
    "hydra.core.utils.run_job": (
        "(task_function, config, job_dir_key, job_subdir_key, hydra_context, "
        "configure_logging=True)"
    ),
}
"""Each private name the adapter uses (and ``run_job``, which :func:`start_job` follows), with
its parameters at :data:`HYDRA_VERSION`."""


def resolve(dotted: str) -> object:
    """The object a dotted name names: the longest importable module, then attributes."""
    import importlib

    parts = dotted.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:cut]))
        except ImportError:
            continue
        for attr in parts[cut:]:
            obj = getattr(obj, attr)
        return obj
    raise ImportError(dotted)


def parameters(function: object) -> str:
    """``function``'s parameters and defaults, without annotations."""
    signature = inspect.signature(function)  # type: ignore[arg-type]
    plain = [p.replace(annotation=inspect.Parameter.empty) for p in signature.parameters.values()]
    return str(signature.replace(parameters=plain, return_annotation=inspect.Signature.empty))


def test_the_installed_hydra_is_the_one_the_adapter_was_written_for() -> None:
    assert hydra.__version__ == HYDRA_VERSION, (
        f"hydra-core {hydra.__version__} is installed, the adapter was written for "
        f"{HYDRA_VERSION}: re-check every name of tests/test_hydra_adapter.py's PRIVATE and "
        "start_job against Hydra's run_job, then set HYDRA_VERSION"
    )


@pytest.mark.parametrize("name", sorted(PRIVATE))
def test_each_private_name_exists_with_its_signature(name: str) -> None:
    assert parameters(resolve(name)) == PRIVATE[name]


def test_the_basic_sweepers_schema_has_the_fields_the_grid_sweeper_extends() -> None:
    fields = {f.name: f.default for f in dataclasses.fields(hydra_adapter.BasicSweeperConf)}
    assert fields == {
        "_target_": "hydra._internal.core_plugins.basic_sweeper.BasicSweeper",
        "max_batch_size": None,
        "params": None,
    }
    assert callable(hydra_adapter.Callbacks().on_job_start)


def private_imports(path: Path) -> list[str]:
    """Every ``hydra._internal`` module ``path`` imports."""
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            names = [node.module]
        found += [n for n in names if n == "hydra._internal" or n.startswith("hydra._internal.")]
    return found


def test_no_module_but_the_adapter_imports_hydras_private_modules() -> None:
    paths = [*(ROOT / "hrl_trpo").rglob("*.py"), *(ROOT / "hydra_plugins").rglob("*.py")]
    adapter = ROOT / "hrl_trpo" / "app" / "hydra_adapter.py"
    assert private_imports(adapter)
    assert {str(p.relative_to(ROOT)) for p in paths if p != adapter and private_imports(p)} == set()


def test_the_sweep_expands_as_hydras_basic_sweeper_does() -> None:
    jobs = hydra_adapter.expand_sweep(["algo=knn,vanilla", "seed=range(2)", "iterations=3"])
    assert jobs == [
        ["algo=knn", "seed=0", "iterations=3"],
        ["algo=knn", "seed=1", "iterations=3"],
        ["algo=vanilla", "seed=0", "iterations=3"],
        ["algo=vanilla", "seed=1", "iterations=3"],
    ]


def test_overrides_apply_and_name_a_directory_as_hydras() -> None:
    cfg = OmegaConf.create({"seed": 0, "algo": {"delta": 0.1}})
    OmegaConf.set_struct(cfg, True)
    hydra_adapter.apply_overrides(cfg, ["seed=4", "algo.delta=0.5"])
    assert cfg.seed == 4 and cfg.algo.delta == 0.5
    dirname = OmegaConf.create({"kv_sep": "=", "item_sep": ",", "exclude_keys": ["resume"]})
    name = hydra_adapter.overrides_dirname(["seed=4", "resume=true", "algo=knn"], dirname)
    assert name == "algo=knn,seed=4"


def test_the_mode_is_composed_only_when_asked(monkeypatch: pytest.MonkeyPatch) -> None:
    """The patched ``get_mode`` composes (calls Hydra's) only when the condition holds, and a
    second patch replaces the condition instead of wrapping the first patch."""
    from hydra._internal.hydra import Hydra

    calls: list[list[str]] = []
    monkeypatch.setattr(Hydra, "get_mode", lambda self, name, overrides: calls.append(overrides))
    hydra_adapter.compose_mode_only_if(lambda overrides: False)
    hydra_adapter.compose_mode_only_if(lambda overrides: "hydra.mode=MULTIRUN" in overrides)
    assert Hydra.get_mode(None, "config", ["seed=1"]) is None and calls == []
    Hydra.get_mode(None, "config", ["hydra.mode=MULTIRUN"])
    assert calls == [["hydra.mode=MULTIRUN"]]


def test_each_composed_single_run_is_checked_once(monkeypatch: pytest.MonkeyPatch) -> None:
    """The patched ``run`` hands every config it composes to the check (installed twice, as
    ``main()`` called twice in one process would: it checks once), and a refusal stops it."""
    from hydra._internal.hydra import Hydra

    class Fake:
        def compose_config(self, *args: object) -> str:
            return "cfg"

    def run(self: Fake, *args: object) -> str:
        return self.compose_config()

    checked: list[object] = []
    monkeypatch.setattr(Hydra, "run", run)
    hydra_adapter.check_composed_runs(checked.append)
    hydra_adapter.check_composed_runs(checked.append)
    fake = Fake()
    assert Hydra.run(fake) == "cfg" and checked == ["cfg"]
    assert "compose_config" not in vars(fake)  # the instance's own method is back

    def refuse(cfg: object) -> None:
        raise ValueError(f"refused {cfg}")

    hydra_adapter.check_composed_runs(refuse)
    with pytest.raises(ValueError, match="refused cfg"):
        Hydra.run(fake)


def test_each_composed_sweep_is_checked_with_its_config_loader(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The patched ``multirun`` hands the config it composes and the instance's config loader
    to the check before the sweep starts; a second patch replaces the check."""
    from hydra._internal.hydra import Hydra

    started: list[object] = []

    class Fake:
        config_loader = "loader"

        def compose_config(self, *args: object) -> str:
            return "cfg"

    def multirun(self: Fake, *args: object) -> str:
        cfg = self.compose_config()
        started.append(cfg)
        return cfg

    checked: list[tuple[object, object]] = []
    monkeypatch.setattr(Hydra, "multirun", multirun)
    hydra_adapter.check_composed_sweeps(lambda cfg, loader: checked.append(("first", cfg)))
    hydra_adapter.check_composed_sweeps(lambda cfg, loader: checked.append((cfg, loader)))
    fake = Fake()
    assert Hydra.multirun(fake) == "cfg" and checked == [("cfg", "loader")]
    assert "compose_config" not in vars(fake)

    def refuse(cfg: object, loader: object) -> None:
        raise ValueError(f"refused {cfg}")

    hydra_adapter.check_composed_sweeps(refuse)
    with pytest.raises(ValueError, match="refused cfg"):
        Hydra.multirun(fake)
    assert started == ["cfg"]  # the refused sweep never started


@pytest.fixture
def sweep_config() -> Any:
    """``overrides -> (the composed config of -m with them, Hydra's config loader)``."""
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.types import RunMode

    from hrl_trpo.config import CONF_DIR

    GlobalHydra.instance().clear()
    with initialize_config_dir(str(CONF_DIR), version_base="1.3"):
        hydra_ = GlobalHydra.instance().hydra
        assert hydra_ is not None

        def compose(overrides: list[str]) -> tuple[Any, Any]:
            cfg = hydra_.compose_config("config", overrides, run_mode=RunMode.MULTIRUN)
            return cfg, hydra_.config_loader

        yield compose
    GlobalHydra.instance().clear()


def test_a_sweeps_jobs_are_its_params_then_its_command_line(sweep_config: Any) -> None:
    """As Hydra's basic sweeper: ``hydra.sweeper.params`` (a preset's) before the command
    line's overrides, a glob over a config group's options."""
    jobs = hydra_adapter.sweep_jobs(*sweep_config(["experiment=fig3_2", "iterations=3"]))
    assert len(jobs) == 100
    assert jobs[0] == ["algo=vanilla", "seed=0", "experiment=fig3_2", "iterations=3"]
    assert jobs[-1] == ["algo=wgppi", "seed=49", "experiment=fig3_2", "iterations=3"]
    jobs = hydra_adapter.sweep_jobs(*sweep_config(["algo=glob(hier*,exclude=*_schema)", "seed=0"]))
    assert [j[0] for j in jobs] == ["algo=hier", "algo=hier_wgppi", "algo=hier_wgppi_control"]


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("seed=range(5,1)", "seed=range(5,1) sweeps no value"),
        ("seed=glob(*)", "seed=glob(*) sweeps no value"),
        ("seed=range(0,3,0)", "seed=range(0,3,0) cannot be expanded: range() arg 3"),
    ],
)
def test_a_sweep_of_no_value_is_named(sweep_config: Any, override: str, message: str) -> None:
    with pytest.raises(ValueError, match=re.escape(message)):
        hydra_adapter.sweep_jobs(*sweep_config([override, "algo=knn,vanilla"]))


def test_after_hydras_plugin_scan_the_grid_sweeper_extends_hydras_basic_sweeper() -> None:
    """Hydra's plugin scan executes every plugin module again, its own first: the grid sweeper
    then extends the basic sweeper class Hydra's module holds (the adapter looks it up when
    asked), and its schema is the one stored under ``hydra/sweeper=basic``; the plugins' other
    schemas are stored too."""
    from hydra.core.config_store import ConfigStore
    from hydra.core.plugins import Plugins

    Plugins.instance()._initialize()  # scan again, as a fresh process does
    from hydra._internal.core_plugins import basic_sweeper

    from hydra_plugins.hrl_trpo_sweeper.grid_sweeper import GridSweeper

    assert GridSweeper.__bases__ == (basic_sweeper.BasicSweeper,)
    store = ConfigStore.instance()
    target = store.load("hydra/sweeper/basic.yaml").node._target_
    assert target == "hydra_plugins.hrl_trpo_sweeper.grid_sweeper.GridSweeper"
    for name in ("groups", "groups_submitit_local", "groups_slurm"):
        assert store.load(f"hydra/launcher/{name}.yaml").node._target_.startswith(
            "hydra_plugins.hrl_trpo_launcher.groups_launcher."
        )
    assert store.load("hydra/sweeper/search.yaml").node.n_trials == 20
