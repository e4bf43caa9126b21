"""Find the runs under sweep dirs and load them into one tidy DataFrame (one row per run x
iteration), saying which runs are unreadable, salvaged, incomplete or duplicated and why.

A run is a directory holding ``metrics.mcap`` and/or ``.hydra/config.yaml``; a sweep root holds
``multirun.yaml`` beside its runs. A run's config is the resolved one attached to its log (else
``.hydra/config.yaml``). Curves and statistics use only the ``included`` runs.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import shlex
import warnings
from collections.abc import Iterable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import yaml

from hrl_trpo.config import RECORD_FREE, flatten_config, with_schema_defaults
from hrl_trpo.logs import METRICS_FILE
from hrl_trpo.logs.mcaplog import McapLogError, read_run
from hrl_trpo.report.config import Incomplete, ReportError
from hrl_trpo.shared import FAULT

HYDRA_DIR = ".hydra"
MULTIRUN_FILE = "multirun.yaml"
EPISODE_WINDOW = 100
RUN_COLUMNS = ("run_dir", "figure", "algo", "method", "env", "seed", "status")
NOT_RUN_DEFINING = ("seed", "torch_threads", *RECORD_FREE)
"""Config keys that may differ between runs of one method without making it another method."""

OK, SALVAGED, INCOMPLETE, UNREADABLE, DUPLICATE = (
    "ok",
    "salvaged",
    "incomplete",
    "unreadable",
    "duplicate",
)


@dataclass
class RunFile:
    """What one run directory holds, as read (picklable, so workers can return it)."""

    run_dir: Path
    figure: str = "runs"
    config: dict[str, Any] = field(default_factory=dict)
    overrides: list[str] = field(default_factory=list)
    metadata: dict[str, str] = field(default_factory=dict)
    iterations: pd.DataFrame | None = None
    best_100_episode: float = math.nan
    status: str = OK
    reason: str = ""


@dataclass(frozen=True)
class Experiment:
    """One sweep root (or single run): the command that made it and its runs."""

    root: Path
    command: str
    sweeper_params: dict[str, Any]
    launcher: str
    run_dirs: tuple[str, ...]


@dataclass
class Sweep:
    """Every run found: ``frame`` (tidy rows of every readable run), ``runs`` (one row per run
    directory with its status and reason), configs and MCAP metadata keyed by ``run_dir``."""

    frame: pd.DataFrame
    runs: pd.DataFrame
    configs: dict[str, dict[str, Any]]
    metadata: dict[str, dict[str, str]]
    experiments: list[Experiment]

    @property
    def problems(self) -> pd.DataFrame:
        """Runs that are not used as they are: excluded, or truncated."""
        return self.runs[(self.runs["status"] != OK) | self.runs["truncated_to"].notna()]

    def curves(self) -> pd.DataFrame:
        """Rows of the included runs, each panel cut to its runs' common length."""
        runs = self.runs[self.runs["included"]]
        if runs.empty:  # nothing usable (every run killed, say): no rows, not a type error
            return self.frame.iloc[0:0]
        rows = self.frame[self.frame["run_dir"].isin(runs["run_dir"])]
        length = rows["run_dir"].map(runs.set_index("run_dir")["length"])
        return rows[rows["iteration"] < length].reset_index(drop=True)


def discover(paths: Iterable[str | Path]) -> list[Path]:
    """Every run directory under ``paths`` (each a sweep root, a parent of sweeps, or a run)."""
    found: set[Path] = set()
    for path in map(Path, paths):
        if not path.is_dir():
            raise ReportError(f"sweep dir {str(path)!r} does not exist or is not a directory")
        runs = {p.parent for p in path.rglob(METRICS_FILE)}
        runs |= {p.parent.parent for p in path.rglob(f"{HYDRA_DIR}/config.yaml")}
        if not runs:
            raise ReportError(
                f"sweep dir {str(path)!r} holds no run ({METRICS_FILE} or {HYDRA_DIR}/config.yaml)"
            )
        found |= {r.resolve() for r in runs}
    return sorted(found, key=_natural_key)


def _natural_key(path: Path) -> tuple[Any, ...]:
    """Sort ``.../10_seed=10`` after ``.../9_seed=9``."""
    head = path.name.partition("_")[0]
    return (str(path.parent), int(head) if head.isdigit() else math.inf, path.name)


