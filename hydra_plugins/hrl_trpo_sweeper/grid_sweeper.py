"""The sweeper of ``-m`` (``hydra/sweeper=basic``: its schema, ``config.GridSweeperConf``, is
stored under the name of Hydra's own): Hydra's basic sweeper (the same grid, batches and
``multirun.yaml``), except that it composes no job to check a batch: ``python -m hrl_trpo``
checks every job of the grid before the sweep's directory is claimed
(:func:`hrl_trpo.app.cli.check_grid`, a family of jobs that differ only in ``seed`` composed
once), and each job's launcher checks it again before writing in its directory. Hydra's own
check composes every job, a Hydra composition per job before the first one starts.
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
        """Nothing more to check: every job was checked before anything was written
        (:func:`hrl_trpo.app.cli.check_grid`)."""
