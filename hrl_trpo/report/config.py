"""Typed schema of ``conf/report.yaml`` (registered as ``report_schema``) and its value checks."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from enum import Enum
from pathlib import Path
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING

from hrl_trpo.config import ConfigError
from hrl_trpo.report.catalog import FIGURES, RETURN_RANGES
from hrl_trpo.sweeps.objective import OBJECTIVES, env_threshold

THRESHOLDS: dict[str, float] = {
    "CartPole-v0": 195.0,
    "CartPole-v1": 475.0,
    "Acrobot-v1": -100.0,
    "Swimmer-v5": 360.0,
}
"""The gym "solved" levels: ``thresholds``' default."""

BOUNDED_ENVS = ("CartPole-v0", "CartPole-v1", "Acrobot-v1")
"""The envs whose returns cannot leave their :data:`RETURN_RANGES` entry (Swimmer's and the
puddle world's ranges are readings, not bounds)."""

RETURN_BOUNDS: dict[str, tuple[float, float]] = {env: RETURN_RANGES[env] for env in BOUNDED_ENVS}
"""The least and the most an episode can return: ``return_bounds``' default, to which the sd
bands are clipped."""


class ReportError(ConfigError):
    """A user mistake (a missing sweep dir, no runs, a bad option): one line, exit != 0."""


class Export(Enum):
    none = "none"
    csv = "csv"
    parquet = "parquet"


class Band(Enum):
    """The band around each mean curve."""

    sd = "sd"  # mean ± 1 sd over seeds (the thesis's), clipped to the env's return_bounds
    clipped = "clipped"  # the same as sd (the name it had when sd was never clipped)
    raw = "raw"  # mean ± 1 sd over seeds, never clipped
    ci = "ci"  # the bootstrap CI of the mean at each point


class Incomplete(Enum):
    """What curves and statistics do with salvaged or incomplete runs (always listed)."""

    exclude = "exclude"
    truncate = "truncate"


@dataclass
class ReportConfig:
    """The report's options (``conf/report.yaml`` documents each). ``out_dir`` is where the CLI
    writes; :func:`hrl_trpo.report.build.make_report` takes its output directory as argument."""

    sweep_dirs: Any = MISSING
    name: str = "report"
    out_dir: str = "reports/${name}"
    figure: str = "auto"
    export: Export = Export.none
    incomplete: Incomplete = Incomplete.exclude
    threshold: float | None = None
    thresholds: dict[str, float] = field(default_factory=lambda: dict(THRESHOLDS))
    last_fraction: float = 0.1
    bootstrap_resamples: int = 2000
    confidence: float = 0.95
    alpha: float = 0.05
    sequential: bool = True
    seed: int = 0
    workers: int = 1
    objective: str = "auc"  # grid sweeps: auc | final | iters_to_threshold | steps_to_threshold
    band: Band = Band.sd
    return_bounds: dict[str, list[float]] = field(
        default_factory=lambda: {env: list(b) for env, b in RETURN_BOUNDS.items()}
    )
    smooth: int = 0

    def threshold_for(self, env: str) -> float:
        """``threshold`` if set, else the per-env default, else NaN (no threshold metric)."""
        return env_threshold(env, self.threshold, self.thresholds)


KEY_HELP: dict[str, str] = {
    "sweep_dirs": "sweep roots, parents of sweeps, or single runs (or give them as DIR...)",
    "name": "the report's name",
    "out_dir": "where report.md, claims.md, the figures and exports go (relative to the cwd)",
    "figure": "auto (each run's experiment=... override), or a figure: " + ", ".join(FIGURES),
    "export": "none | csv | parquet: the tidy per-iteration table and the run list",
    "incomplete": "salvaged or incomplete runs: exclude, or truncate (the panel cut to the "
    "shortest run)",
    "threshold": "one iterations-to-threshold level for every env; null: thresholds",
    "thresholds": "per env: the level iterations-to-threshold counts to (gym's 'solved')",
    "last_fraction": "final return = the mean over this last fraction of the iterations",
    "bootstrap_resamples": "resamples of each bootstrap CI",
    "confidence": "the level of the tables' CIs",
    "alpha": "the family-wise level of each claim's tests",
    "sequential": "claims are tested at looks (the thesis's seeds, then 50, 100), alpha spent "
    "over them; false: one fixed-sample test at alpha",
    "seed": "the bootstrap's seed",
    "workers": "processes reading runs (0: one per core)",
    "objective": "grid sweeps: the metric by swept value (" + ", ".join(OBJECTIVES) + ")",
    "band": "the curves' bands: sd (mean ± 1 sd over seeds, clipped to return_bounds), raw "
    "(never clipped), ci (bootstrap CI of the mean); clipped = sd",
    "return_bounds": "per env: [least, most] an episode can return (the sd bands' clip)",
    "smooth": "curves only: each run's mean over a trailing window of this many points (0: raw)",
}
"""What each key of :class:`ReportConfig` does, one line each (``--help``)."""


