"""The sweepers' config schemas, registered in Hydra's ConfigStore as this module is imported
(by Hydra's plugin scan, or by ``hrl_trpo.config``): ``hydra/sweeper=search`` and the grid
sweeper of ``-m``, stored under the name of Hydra's basic sweeper, which it replaces."""

from dataclasses import dataclass, field

from hydra.core.config_store import ConfigStore

from hrl_trpo.app.hydra_adapter import BasicSweeperConf


@dataclass
class GridSweeperConf(BasicSweeperConf):
    """``hydra/sweeper=basic`` (the default of ``-m``): Hydra's basic sweeper, its jobs checked
    before the sweep starts (:mod:`hydra_plugins.hrl_trpo_sweeper.grid_sweeper`)."""

    _target_: str = "hydra_plugins.hrl_trpo_sweeper.grid_sweeper.GridSweeper"


@dataclass
class SearchSweeperConf:
    """``hydra/sweeper=search``: Bayesian search (TPE) with seed-averaged trials
    (:mod:`hrl_trpo.sweeps.search`)."""

    _target_: str = "hydra_plugins.hrl_trpo_sweeper.search_sweeper.SearchSweeper"
    n_trials: int = 20  # trials this invocation adds to the study
    n_jobs: int = 2  # trials launched together
    seeds: int = 3  # seeds 0..seeds-1 per trial; the trial's value is their mean objective
    fresh_seeds: int = 10  # then the best and the baseline on this many seeds never searched on
    fresh_seed_start: int = 1000  # the first fresh seed
    sampler_seed: int = 0  # TPE's seed (plus the trials the study already has)
    study_name: str = "search"
    storage: str | None = None  # default: sqlite:///<hydra.sweep.dir>/study.db
    params: dict[str, str] = field(default_factory=dict)  # key: interval(a, b), choice(...), ...


_STORE = ConfigStore.instance()
_STORE.store(group="hydra/sweeper", name="search", node=SearchSweeperConf, provider="hrl_trpo")
# Hydra's plugin scan executes every plugin module, its own first, each time it scans: this
# store comes after its basic sweeper's, which it replaces. Where an install hides this plugin
# from the scan, Hydra's own basic sweeper stays (the same sweep, slower to start).
_STORE.store(group="hydra/sweeper", name="basic", node=GridSweeperConf, provider="hrl_trpo")