def _yaml(path: Path) -> Any:
    return yaml.safe_load(path.read_text()) if path.is_file() else None


def read_one(run_dir: Path, figure: str = "auto") -> RunFile:
    """Read one run directory; never raises for a damaged run, it records why instead.

    Its ``/episode`` records are read only for a figure that reports a best 100-episode average.
    """
    run = RunFile(run_dir)
    try:
        run.config = _yaml(run_dir / HYDRA_DIR / "config.yaml") or {}
        run.overrides = [str(o) for o in _yaml(run_dir / HYDRA_DIR / "overrides.yaml") or []]
    except (OSError, yaml.YAMLError) as e:
        run.status, run.reason = UNREADABLE, f"bad {HYDRA_DIR} files ({type(e).__name__}: {e})"
        return run
    run.figure = _figure(run.overrides, figure)
    if not (run_dir / METRICS_FILE).is_file():
        run.status, run.reason = UNREADABLE, f"no {METRICS_FILE} (the run never started logging)"
        return run
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the salvage warning is kept as the run's reason
            data = read_run(run_dir / METRICS_FILE)
    except McapLogError as e:
        run.status, run.reason = UNREADABLE, str(e).removeprefix(f"{run_dir / METRICS_FILE}: ")
        return run
    run.config = data.config or run.config  # resolved; .hydra/config.yaml may hold ${...}
    run.config = with_schema_defaults(run.config) if run.config else run.config
    if data.overrides is not None:  # the run's own record of its command line
        run.overrides = data.overrides
        run.figure = _figure(run.overrides, figure)
    run.metadata = data.metadata.get("run", {})
    if not run.config:
        run.status, run.reason = UNREADABLE, "no config (.hydra/config.yaml nor MCAP attachment)"
        return run
    it = data.iterations
    if not len(it):
        run.status, run.reason = (
            UNREADABLE,
            "no /iteration record" + (f"; {data.problem}" if data.problem else ""),
        )
        return run
    run.iterations = _expand_lists(it)
    episodes = data.episodes
    if len(episodes) >= EPISODE_WINDOW:
        rolling = episodes["return"].rolling(EPISODE_WINDOW).mean()
        run.best_100_episode = float(rolling.max())
    configured = run.config.get("iterations")
    logged = len(it)
    if not np.array_equal(it["iteration"].to_numpy(), np.arange(logged)):
        run.status, run.reason = INCOMPLETE, "iteration numbers are not 0, 1, ..., n-1"
    elif data.salvaged:
        run.status = SALVAGED
        run.reason = f"salvaged {logged} of {configured} iterations: {data.problem}"
    elif configured is not None and logged < configured:
        run.status = INCOMPLETE
        run.reason = f"{logged} of {configured} iterations (the run stopped early)"
        faults = data.tables.get(FAULT)
        if faults is not None and "action" in faults and (faults["action"] == "failed").any():
            detail = faults.loc[faults["action"] == "failed", "detail"].iloc[0]
            run.reason = f"{logged} of {configured} iterations (failed at a bad value: {detail})"
    return run


def _expand_lists(df: pd.DataFrame) -> pd.DataFrame:
    """List-valued metrics (``option_usage``) become one float column per entry."""
    out = []
    for name in df.columns:
        col = df[name]
        if col.dtype == object and col.map(lambda v: isinstance(v, list)).any():
            rows = [v if isinstance(v, list) else [] for v in col]
            width = max(map(len, rows))
            padded = [row + [math.nan] * (width - len(row)) for row in rows]
            wide = pd.DataFrame(padded, index=df.index, dtype=float)
            out.append(wide.add_prefix(f"{name}_"))
        else:
            out.append(col)
    return pd.concat(out, axis=1)


