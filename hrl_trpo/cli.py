"""The Hydra app behind ``python -m hrl_trpo``: compose, run, print one line per finished job.

User mistakes (a bad key, type, option or value, an output directory that cannot be written)
end in one ``hrl_trpo: error: ...`` line and exit status 2, a run stopped by a faulty episode
(:class:`hrl_trpo.loop.RunFault`) in one such line and exit status 1; set ``HYDRA_FULL_ERROR=1``
for the full traceback.
"""

from __future__ import annotations

import logging
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig

from hrl_trpo.config import CONF_DIR, ConfigError
from hrl_trpo.errors import fail, run_app, traceback_requested
from hrl_trpo.loop import RunFault
from hrl_trpo.run import run

log = logging.getLogger("hrl_trpo")
PROG = "hrl_trpo"


@hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name="config")
def app(cfg: DictConfig) -> float:
    """One run; returns its ``objective`` (also in its directory's ``objective.json``)."""
    hc = HydraConfig.get()
    multirun = hc.mode == RunMode.MULTIRUN
    try:
        out_dir, overrides = Path(hc.runtime.output_dir), list(hc.overrides.task)
        summary = run(cfg, out_dir, progress=not multirun, overrides=overrides)
    except ConfigError as ex:
        if multirun or traceback_requested():
            raise  # a sweep names the failing job's overrides before the error line
        fail(PROG, str(ex))
    except RunFault as ex:
        if multirun or traceback_requested():
            raise
        fail(PROG, f"the run failed at {ex} (its records so far are kept)", status=1)
    label = hc.job.override_dirname or f"{cfg.algo.name} {cfg.env.id} seed={cfg.seed}"
    log.info(
        "done %s: %d iterations, %d steps, final return %.2f, %.1fs (%.0f steps/s) -> %s",
        label,
        summary.iterations,
        summary.env_steps,
        summary.final_return_mean,
        summary.wall_time,
        summary.steps_per_second,
        hc.runtime.output_dir,
    )
    return summary.objective  # what a sweeper optimises (objective=..., hrl_trpo.objective)


def main() -> None:
    run_app(app, PROG, user_errors=(OSError, ConfigError, RunFault))
