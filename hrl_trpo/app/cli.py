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
from hydra._internal.hydra import Hydra
from hydra.core.hydra_config import HydraConfig
from hydra.errors import ConfigCompositionException
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import ConfigAttributeError, ConfigKeyError

from hrl_trpo.app.errors import fail, run_app, traceback_requested
from hrl_trpo.config import CONF_DIR, ConfigError
from hrl_trpo.shared import RunFault

log = logging.getLogger("hrl_trpo")
PROG = "hrl_trpo"


@hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name="config")
def app(cfg: DictConfig) -> float:
    """One run; returns its ``objective`` (also in its directory's ``objective.json``). Training
    is imported here: a sweep's launching process never needs torch, only its workers do."""
    from hrl_trpo.app.run import run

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


def finished_already(cfg: DictConfig, out_dir: Path) -> bool:
    """Whether ``resume=true`` finds a finished run in ``out_dir``, which :func:`run` then does
    not re-run. Only the line printed depends on it: anything wrong with the directory is left
    for :func:`run` to raise."""
    from hrl_trpo.logs.checkpoint import check_resume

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


def refuse_sweep_presets(run: Callable[..., Any]) -> Callable[..., Any]:
    """Hydra's ``run`` (a single run), made to check the config it composes with
    :func:`sweep_preset` before any callback or job writes a file."""

    if getattr(run, "refuses_sweep_presets", False):  # main() called again in this process
        return run

    def checked_run(self: Hydra, *args: Any, **kwargs: Any) -> Any:
        compose = self.compose_config

        def composed(*c_args: Any, **c_kwargs: Any) -> DictConfig:
            cfg = compose(*c_args, **c_kwargs)
            error = sweep_preset(cfg)
            if error is not None:
                raise ConfigError(error)
            return cfg

        self.compose_config = composed  # type: ignore[method-assign]  # this run's only
        try:
            return run(self, *args, **kwargs)
        finally:
            del self.compose_config

    checked_run.refuses_sweep_presets = True  # type: ignore[attr-defined]
    return checked_run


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
    Hydra.get_mode = mode_from_flags(Hydra.get_mode)
    Hydra.run = refuse_sweep_presets(Hydra.run)
    run_app(with_key_hints(app), PROG, user_errors=(OSError, ConfigError, RunFault))
