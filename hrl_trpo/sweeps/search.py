"""Bayesian hyperparameter search (TPE) over Optuna's ask-and-tell API: what the search sweeper
(``hydra/sweeper=search``, ``hydra_plugins/hrl_trpo_sweeper``) runs.

Each trial is one configuration evaluated on ``seeds`` seeds (``seed=0..seeds-1``, launched
together: a seed group); its value is the mean of their objectives (``objective=...``), so one
lucky seed cannot win. ``n_jobs`` trials are asked and launched at once. The study lives in
SQLite in the sweep directory, so the same command continues it. Afterwards the best
configuration and the baseline (the preset's own values: the thesis's) are re-run on
``fresh_seeds`` seeds the search never used, and :mod:`hrl_trpo.report.search` writes the
search's report.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hydra.core.config_loader import ConfigLoader
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.override_parser.types import ChoiceSweep, IntervalSweep, Override, RangeSweep
from hydra.core.utils import JobReturn, JobStatus
from omegaconf import DictConfig, OmegaConf

from hrl_trpo.config import ConfigError
from hrl_trpo.shared import UserError
from hrl_trpo.sweeps.objective import OBJECTIVES, STUDY_FILE

log = logging.getLogger("hrl_trpo")

FRESH_BEST, FRESH_BASELINE = 1_000_000, 900_000
"""Job numbers of the fresh-seed runs: the baseline's ``900000 + i``, trial t's best
``1000000 + t * fresh_seeds + i`` (so a re-evaluation of the same trial finds its runs)."""

Launch = Callable[[Sequence[Sequence[str]], int], Sequence[JobReturn]]
"""The launcher's ``launch(job_overrides, initial_job_idx)``."""


@dataclass(frozen=True)
class SearchSettings:
    """``hydra.sweeper.*`` of the search sweeper (schema: ``SearchSweeperConf``)."""

    n_trials: int
    n_jobs: int
    seeds: int
    fresh_seeds: int
    fresh_seed_start: int
    sampler_seed: int
    study_name: str
    storage: str | None
    params: dict[str, str]


SEED_LIMIT = 2**32
"""TPE's seed (``sampler_seed`` plus the study's trials) is numpy's: below 2**32."""


def search_settings(sweeper: Mapping[str, Any]) -> SearchSettings:
    """``hydra.sweeper.*`` (without ``_target_``) as :class:`SearchSettings`, each value checked:
    a key the search does not have, a count below its least, a TPE seed numpy refuses or an
    empty study name is a :class:`ConfigError` naming it."""
    keys = [f.name for f in dataclasses.fields(SearchSettings)]
    for key in sweeper:
        if key not in keys:
            raise ConfigError(
                f"hydra.sweeper.{key} is not a key of the search sweeper: its keys are "
                f"{', '.join(keys)}"
            )
    params = {str(k): str(v) for k, v in (sweeper.get("params") or {}).items()}
    settings = SearchSettings(**{**sweeper, "params": params})
    for key, least in (("n_trials", 1), ("n_jobs", 1), ("seeds", 1), ("fresh_seeds", 0)):
        value = getattr(settings, key)
        if value < least:
            raise ConfigError(f"hydra.sweeper.{key}={value} is invalid: must be >= {least}")
    if settings.fresh_seed_start < settings.seeds:
        raise ConfigError(
            f"hydra.sweeper.fresh_seed_start={settings.fresh_seed_start} overlaps the search's "
            f"seeds 0..{settings.seeds - 1}"
        )
    if not 0 <= settings.sampler_seed < SEED_LIMIT:
        raise ConfigError(
            f"hydra.sweeper.sampler_seed={settings.sampler_seed} is invalid: must be in "
            f"0..{SEED_LIMIT - 1} (TPE's seed)"
        )
    if not settings.study_name.strip():
        raise ConfigError(
            f"hydra.sweeper.study_name={settings.study_name!r} is invalid: name the study"
        )
    return settings


