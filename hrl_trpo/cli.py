"""The Hydra app behind ``python -m hrl_trpo``: compose, run, print one line per finished job."""

from __future__ import annotations

import logging
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig

from hrl_trpo import config as _config  # noqa: F401 - registers schemas and resolvers
from hrl_trpo.run import run

log = logging.getLogger("hrl_trpo")


CONF_DIR = Path(__file__).resolve().parent.parent / "conf"


@hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name="config")
def main(cfg: DictConfig) -> float:
    hc = HydraConfig.get()
    multirun = hc.mode == RunMode.MULTIRUN
    summary = run(cfg, Path(hc.runtime.output_dir), progress=not multirun)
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
    return summary.final_return_mean