def register_configs() -> None:
    ConfigStore.instance().store(name="report_schema", node=ReportConfig)


def _check(ok: bool, key: str, value: Any, rule: str) -> None:
    if not ok:
        raise ReportError(f"{key}={value!r} is invalid: {rule}")


def checked(cfg: ReportConfig) -> ReportConfig:
    """Check the options no type can express; ``sweep_dirs`` becomes a tuple of paths."""
    dirs = cfg.sweep_dirs
    if isinstance(dirs, str | Path):
        dirs = [dirs]
    _check(
        isinstance(dirs, list | tuple)
        and len(dirs) > 0
        and all(isinstance(d, str | Path) for d in dirs),
        "sweep_dirs",
        dirs,
        "give one path or a list of paths, e.g. sweep_dirs=[runs/multirun/...]",
    )
    for d in dirs:
        found = "a file, not a directory" if Path(d).exists() else "no such directory"
        _check(Path(d).is_dir(), "sweep_dirs", str(d), found)
    name = Path(cfg.name)
    _check(
        bool(cfg.name) and not name.is_absolute() and ".." not in name.parts,
        "name",
        cfg.name,
        "must be a relative path without '..' (the report goes to reports/<name>)",
    )
    _check(
        cfg.figure == "auto" or cfg.figure in FIGURES,
        "figure",
        cfg.figure,
        f"must be auto or one of {', '.join(FIGURES)}",
    )
    _check(
        cfg.threshold is None or math.isfinite(cfg.threshold),
        "threshold",
        cfg.threshold,
        "must be a finite number, or null (each env's entry of thresholds)",
    )
    for env, level in cfg.thresholds.items():
        _check(math.isfinite(level), f"thresholds.{env}", level, "must be a finite number")
    _check(0 < cfg.last_fraction <= 1, "last_fraction", cfg.last_fraction, "must be in (0, 1]")
    _check(cfg.bootstrap_resamples >= 1, "bootstrap_resamples", cfg.bootstrap_resamples, ">= 1")
    _check(0 < cfg.confidence < 1, "confidence", cfg.confidence, "must be in (0, 1)")
    _check(0 < cfg.alpha < 1, "alpha", cfg.alpha, "must be in (0, 1)")
    _check(cfg.workers >= 0, "workers", cfg.workers, "must be >= 0 (0 = one per core)")
    _check(cfg.smooth >= 0, "smooth", cfg.smooth, "must be >= 0 (0 = the raw curves)")
    for env, bounds in cfg.return_bounds.items():
        _check(
            len(bounds) == 2 and bounds[0] < bounds[1],
            f"return_bounds.{env}",
            list(bounds),
            "must be [least, most] with least < most",
        )
    _check(
        cfg.objective in OBJECTIVES,
        "objective",
        cfg.objective,
        f"must be one of {', '.join(OBJECTIVES)}",
    )
    return replace(
        cfg,
        sweep_dirs=tuple(Path(d) for d in dirs),
        thresholds={str(k): float(v) for k, v in cfg.thresholds.items()},
    )


REPORTS = Path("reports")
"""The report CLI's root (relative to the cwd): ``out_dir`` is ``reports/<name>`` unless named."""


def check_out_dir(out_dir: str, name: str | None, root: Path = REPORTS) -> Path:
    """Where the report CLI may write, checked before anything is read or written. ``name``:
    the report's, when ``out_dir`` is its default ``reports/<name>``, which must lie in ``root``
    once symlinks are resolved (a symlink under ``reports/`` leads nowhere else); None when the
    user named ``out_dir``, which may be anywhere, but not through a symlink in the path as
    given (below the cwd, for a relative path)."""
    path = Path(out_dir)
    if name is not None:
        real, top = path.resolve(), root.resolve()
        if not real.is_relative_to(top):
            raise ReportError(
                f"name={name!r} leads outside {str(root)!r}: {out_dir!r} resolves to "
                f"{str(real)!r} through a symlink; pick another name, or name the directory "
                "with out_dir=..."
            )
        return path
    base = Path.cwd() if not path.is_absolute() else Path(path.anchor)
    for part in path.parts[1:] if path.is_absolute() else path.parts:
        base = base / part
        if base.is_symlink():
            raise ReportError(
                f"out_dir={out_dir!r} goes through the symlink {str(base)!r} -> "
                f"{str(base.readlink())!r}: name the directory it leads to"
            )
    return path


register_configs()