def search_space(params: dict[str, str]) -> dict[str, Any]:
    """``hydra.sweeper.params`` (Hydra's override syntax: ``interval(a, b)`` (floats),
    ``tag(log, interval(a, b))``, ``tag(int, interval(a, b))``, ``range(a, b[, step])`` (the
    integers a, a + step, ... below b), ``choice(x, y, ...)``) as Optuna distributions. Raises
    :class:`ConfigError` for anything else."""
    import optuna.distributions as d

    parser = OverridesParser.create()
    space: dict[str, Any] = {}
    for key, text in params.items():
        try:
            (override,) = parser.parse_overrides([f"{key}={text}"])
        except Exception as e:
            raise ConfigError(
                f"hydra.sweeper.params.{key}={text!r} cannot be parsed: {e}"
            ) from None
        if key == "seed":
            raise ConfigError(
                f"hydra.sweeper.params.seed={text!r}: seed is set by the search (seeds "
                "0..seeds-1 per trial: hydra.sweeper.seeds), not searched"
            )
        try:
            space[key] = _distribution(key, text, override, d)
        except ConfigError:
            raise
        except ValueError as e:  # Optuna's own refusal of a distribution
            raise ConfigError(f"hydra.sweeper.params.{key}={text!r}: {e}") from None
    if not space:
        raise ConfigError("hydra.sweeper.params is empty: give the search space to search")
    return space


def _distribution(key: str, text: str, override: Override, d: Any) -> Any:
    value = override.value()
    log_scale = "log" in getattr(value, "tags", set())
    if isinstance(value, IntervalSweep):
        low, high = value.start, value.end
        if low is None or high is None or not -math.inf < low < high < math.inf:
            raise ConfigError(f"hydra.sweeper.params.{key}={text!r}: needs low < high, both finite")
        if log_scale and low <= 0:
            raise ConfigError(f"hydra.sweeper.params.{key}={text!r}: a log scale needs low > 0")
        if "int" in value.tags:  # Hydra's intervals are floats: tag(int, ...) makes integers
            return d.IntDistribution(int(low), int(high), log=log_scale)
        return d.FloatDistribution(float(low), float(high), log=log_scale)
    if isinstance(value, RangeSweep):
        step = 1 if value.step is None else value.step
        values = list(range(int(value.start), int(value.stop), int(step)))
        if not values or any(v != int(v) for v in (value.start, value.stop, step)):
            raise ConfigError(f"hydra.sweeper.params.{key}={text!r}: needs an integer range")
        return d.IntDistribution(values[0], values[-1], step=int(step), log=log_scale)
    if isinstance(value, ChoiceSweep):
        return d.CategoricalDistribution(list(value.list))
    raise ConfigError(
        f"hydra.sweeper.params.{key}={text!r} is not a search space: use interval(a, b), "
        "tag(log, interval(a, b)), tag(int, interval(a, b)), range(a, b) or choice(x, y, ...)"
    )


def extremes(space: dict[str, Any]) -> list[dict[str, Any]]:
    """Corner points of ``space`` that together hold every bound and every choice: all
    parameters at their low ends, then each parameter alone at its other values."""
    import optuna.distributions as d

    def ends(dist: Any) -> list[Any]:
        if isinstance(dist, d.CategoricalDistribution):
            return list(dist.choices)
        return [dist.low, dist.high]

    base = {k: ends(v)[0] for k, v in space.items()}
    points = [base]
    for key, dist in space.items():
        points += [{**base, key: value} for value in ends(dist)[1:]]
    return points


def check_space(space: dict[str, Any], compose: Callable[[list[str]], DictConfig]) -> None:
    """Refuse, before any trial, a space one of whose bounds or choices no run can use: every
    corner (:func:`extremes`) is composed and checked as a run would be."""
    from hrl_trpo.app.run import preflight

    for point in extremes(space):
        try:
            preflight(compose(_overrides(point)))
        except UserError as e:
            raise ConfigError(f"the search space reaches a value no run can use: {e}") from None


