"""``hydra/sweeper=search``: a Hydra sweeper over Optuna's ask-and-tell API (the search itself
is :mod:`hrl_trpo.sweeps.search`; Optuna does all the sampling and storage). Its config schema is
this plugin's ``config`` module's (``SearchSweeperConf``). Imports of hrl_trpo and Optuna are
deferred: Hydra imports every plugin module at start-up.
"""

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hydra.core.utils import JobReturn
from hydra.plugins.sweeper import Sweeper
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, OmegaConf


class SearchSweeper(Sweeper):
    """Trials of ``seeds`` seeds each, ``n_jobs`` trials launched together by the launcher."""

    def __init__(self, **settings: Any) -> None:
        self.settings = settings
        self.config: DictConfig | None = None
        self.hydra_context: HydraContext | None = None
        self.launcher: Any = None

    def setup(
        self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig
    ) -> None:
        from hydra.core.plugins import Plugins

        self.config, self.hydra_context = config, hydra_context
        self.launcher = Plugins.instance().instantiate_launcher(
            hydra_context=hydra_context, task_function=task_function, config=config
        )

    def _compose(self, overrides: list[str]) -> DictConfig:
        from hrl_trpo.sweeps.search import job_config

        assert self.hydra_context is not None and self.config is not None
        return job_config(self.hydra_context.config_loader, self.config, overrides)

    def sweep(self, arguments: list[str]) -> Sequence[Sequence[JobReturn]]:
        from hrl_trpo.sweeps.search import run_search, search_settings

        assert self.config is not None
        settings = search_settings(self.settings)
        sweep_dir = Path(str(self.config.hydra.sweep.dir))
        config = self.config

        def started() -> None:  # what Hydra's basic sweeper writes first; here after the checks
            sweep_dir.mkdir(parents=True, exist_ok=True)
            OmegaConf.save(config, sweep_dir / "multirun.yaml")

        return run_search(
            settings,
            arguments,
            str(config.objective),
            sweep_dir,
            self.launcher.launch,
            self._compose,
            started,
        )
