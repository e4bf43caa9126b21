"""The sweeper of ``-m`` (``hydra/sweeper=basic``: ``hrl_trpo.config`` registers it under the
name of Hydra's own): Hydra's basic sweeper (the same grid, batches and ``multirun.yaml``),
except that before launching it checks a batch by composing one job per family of jobs that
differ only in ``seed`` and applying the others' seeds to a copy of it
(:meth:`hrl_trpo.sweeps.launch.SweepComposer.check`), not by composing every job, which would
spend a Hydra composition per job before the first one starts.
"""

from collections.abc import Sequence

from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
from hydra.core.config_store import ConfigStore

from hrl_trpo.config import GridSweeperConf


class GridSweeper(BasicSweeper):
    def validate_batch_is_legal(self, batch: Sequence[Sequence[str]]) -> None:
        from hrl_trpo.sweeps.launch import SweepComposer

        assert self.hydra_context is not None and self.config is not None
        compose = SweepComposer(self.hydra_context.config_loader, self.config)
        for overrides in batch:
            compose.check(list(overrides))


# Hydra's plugin scan executes this module after its own basic sweeper's, which it replaces.
ConfigStore.instance().store(
    group="hydra/sweeper", name="basic", node=GridSweeperConf, provider="hrl_trpo"
)