def read_all(run_dirs: Sequence[Path], figure: str = "auto", workers: int = 1) -> list[RunFile]:
    """:func:`read_one` for every run, in ``workers`` processes (0: one per core). Starting
    them costs about what one process takes to read a figure's sweep: they pay for big ones."""
    if workers == 0:
        workers = len(os.sched_getaffinity(0))
    workers = min(workers, len(run_dirs))
    if workers <= 1:
        return [read_one(d, figure) for d in run_dirs]
    methods = multiprocessing.get_all_start_methods()
    context = multiprocessing.get_context("fork" if "fork" in methods else None)
    chunksize = max(1, len(run_dirs) // workers // 4)
    with ProcessPoolExecutor(workers, mp_context=context) as pool:
        return list(pool.map(read_one, run_dirs, [figure] * len(run_dirs), chunksize=chunksize))


def config_value(config: Mapping[str, Any], key: str, default: Any = None) -> Any:
    """``config["a"]["b"]`` for key ``a.b``, or ``default``."""
    node: Any = config
    for part in key.split("."):
        if not isinstance(node, Mapping) or part not in node:
            return default
        node = node[part]
    return node


def method_label(config: Mapping[str, Any]) -> str:
    """``algo.name``, plus ``+<baseline>`` for a baseline other than none on a non-KNN algo."""
    algo = str(config_value(config, "algo.name", "?"))
    baseline = config_value(config, "algo.baseline")
    if baseline not in (None, "none") and algo != "knn":
        return f"{algo}+{baseline}"
    return algo


def _override_values(overrides: Sequence[str], config: Mapping[str, Any]) -> dict[str, Any]:
    """``key=value`` overrides as columns: a config key's resolved value, else the parsed text."""
    out: dict[str, Any] = {}
    for item in overrides:
        key, sep, text = item.partition("=")
        key = key.lstrip("+~")
        if not sep or key.startswith("hydra.") or key in RUN_COLUMNS:
            continue
        value = config_value(config, key, _Missing)
        if value is _Missing or isinstance(value, Mapping):
            try:
                value = yaml.safe_load(text)
            except yaml.YAMLError:
                value = text
        out[key] = value if not isinstance(value, list | dict) else str(value)
    return out


class _Missing:
    pass


def _figure(overrides: Sequence[str], figure: str) -> str:
    if figure != "auto":
        return figure
    for item in overrides:
        key, _, value = item.partition("=")
        if key.lstrip("+~") == "experiment" and value:
            return value
    return "runs"


def _run_row(run: RunFile) -> dict[str, Any]:
    cfg = run.config
    it = run.iterations
    return {
        "run_dir": str(run.run_dir),
        "figure": run.figure,
        "algo": config_value(cfg, "algo.name", run.metadata.get("algo")),
        "method": method_label(cfg) if cfg else run.metadata.get("algo", "?"),
        "env": config_value(cfg, "env.id", run.metadata.get("env")),
        "seed": _int(config_value(cfg, "seed", run.metadata.get("seed"))),
        "status": run.status,
        "reason": run.reason,
        "iterations": config_value(cfg, "iterations"),
        "logged": 0 if it is None else len(it),
        "env_steps": math.nan if it is None else float(it["env_steps"].iloc[-1]),
        "wall_time": math.nan if it is None or "wall_time" not in it else it["wall_time"].iloc[-1],
        "best_100_episode": run.best_100_episode,
        "git_commit": run.metadata.get("git_commit"),
        "sweep": str(_sweep_root(run.run_dir)),
    }


def _int(value: Any) -> int | None:
    try:
        return int(value)
    except (TypeError, ValueError):
        return None


def _sweep_root(run_dir: Path) -> Path:
    return run_dir.parent if (run_dir.parent / MULTIRUN_FILE).is_file() else run_dir


def _split_methods(runs: pd.DataFrame, configs: Mapping[str, Mapping[str, Any]]) -> pd.Series:
    """Runs of one method whose configs differ (beyond the seed) are labelled apart, e.g.
    ``vanilla [algo.delta=0.01]``, so that different settings are never averaged together."""
    labels = runs["method"].copy()
    for _, group in runs[runs["included"]].groupby(["figure", "env", "method"]):
        flat = pd.DataFrame(
            [flatten_config(configs[r]) for r in group["run_dir"]], index=group.index
        )
        flat = flat.drop(columns=[c for c in NOT_RUN_DEFINING if c in flat])
        varying = [c for c in flat if flat[c].astype(str).nunique() > 1]
        if varying:
            suffix = [
                ", ".join(f"{k}={v}" for k, v in zip(varying, row, strict=True))
                for row in flat[varying].itertuples(index=False)
            ]
            labels[group.index] = group["method"] + " [" + pd.Series(suffix, group.index) + "]"
    return labels


def _mark_duplicates(runs: pd.DataFrame) -> None:
    key = ["figure", "env", "method", "seed"]
    included = runs[runs["included"]]
    dup = included.duplicated(key, keep="first")
    first = included[~dup].set_index(key)["run_dir"]
    for idx in included.index[dup]:
        row = runs.loc[idx]
        runs.loc[idx, ["status", "included"]] = [DUPLICATE, False]
        original = first.loc[tuple(row[k] for k in key)]
        runs.loc[idx, "reason"] = f"same figure, env, method and seed as {original}"


def _lengths(runs: pd.DataFrame) -> None:
    """``length``: the iterations a run contributes, its panel's shortest included run."""
    included = runs["included"]
    common = runs[included].groupby(["figure", "env"])["logged"].transform("min")
    runs["length"] = pd.Series(common, index=runs.index)
    cut = included & (runs["length"] < runs["logged"])
    runs["truncated_to"] = runs["length"].where(cut)


def experiment(root: Path, run_dirs: Sequence[str], overrides: Sequence[str]) -> Experiment:
    """The command that made a sweep (from ``multirun.yaml``) or a single run."""
    multirun = _yaml(root / MULTIRUN_FILE) if (root / MULTIRUN_FILE).is_file() else None
    if multirun is None:
        command = shlex.join(["python", "-m", "hrl_trpo", *overrides])
        return Experiment(root, command, {}, "", tuple(run_dirs))
    hydra = multirun.get("hydra", {})
    given = hydra.get("overrides", {})
    hydra_overrides = [o for o in given.get("hydra", []) if not o.startswith("hydra.mode=")]
    command = shlex.join(
        ["python", "-m", "hrl_trpo", "-m", *given.get("task", []), *hydra_overrides]
    )
    sweeper = hydra.get("sweeper", {}).get("params") or {}
    launcher = str(hydra.get("launcher", {}).get("_target_", ""))
    return Experiment(root, command, dict(sweeper), launcher, tuple(run_dirs))


def load(
    paths: Iterable[str | Path],
    figure: str = "auto",
    incomplete: Incomplete = Incomplete.exclude,
    workers: int = 1,
) -> Sweep:
    """Discover, read and classify every run under ``paths`` (see :class:`Sweep`).

    ``figure`` assigns every run to one figure; ``auto`` takes each run's ``experiment=``
    override (``runs`` without one). Salvaged and incomplete runs are excluded, or with
    ``incomplete=truncate`` kept and their panel cut to its shortest run.
    """
    files = read_all(discover(paths), figure, workers)
    runs = pd.DataFrame([_run_row(f) for f in files])
    usable = runs["status"] == OK
    if incomplete is Incomplete.truncate:
        usable |= runs["status"].isin([SALVAGED, INCOMPLETE]) & (runs["logged"] > 0)
    runs["included"] = usable
    configs = {str(f.run_dir): f.config for f in files}
    runs["method"] = _split_methods(runs, configs)
    _mark_duplicates(runs)
    _lengths(runs)

    frames = []
    for f, (_, row) in zip(files, runs.iterrows(), strict=True):
        if f.iterations is None:
            continue
        it = f.iterations
        columns = {c: row[c] for c in RUN_COLUMNS}
        columns |= _override_values(f.overrides, f.config)
        head = pd.DataFrame({k: [v] * len(it) for k, v in columns.items()}, index=it.index)
        frames.append(pd.concat([head, it.drop(columns=[c for c in head if c in it])], axis=1))
    frame = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()
    metrics = _metric_columns(files)
    overrides = sorted(c for c in frame.columns if c not in RUN_COLUMNS and c not in metrics)
    frame = frame.reindex(columns=[*RUN_COLUMNS, *overrides, *metrics])

    by_root: dict[Path, list[RunFile]] = {}
    for f in files:
        by_root.setdefault(_sweep_root(f.run_dir), []).append(f)
    experiments = [
        experiment(root, [str(f.run_dir) for f in fs], fs[0].overrides)
        for root, fs in by_root.items()
    ]
    return Sweep(
        frame=frame,
        runs=runs,
        configs=configs,
        metadata={str(f.run_dir): f.metadata for f in files},
        experiments=experiments,
    )


def _metric_columns(files: Sequence[RunFile]) -> list[str]:
    """Metric columns in first-seen order, ``iteration`` and ``env_steps`` first."""
    seen: dict[str, None] = {"iteration": None, "env_steps": None}
    for f in files:
        if f.iterations is not None:
            seen |= dict.fromkeys(c for c in f.iterations.columns if c not in RUN_COLUMNS)
    return list(seen)
