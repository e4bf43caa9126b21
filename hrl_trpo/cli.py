"""The Hydra app behind ``python -m hrl_trpo``: compose, run, print one line per finished job.

User mistakes (a bad key, type, option or value, an output directory that cannot be written)
end in one ``hrl_trpo: error: ...`` line and exit status 2, a run stopped by a faulty episode
(:class:`hrl_trpo.loop.RunFault`) in one such line and exit status 1; set ``HYDRA_FULL_ERROR=1``
for the full traceback.
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import hydra
from hydra._internal.hydra import Hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig

from hrl_trpo.config import CONF_DIR, ConfigError
from hrl_trpo.errors import RunFault, fail, run_app, traceback_requested

log = logging.getLogger("hrl_trpo")
PROG = "hrl_trpo"


@hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name="config")
def app(cfg: DictConfig) -> float:
    """One run; returns its ``objective`` (also in its directory's ``objective.json``). Training
    is imported here: a sweep's launching process never needs torch, only its workers do."""
    from hrl_trpo.run import run

    hc = HydraConfig.get()
    multirun = hc.mode == RunMode.MULTIRUN
    try:
        out_dir, overrides = Path(hc.runtime.output_dir), list(hc.overrides.task)
        finished = bool(cfg.resume) and finished_already(cfg, out_dir)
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
    if finished:  # run() read its summary from its log: say so, not "done" as if it trained
        from hrl_trpo.launch import skipped_line

        log.info("%s", skipped_line(label, summary, hc.runtime.output_dir))
        return summary.objective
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


def finished_already(cfg: DictConfig, out_dir: Path) -> bool:
    """Whether ``resume=true`` finds a finished run in ``out_dir``, which :func:`run` then does
    not re-run. Only the line printed depends on it: anything wrong with the directory is left
    for :func:`run` to raise."""
    from hrl_trpo.checkpoint import check_resume

    try:
        state = check_resume(cfg, out_dir)
    except Exception:  # run() makes the same checks and raises its own error
        return False
    return state is not None and state.kind == "finished"


_OTHER_CONFIGS = ("-cd", "--config-dir", "-cp", "--config-path", "-cn", "--config-name")
"""Hydra's flags that bring another config (as ``-cd x``, ``-cdx`` or ``--config-dir=x``)."""
_MODE_KEYS = {"hydra.mode", "hydra.searchpath"}


def mode_from_flags(compose_mode: Any) -> Any:
    """Hydra's ``get_mode``, which composes the whole config only to read ``hydra.mode`` before
    composing it again for the run (~0.2 s of start-up), made to skip that composition when the
    answer is None: no config in ``conf/`` sets ``hydra.mode`` (tests/test_cli.py checks every
    file), so it is None unless the command line sets it or brings other configs. Hydra then
    takes the mode from ``-m``, as it does after composing."""

    def get_mode(self: Hydra, config_name: str | None, overrides: Sequence[str]) -> Any:
        keys = {o.split("=", 1)[0].lstrip("+~") for o in overrides}
        if keys & _MODE_KEYS or any(a.startswith(_OTHER_CONFIGS) for a in sys.argv[1:]):
            return compose_mode(self, config_name, overrides)
        return None

    return get_mode


def main() -> None:
    Hydra.get_mode = mode_from_flags(Hydra.get_mode)
    run_app(app, PROG, user_errors=(OSError, ConfigError, RunFault))
