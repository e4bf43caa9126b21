"""The Hydra app behind ``python -m hrl_trpo``: compose, run, print one line per finished job.

User mistakes (a bad key, type, option or value, an output directory that cannot be written)
end in one ``hrl_trpo: error: ...`` line and exit status 2, a run stopped by a faulty episode
(:class:`hrl_trpo.shared.RunFault`) in one such line and exit status 1; set
``HYDRA_FULL_ERROR=1`` for the full traceback. A mistyped key's line names the nearest valid
keys. A refusal writes nothing: a preset that defines a sweep (``experiment=fig3_2``) run
without ``-m``, an empty output directory, and a sweep with any job or setting no run can use
are refused from the composed config, before Hydra creates a directory.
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
from hydra.core.config_loader import ConfigLoader
from hydra.core.hydra_config import HydraConfig
from hydra.errors import ConfigCompositionException
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import ConfigAttributeError, ConfigKeyError

from hrl_trpo.app import hydra_adapter
from hrl_trpo.app.errors import fail, run_app, traceback_requested
from hrl_trpo.config import CONF_DIR, ConfigError
from hrl_trpo.shared import RunFault, UserError, plural
from hrl_trpo.sweeps.launch import start_worker_pool, stop_worker_pool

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
        "done %s: %s, %d steps, final return %.2f, %.1fs (%.0f steps/s) -> %s",
        label,
        plural(summary.iterations, "iteration"),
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
    """Raise :func:`sweep_preset`'s error for a single run's composed config."""
    error = sweep_preset(cfg)
    if error is not None:
        raise ConfigError(error)


def refuse_bad_run(cfg: DictConfig) -> None:
    """A single run's composed config refused before any callback or job writes a file
    (checked by Hydra's ``run``: :func:`hrl_trpo.app.hydra_adapter.check_composed_runs`): a
    preset that defines a sweep, an empty ``hydra.run.dir``."""
    refuse_sweep_preset(cfg)
    refuse_empty(cfg, "hydra.run.dir", "the run's directory, e.g. hydra.run.dir=runs/first")


def refuse_bad_sweep(cfg: DictConfig, loader: ConfigLoader) -> None:
    """A sweep's composed config refused before its directory is claimed or any file written
    (checked by Hydra's ``multirun``: :func:`hrl_trpo.app.hydra_adapter.check_composed_sweeps`):
    an empty ``hydra.sweep.dir`` or ``subdir``, the launcher's settings, a search's settings
    and space (:func:`hrl_trpo.sweeps.search.check_search_config`), every job of a grid
    (:func:`check_grid`). Another sweeper's sweep is its own to check."""
    refuse_empty(cfg, "hydra.sweep.dir", "the sweep's directory, e.g. hydra.sweep.dir=runs/s")
    refuse_empty(cfg, "hydra.sweep.subdir", "each job's directory in it (the default: its number)")
    check_launcher_settings(cfg.hydra.launcher)
    target = str(OmegaConf.select(cfg, "hydra.sweeper._target_") or "")
    if target.endswith(".SearchSweeper"):
        from hrl_trpo.sweeps.search import check_search_config

        check_search_config(cfg, loader)
    elif target.endswith((".GridSweeper", ".BasicSweeper")):
        check_grid(cfg, loader)


def check_launcher_settings(launcher: DictConfig) -> None:
    """A seed-group launcher's settings (:func:`hrl_trpo.sweeps.launch.check_launcher`), and
    Hydra's joblib launcher's ``n_jobs``, which joblib refuses only as the jobs start: 0."""
    target = str(launcher.get("_target_", ""))
    if target.startswith("hydra_plugins.hrl_trpo_launcher."):
        from hrl_trpo.sweeps.launch import check_launcher

        check_launcher(launcher)
    elif target.endswith(".JoblibLauncher") and launcher.get("n_jobs") == 0:
        raise ConfigError(
            "hydra.launcher.n_jobs=0 is invalid: give the number of workers, or -1 for one per core"
        )


def refuse_empty(cfg: DictConfig, key: str, what: str) -> None:
    """An empty directory key would put the run (or sweep, or every job) in the directory above
    it, the current one for a run or sweep: refused. A value made of interpolations (a job's
    subdir, resolved per job) counts as given."""
    parent, name = key.rsplit(".", 1)
    node = OmegaConf.select(cfg, parent)
    if not isinstance(node, DictConfig) or name not in node:
        return
    value = OmegaConf.to_container(node, resolve=False)[name]  # type: ignore[index]
    text = "" if value is None else str(value)
    if not text.strip():
        raise ConfigError(f"{key}={text!r} is empty: give {what}")


def check_grid(cfg: DictConfig, loader: ConfigLoader) -> None:
    """Every job of a grid sweep (``-m``) expanded (:func:`hrl_trpo.app.hydra_adapter.sweep_jobs`:
    an empty sweep is refused), composed, its values checked (:func:`hrl_trpo.config.validate`)
    and each env it names made and played one step, so a sweep with one bad job starts none. A
    family of jobs that differ only in ``seed`` is composed once, each other seed applied to it
    as Hydra applies an override. The checks that need torch (the policies' memory) or a job's
    directory (``resume=true``) are each job's launcher's, made before it writes in the job's
    directory: a sweep's launching process never imports torch."""
    from hrl_trpo.config import validate
    from hrl_trpo.sweeps.launch import keep_first, task_config

    size = OmegaConf.select(cfg, "hydra.sweeper.max_batch_size")
    if size is not None and size < 1:
        raise ConfigError(
            f"hydra.sweeper.max_batch_size={size} is invalid: must be >= 1, or null (one batch)"
        )
    try:
        jobs = hydra_adapter.sweep_jobs(cfg, loader)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    families: dict[tuple[str, ...], DictConfig] = {}  # a seed family's run config, by the rest
    envs: set[str] = set()  # the envs checked, as YAML
    for job in jobs:
        seeds = [o for o in job if o.split("=", 1)[0] == "seed"]
        family = tuple(o for o in job if o not in seeds)
        if len(seeds) == 1 and family in families:  # another seed: applied as Hydra would
            task = families[family]
            hydra_adapter.apply_overrides(task, seeds)
            validate(task, seeds)  # the family's other overrides were checked as typed
            continue
        sweep_config = loader.load_sweep_config(cfg, job)
        keep_first(cfg, job, sweep_config)  # its jobs' workers take it rather than compose it
        task = task_config(sweep_config)
        if len(seeds) == 1:
            families[family] = task
        validate(task, job)  # job: its overrides as typed (a bool given as 7 is refused)
        sized = {k: task.algo.get(k) for k in ("distance", "batch_steps", "memory")}
        env = OmegaConf.to_yaml({"env": task.env, **sized})
        if env not in envs:
            check_env(task.env, task.algo)
            envs.add(env)


def check_env(env_cfg: DictConfig, algo: DictConfig) -> None:
    """The env ``env.*`` describes made, its spaces ones a policy takes, room for its sub-envs
    and ``algo``'s batches, a first step played and ``algo``'s WGPPI distance one its actions
    have, as a run's preflight checks them (:func:`hrl_trpo.envs.make.make_env`,
    :mod:`hrl_trpo.core.spaces`, :mod:`hrl_trpo.app.room`,
    :func:`hrl_trpo.envs.make.check_first_step`)."""
    from hrl_trpo.app.room import (
        available_memory,
        check_batch_room,
        check_distance,
        check_env_room,
    )
    from hrl_trpo.core.spaces import check_learnable
    from hrl_trpo.envs.make import check_first_step, make_env

    env = make_env(env_cfg)
    try:
        check_learnable(env_cfg.id, env)
        available = available_memory()
        check_env_room(env_cfg, env, available)
        check_batch_room(algo, env, available)
        check_first_step(env, env_cfg)
        check_distance(algo, env_cfg.id, env.action_space)
    finally:
        env.close()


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


_NOT_A_SWEEP = ("-c", "--cfg", "-i", "--info", "-h", "--help", "--hydra-help", "-p", "--package",
                "-sc", "--shell-completion", "--experimental-rerun")  # fmt: skip
"""Hydra's flags that print or rerun rather than sweep."""
_OTHER_LAUNCH = ("hydra/launcher", "hydra.launcher", "hydra/sweeper", "hydra.sweeper")


def pool_workers(argv: Sequence[str]) -> int | None:
    """How many worker processes a sweep's seed groups will run on, when the command line
    ``argv`` alone says it (then :func:`hrl_trpo.sweeps.launch.start_worker_pool` starts them
    before the sweep is composed): ``-m`` with the default launcher, sweeper and configs, one
    worker per core. None for anything else, or on one core (the groups run in this process)."""
    keys = [a.split("=", 1)[0].lstrip("+~") for a in argv if not a.startswith("-")]
    if not {"-m", "--multirun"} & set(argv) or any(a.startswith(_OTHER_CONFIGS) for a in argv):
        return None
    if set(_NOT_A_SWEEP) & set(argv) or any(k.startswith(_OTHER_LAUNCH) for k in keys):
        return None
    import joblib  # a sweep's only: a single run never needs it

    workers = joblib.cpu_count()
    return workers if workers > 1 else None


SPACE = "hydra.sweeper.params."
"""Where a search's space is: a dict keyed by whole keys (``algo.k``)."""


def refuse_dotted_space_entry(argv: Sequence[str]) -> None:
    """A search space's entry set by its path (``hydra.sweeper.params.algo.k=...``) reaches Hydra
    as a path into the dict, or as a sweep of Hydra's own config: refused in one line giving the
    form that works, a dict merged into the preset's space."""
    for arg in argv:
        key, sep, value = arg.partition("=")
        key = key.lstrip("+~")
        entry, bare = key[len(SPACE) :], value.strip("'\"")
        if sep and key.startswith(SPACE) and "." in entry:
            dict_form = f"""'hydra.sweeper.params={{{entry}: "{bare}"}}'"""
            fail(
                PROG,
                f"{arg!r}: a search space's entry is keyed by its whole key; give it as a dict, "
                f"merged into the preset's space: {dict_form}",
            )


def main() -> None:
    """``python -m hrl_trpo``: a sweep's worker processes started first (:func:`pool_workers`),
    then the app; the workers are killed once it ends (every group's results are back)."""
    refuse_dotted_space_entry(sys.argv[1:])
    logging.raiseExceptions = False  # hrl_trpo.log on a full disk: the run's one line, no traceback
    hydra_adapter.compose_mode_only_if(mode_needs_composing)
    hydra_adapter.check_composed_runs(refuse_bad_run)
    hydra_adapter.check_composed_sweeps(refuse_bad_sweep)
    workers = pool_workers(sys.argv[1:])
    if workers is not None:
        start_worker_pool(workers)
    try:
        run_app(with_key_hints(app), PROG, user_errors=(OSError, RunFault))
    finally:
        stop_worker_pool()