def job_config(loader: ConfigLoader, master: DictConfig, overrides: list[str]) -> DictConfig:
    """A job's run config composed from the sweep's ``master`` config: without its hydra node,
    with the schema's type (as Hydra's ``run_job`` hands it to the run)."""
    from hrl_trpo.sweeps.launch import task_config

    return task_config(loader.load_sweep_config(master, overrides))


def check_search_config(config: DictConfig, loader: ConfigLoader) -> None:
    """The checks of the search a composed ``hydra/sweeper=search`` config starts
    (:func:`search_settings`, :func:`check_search`), made from the config alone: the Hydra edge
    makes them before the sweep's directory is claimed, so a refused search writes nothing."""
    sweeper = OmegaConf.to_container(config.hydra.sweeper, resolve=True)
    assert isinstance(sweeper, dict)
    sweeper.pop("_target_", None)
    settings = search_settings({str(k): v for k, v in sweeper.items()})
    arguments = [str(o) for o in config.hydra.overrides.task]
    check_search(settings, arguments, lambda overrides: job_config(loader, config, overrides))
    study = Path(str(config.hydra.sweep.dir)) / STUDY_FILE
    if settings.storage is None and study.is_file():  # an earlier search's, to go on with
        _check_storage(f"sqlite:///{study.resolve()}", f"hydra.sweep.dir's {STUDY_FILE}")


def _overrides(params: dict[str, Any]) -> list[str]:
    return [f"{k}={v!r}" if isinstance(v, float) else f"{k}={v}" for k, v in params.items()]


def _mean_objective(returns: Sequence[JobReturn]) -> float | None:
    """The trial's value: the mean of its seeds' objectives; ``None`` if a seed failed or gave
    no finite value."""
    values = []
    for ret in returns:
        if ret.status != JobStatus.COMPLETED:
            return None
        value = ret.return_value
        if value is None or not math.isfinite(float(value)):
            return None
        values.append(float(value))
    return sum(values) / len(values)


def check_search(
    settings: SearchSettings, arguments: Sequence[str], compose: Callable[[list[str]], DictConfig]
) -> dict[str, Any]:
    """Every check of a search before anything is written: its space (:func:`search_space`,
    each corner composed and checked as a run: :func:`check_space`), the command line's fixed
    overrides (no sweep, nothing the search sets) and a given storage opened once. Returns the
    space; a search already checked in this process (the Hydra edge checks it before the
    sweep's directory is claimed, then the sweeper runs it) is not checked again."""
    key = repr((settings, list(arguments)))
    if key in _CHECKED:
        return _CHECKED[key]
    space = search_space(settings.params)
    fixed = list(arguments)
    for override in OverridesParser.create().parse_overrides(fixed):
        if override.is_sweep_override():
            raise ConfigError(
                f"{override.input_line}: a search takes no sweep on the command line; put it "
                "in hydra.sweeper.params (seeds: hydra.sweeper.seeds)"
            )
        if override.get_key_element() in space or override.get_key_element() == "seed":
            raise ConfigError(
                f"{override.input_line}: {override.get_key_element()} is set by the search"
            )
    check_space(space, lambda params: compose(fixed + params + ["seed=0"]))
    if settings.storage is not None:  # the default is made in the sweep directory, later
        _check_storage(settings.storage)
    _CHECKED[key] = space
    return space


_CHECKED: dict[str, dict[str, Any]] = {}
"""The searches :func:`check_search` passed in this process, by settings and command line."""


