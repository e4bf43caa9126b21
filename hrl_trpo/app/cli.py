"""The Hydra app behind ``python -m hrl_trpo``: compose, run, print one line per finished job.

User mistakes (a bad key, type, option or value, an output directory that cannot be written)
end in one ``hrl_trpo: error: ...`` line and exit status 2, a run stopped by a faulty episode
(:class:`hrl_trpo.shared.RunFault`) in one such line and exit status 1; set
``HYDRA_FULL_ERROR=1`` for the full traceback. A mistyped key's line names the nearest valid
keys, and a preset that defines a sweep (``experiment=fig3_2``) run without ``-m`` is refused
before anything is written.
"""

from __future__ import annotations

import dataclasses
import difflib
import logging
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.errors import ConfigCompositionException
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import ConfigAttributeError, ConfigKeyError

from hrl_trpo.app import hydra_adapter
from hrl_trpo.app.errors import fail, run_app, traceback_requested
from hrl_trpo.config import CONF_DIR, ConfigError
from hrl_trpo.shared import RunFault, UserError

log = logging.getLogger("hrl_trpo")
PROG = "hrl_trpo"


@hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name="config")
def app(cfg: DictConfig) -> float:
    """One run; returns its ``objective`` (also in its directory's ``objective.json``). Training
    is imported here: a sweep's launching process never needs torch, only its workers do. The
    checks :class:`hrl_trpo.app.callbacks.RunGuard` made before Hydra wrote in the run's
    directory are not made again."""
    from hrl_trpo.app.callbacks import checks_made
    from hrl_trpo.app.run import preflight, run

    hc = HydraConfig.get()
    multirun = hc.mode == RunMode.MULTIRUN
    try:
        out_dir, overrides = Path(hc.runtime.output_dir), list(hc.overrides.task)
        checked = checks_made(out_dir) or preflight(cfg, out_dir)
        summary = run(cfg, out_dir, not multirun, overrides=overrides, checked=checked)
    except UserError as ex:
        if multirun or traceback_requested():
            raise  # a sweep names the failing job's overrides before the error line
        fail(PROG, str(ex))
    except RunFault as ex:
        if multirun or traceback_requested():
            raise
        fail(PROG, f"the run failed at {ex} (its records so far are kept)", status=1)
    label = hc.job.override_dirname or f"{cfg.algo.name} {cfg.env.id} seed={cfg.seed}"
    if checked.finished:  # run() read its summary from its log: say so, not "done" as if it trained
        from hrl_trpo.sweeps.launch import skipped_line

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
    return summary.objective  # what a sweeper optimises (objective=..., hrl_trpo.sweeps.objective)


_OTHER_CONFIGS = ("-cd", "--config-dir", "-cp", "--config-path", "-cn", "--config-name")
"""Hydra's flags that bring another config (as ``-cd x``, ``-cdx`` or ``--config-dir=x``)."""
_MODE_KEYS = {"hydra.mode", "hydra.searchpath"}


def mode_needs_composing(overrides: Sequence[str]) -> bool:
    """Whether Hydra must compose the whole config to read ``hydra.mode`` before composing it
    again for the run (a second composition at every start): no config in ``conf/`` sets
    ``hydra.mode`` (tests/test_cli.py checks every file), so only a command line that sets it
    or brings other configs can. Otherwise Hydra takes the mode from ``-m``, as it does after
    composing (:func:`hrl_trpo.app.hydra_adapter.compose_mode_only_if`)."""
    keys = {o.split("=", 1)[0].lstrip("+~") for o in overrides}
    return bool(keys & _MODE_KEYS) or any(a.startswith(_OTHER_CONFIGS) for a in sys.argv[1:])


def sweep_preset(cfg: DictConfig) -> str | None:
    """The error of a single run of a preset that defines a sweep (``hydra.sweeper.params``):
    its jobs are what the preset means, so one run of its base config is refused. None when
    ``cfg`` picks no preset, or one that sweeps nothing."""
    preset = OmegaConf.select(cfg, "hydra.runtime.choices.experiment")
    params = OmegaConf.select(cfg, "hydra.sweeper.params")
    if preset is None or not params:
        return None
    swept = " ".join(f"{k}={v}" for k, v in params.items())
    return (
        f"experiment={preset} defines a sweep ({swept}): add -m to run it, "
        f"e.g. python -m hrl_trpo -m experiment={preset}; nothing was written"
    )


def refuse_sweep_preset(cfg: DictConfig) -> None:
    """Raise :func:`sweep_preset`'s error for a single run's composed config: checked by
    Hydra's ``run`` before any callback or job writes a file
    (:func:`hrl_trpo.app.hydra_adapter.check_composed_runs`)."""
    error = sweep_preset(cfg)
    if error is not None:
        raise ConfigError(error)


def _keys(node: Any, schema: Any) -> list[str]:
    """The keys a config node may hold: its schema's fields, else the node's own keys."""
    if dataclasses.is_dataclass(schema):
        return [f.name for f in dataclasses.fields(schema)]
    return [str(k) for k in node] if isinstance(node, DictConfig) else []


def unknown_key(error: ConfigCompositionException) -> str | None:
    """Hydra's "Could not override 'algo.dleta'" as one line that names the nearest valid
    keys (:func:`difflib.get_close_matches`) and the schema's keys; None for another error.
    A key at the top level is matched against the sections' keys too (``delta`` ->
    ``algo.delta``)."""
    cause = error.__cause__
    if not str(error).startswith("Could not override") or not isinstance(
        cause, ConfigAttributeError | ConfigKeyError
    ):
        return None
    full_key, key, node = str(cause.full_key), str(cause.key), cause.parent_node
    prefix = full_key[: -len(key)] if full_key.endswith(key) else ""
    schema = cause.object_type
    keys = _keys(node, schema)
    candidates = {k: prefix + k for k in keys}
    if not prefix and isinstance(node, DictConfig):  # a top-level key: also the sections' keys
        for section in keys:
            child = node._get_node(section)
            if isinstance(child, DictConfig):
                for k in _keys(child, OmegaConf.get_type(child)):
                    candidates.setdefault(k, f"{section}.{k}")
    close = difflib.get_close_matches(key, list(candidates), n=3, cutoff=0.6)
    name = getattr(schema, "__name__", prefix.rstrip(".") or "the config")
    hint = f"; did you mean {' or '.join(candidates[c] for c in close)}? Its" if close else "; its"
    where = f"{prefix.rstrip('.')} ({name})" if prefix else name
    return (
        f"Could not override {full_key!r}: {where} has no key {key!r}{hint} keys: {', '.join(keys)}"
    )


def with_key_hints(app_function: Callable[[], Any]) -> Callable[[], Any]:
    """``app_function`` with Hydra's unknown-key errors rewritten by :func:`unknown_key`."""

    def hinted() -> Any:
        try:
            return app_function()
        except ConfigCompositionException as ex:
            message = unknown_key(ex)
            if message is None:
                raise
            raise ConfigError(message) from ex

    return hinted


def main() -> None:
    hydra_adapter.compose_mode_only_if(mode_needs_composing)
    hydra_adapter.check_composed_runs(refuse_sweep_preset)
    run_app(with_key_hints(app), PROG, user_errors=(OSError, RunFault))
