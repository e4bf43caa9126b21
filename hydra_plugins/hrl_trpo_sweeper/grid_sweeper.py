"""The sweeper of ``-m`` (``hydra/sweeper=basic``: its schema, ``config.GridSweeperConf``, is
stored under the name of Hydra's own): Hydra's basic sweeper (the same grid, batches and
``multirun.yaml``), except that before launching it checks a batch by composing one job per
family of jobs that differ only in ``seed`` and applying the others' seeds to a copy of it
(:meth:`hrl_trpo.sweeps.launch.SweepComposer.check`), not by composing every job, which would
spend a Hydra composition per job before the first one starts.
"""

import logging
import time
from collections.abc import Sequence
from typing import Any

import hrl_trpo.config  # noqa: F401  # the app's schemas: see below
from hrl_trpo.app.hydra_adapter import BasicSweeper

# Hydra's plugin scan imports this module in every Hydra process, so importing the config here
# registers the app's schemas (base_config, algo/*_schema, env/env_schema) wherever Hydra runs:
# conf/ then composes by Hydra's compose API in a process that imported nothing of hrl_trpo.


log = logging.getLogger("hrl_trpo")


class GridSweeper(BasicSweeper):
    def sweep(self, arguments: list[str]) -> Any:
        """Hydra's sweep, then one closing line: jobs finished, time, where, what next."""
        from hrl_trpo.sweeps.launch import closing_line

        start = time.perf_counter()
        batches = super().sweep(arguments)
        assert self.config is not None
        returns = [r for batch in batches for r in batch]
        log.info(closing_line(returns, time.perf_counter() - start, self.config.hydra.sweep.dir))
        return batches

    def validate_batch_is_legal(self, batch: Sequence[Sequence[str]]) -> None:
        from hrl_trpo.sweeps.launch import SweepComposer

        assert self.hydra_context is not None and self.config is not None
        compose = SweepComposer(self.hydra_context.config_loader, self.config)
        for overrides in batch:
            compose.check(list(overrides))