def run_search(
    settings: SearchSettings,
    arguments: Sequence[str],
    objective: str,
    sweep_dir: Path,
    launch: Launch,
    compose: Callable[[list[str]], DictConfig],
    started: Callable[[], None] = lambda: None,
) -> list[Sequence[JobReturn]]:
    """Run ``settings.n_trials`` more trials of the study in ``sweep_dir``, then the fresh-seed
    re-evaluation and the report. ``arguments``: the command line's (fixed) overrides;
    ``started`` is called once every check (:func:`check_search`) has passed, before the study
    is opened."""
    import optuna

    space = check_search(settings, arguments, compose)
    fixed = list(arguments)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    started()

    storage = settings.storage or f"sqlite:///{(sweep_dir / STUDY_FILE).resolve()}"
    existing = _trial_count(storage, settings.study_name)
    sampler = optuna.samplers.TPESampler(seed=(settings.sampler_seed + existing) % SEED_LIMIT)
    study = optuna.create_study(
        storage=storage,
        study_name=settings.study_name,
        direction=OBJECTIVES[objective],
        sampler=sampler,
        load_if_exists=True,
    )
    study.set_user_attr("objective", objective)
    study.set_user_attr("fixed", fixed)
    study.set_user_attr("seeds", settings.seeds)
    returns: list[Sequence[JobReturn]] = []
    asked = 0
    while asked < settings.n_trials:
        trials = [study.ask(space) for _ in range(min(settings.n_jobs, settings.n_trials - asked))]
        asked += len(trials)
        jobs = [
            [*fixed, *_overrides(t.params), f"seed={s}"]
            for t in trials
            for s in range(settings.seeds)
        ]
        done = launch(jobs, trials[0].number * settings.seeds)
        returns.append(done)
        for k, trial in enumerate(trials):
            value = _mean_objective(done[k * settings.seeds : (k + 1) * settings.seeds])
            if value is None:
                study.tell(trial, state=optuna.trial.TrialState.FAIL)
                log.warning("trial %d failed: %s", trial.number, _overrides(trial.params))
            else:
                study.tell(trial, value)
                best = study.best_trial
                log.info("trial %d: %s %s = %.4g (best so far: trial %d, %.4g)", trial.number,
                         _overrides(trial.params), objective, value, best.number,
                         best.value)  # fmt: skip
    if settings.fresh_seeds:
        returns.append(_fresh(study, settings, fixed, launch))
    from hrl_trpo.report.search import write_search_report

    path = write_search_report(sweep_dir, storage, settings.study_name)
    finished = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    best = f"best trial {study.best_trial.number}" if finished else "no trial finished"
    log.info("search: %d trials, %s -> %s", len(study.trials), best, path)
    return returns


def _check_storage(url: str, what: str | None = None) -> None:
    """Open Optuna's storage once, before anything is written: a bad URL, an unreachable
    database or a file that is not one is a one-line error naming it (``what``, default the
    ``hydra.sweeper.storage`` setting)."""
    import optuna
    import sqlalchemy.exc

    from hrl_trpo.report.search import storage_error

    try:
        optuna.storages.get_storage(url)
    except (sqlalchemy.exc.SQLAlchemyError, ValueError, OSError, ImportError) as e:
        what = what or f"hydra.sweeper.storage={url!r}"
        raise ConfigError(f"{what} cannot be opened: {storage_error(e)}") from None


def _trial_count(storage: str, name: str) -> int:
    import optuna

    try:
        return len(optuna.load_study(study_name=name, storage=storage).trials)
    except KeyError:  # no such study yet
        return 0


def _fresh(
    study: Any, settings: SearchSettings, fixed: list[str], launch: Launch
) -> Sequence[JobReturn]:
    """The best trial's configuration and the baseline, each on the fresh seeds (paired); runs
    already made by an earlier invocation are kept (``resume=true``)."""
    complete = [t for t in study.trials if t.value is not None]
    if not complete:
        log.warning("no trial completed: nothing to re-evaluate on fresh seeds")
        return []
    best = study.best_trial
    seeds = range(settings.fresh_seed_start, settings.fresh_seed_start + settings.fresh_seeds)
    baseline = [[*fixed, f"seed={s}", "resume=true"] for s in seeds]
    chosen = [[*fixed, *_overrides(best.params), f"seed={s}", "resume=true"] for s in seeds]
    first = FRESH_BEST + best.number * settings.fresh_seeds
    done = [*launch(baseline, FRESH_BASELINE), *launch(chosen, first)]
    study.set_user_attr(
        "fresh",
        {
            "trial": best.number,
            "seeds": list(seeds),
            "baseline_jobs": [FRESH_BASELINE + i for i in range(len(seeds))],
            "best_jobs": [first + i for i in range(len(seeds))],
        },
    )
    return done
