"""The Hydra app behind ``python -m hrl_trpo``: compose, run, print one line per finished job.

User mistakes (a bad key, type, option or value, an output directory that cannot be written)
end in one ``hrl_trpo: error: ...`` line and exit status 2; set ``HYDRA_FULL_ERROR=1`` for the
full traceback.
"""

from __future__ import annotations

import logging
import os
import sys
from pathlib import Path
from typing import NoReturn

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.errors import HydraException, MissingConfigException, OverrideParseException
from hydra.types import RunMode
from omegaconf import DictConfig
from omegaconf.errors import OmegaConfBaseException

from hrl_trpo.config import ConfigError
from hrl_trpo.run import run

log = logging.getLogger("hrl_trpo")
CONF_DIR = Path(__file__).resolve().parent.parent / "conf"
TRACEBACK_ENV = "HRL_TRPO_TRACEBACK"  # set by main(): the user asked for HYDRA_FULL_ERROR=1


@hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name="config")
def app(cfg: DictConfig) -> float:
    hc = HydraConfig.get()
    multirun = hc.mode == RunMode.MULTIRUN
    try:
        summary = run(cfg, Path(hc.runtime.output_dir), progress=not multirun)
    except ConfigError as ex:
        if multirun or os.environ.get(TRACEBACK_ENV) == "1":
            raise  # a sweep names the failing job's overrides before the error line
        fail(str(ex))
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


def one_line(ex: BaseException) -> str:
    """The first line of a Hydra/OmegaConf error, with its cause and the valid options."""
    text = str(ex).strip().splitlines()[0] if str(ex).strip() else type(ex).__name__
    if isinstance(ex, OverrideParseException):
        text = f"cannot parse override {ex.override!r}: {text}"
    if isinstance(ex, MissingConfigException) and ex.options:
        options = sorted(o for o in ex.options if not o.endswith("_schema"))
        text += f" (available: {', '.join(options)})"
    cause = ex.__cause__
    if isinstance(cause, OmegaConfBaseException) and str(cause).strip():
        text = f"{text.rstrip('.')}: {str(cause).strip().splitlines()[0]}"
    return text


def fail(message: str) -> NoReturn:
    print(f"hrl_trpo: error: {message}", file=sys.stderr)
    sys.exit(2)


def main() -> None:
    """Run :func:`app`, turning user mistakes into one error line and exit status 2."""
    full_error = os.environ.get("HYDRA_FULL_ERROR") == "1"
    os.environ[TRACEBACK_ENV] = "1" if full_error else "0"
    os.environ["HYDRA_FULL_ERROR"] = "1"  # let errors reach us instead of Hydra's report
    try:
        app()
    except (HydraException, OmegaConfBaseException, OSError) as ex:
        if full_error:
            raise
        fail(one_line(ex))
