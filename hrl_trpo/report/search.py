"""The report of a search (``hydra/sweeper=search``): ``search.md`` in its sweep directory, with
the best configuration, its objective and the baseline's re-evaluated on fresh seeds (mean, sd,
95% bootstrap CI, and the paired difference with its CI and Wilcoxon p), the optimisation
history and the parameter importances (Optuna's fANOVA), and their plots.

``python -m hrl_trpo.report.search DIR`` writes it again from the study and the runs in DIR.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from hrl_trpo.app.errors import OneLineParser, fail
from hrl_trpo.sweeps.objective import OBJECTIVE_FILE, OBJECTIVES

PROG = "hrl_trpo.report.search"
REPORT_FILE, HISTORY_PLOT, IMPORTANCE_PLOT = "search.md", "history.png", "importances.png"
RESAMPLES, CONFIDENCE = 2000, 0.95


def _fresh_values(sweep_dir: Path, jobs: list[int]) -> list[float]:
    """Each fresh run's objective, in seed order (NaN for a run without one)."""
    from hrl_trpo.sweeps.status import job_dirs

    dirs = job_dirs(sweep_dir)
    values = []
    for num in jobs:
        path = dirs.get(num)
        try:
            value = json.loads((path / OBJECTIVE_FILE).read_text())["value"]
        except (OSError, TypeError, ValueError, KeyError):
            value = None
        values.append(math.nan if value is None else float(value))
    return values


def _describe(x: np.ndarray) -> dict[str, float]:
    from hrl_trpo.report.stats import bootstrap_ci

    x = x[np.isfinite(x)]
    low, high = bootstrap_ci(x, RESAMPLES, CONFIDENCE, 0)
    sd = float(np.std(x, ddof=1)) if len(x) > 1 else math.nan
    return {"n": len(x), "mean": float(np.mean(x)) if len(x) else math.nan, "sd": sd,
            "low": low, "high": high}  # fmt: skip


def _g(v: float) -> str:
    return "–" if not math.isfinite(v) else f"{v:.4g}"


IMPORTANCE_TRIALS = 10
"""Below this many complete trials the importances come with a caveat: fANOVA's forest is fitted
to those trials alone."""


def write_search_report(sweep_dir: Path, storage: str, study_name: str) -> Path:
    """Write ``search.md`` and its plots into ``sweep_dir``; returns the report's path."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.load_study(study_name=study_name, storage=storage)
    objective = study.user_attrs.get("objective", "?")
    complete = [t for t in study.trials if t.value is not None]
    lines = _summary(study, study_name, objective, len(complete))
    if complete:
        params = sorted(study.best_trial.params)
        lines += _best(study.best_trial, params)
        if study.user_attrs.get("fresh"):
            lines += _fresh(sweep_dir, study.user_attrs["fresh"], objective)
        lines += _trials(complete, params, objective)
        lines += _history(sweep_dir, complete, objective)
        lines += _importance(sweep_dir, study, len(complete))
    else:
        lines.append("No trial completed.")
    path = sweep_dir / REPORT_FILE
    path.write_text("\n".join(lines) + "\n")
    return path


def _direction(objective: str) -> str:
    return OBJECTIVES.get(objective, "maximize")


def _summary(study: Any, study_name: str, objective: str, complete: int) -> list[str]:
    """The title and what was searched: objective, seeds, trial counts, fixed overrides."""
    import optuna

    attrs, trials = study.user_attrs, study.trials
    failed = sum(t.state == optuna.trial.TrialState.FAIL for t in trials)
    seeds = attrs.get("seeds")
    last = seeds - 1 if isinstance(seeds, int) else "?"
    return [
        f"# Search `{study_name}`",
        "",
        f"Objective: `{objective}` ({_direction(objective)}), each trial the mean over seeds "
        f"0..{last}; {len(trials)} trials, {complete} complete, {failed} failed. Fixed "
        f"overrides: `{' '.join(attrs.get('fixed', [])) or '-'}`.",
        "",
    ]


def _best(best: Any, params: list[str]) -> list[str]:
    lines = [f"## Best configuration: trial {best.number}", ""]
    lines += [f"- `{k}` = {best.params[k]!r}" for k in params]
    return [*lines, "", f"Search objective (mean over its seeds): {_g(best.value)}", ""]


def _fresh(sweep_dir: Path, fresh: dict[str, Any], objective: str) -> list[str]:
    """The best configuration and the baseline re-run on fresh seeds, and their paired test."""
    from hrl_trpo.report.stats import wilcoxon_p

    seeds, level = fresh["seeds"], int(CONFIDENCE * 100)
    b = np.array(_fresh_values(sweep_dir, fresh["best_jobs"]))
    r = np.array(_fresh_values(sweep_dir, fresh["baseline_jobs"]))
    d = b - r
    rows = [(f"best (trial {fresh['trial']})", b), ("baseline", r), ("best - baseline (paired)", d)]
    lines = [
        f"## Re-evaluated on {len(seeds)} fresh seeds ({seeds[0]}..{seeds[-1]}, never used by "
        "the search)",
        "",
        f"The baseline is the preset's own configuration (the fixed overrides only). {level}% "
        f"CIs: BCa bootstrap of the mean, {RESAMPLES} resamples.",
        "",
        f"| configuration | n | mean {objective} | sd | {level}% CI |",
        "|---|---|---|---|---|",
    ]
    for label, x in rows:
        s = _describe(x)
        lines.append(f"| {label} | {s['n']} | {_g(s['mean'])} | {_g(s['sd'])} | "
                     f"[{_g(s['low'])}, {_g(s['high'])}] |")  # fmt: skip
    p = wilcoxon_p(d[np.isfinite(d)])
    return [
        *lines,
        "",
        f"Paired Wilcoxon signed-rank test, best against baseline: p = {_g(p)}.",
        "",
    ]


def _trials(complete: list[Any], params: list[str], objective: str) -> list[str]:
    """The best 10 complete trials, best first."""
    lines = ["## Trials", "", "| trial | " + " | ".join(f"`{k}`" for k in params)
             + f" | {objective} |", "|---" * (len(params) + 2) + "|"]  # fmt: skip
    ranked = sorted(complete, key=lambda t: t.value, reverse=_direction(objective) == "maximize")
    for t in ranked[:10]:
        cells = " | ".join(_cell(t.params.get(k)) for k in params)
        lines.append(f"| {t.number} | {cells} | {_g(t.value)} |")
    return [*lines, "", f"(the best 10 of {len(complete)} complete trials)", ""]


def _history(sweep_dir: Path, complete: list[Any], objective: str) -> list[str]:
    """Each trial's objective and the best so far, as a plot."""
    plt = _pyplot()
    values = np.array([t.value for t in complete])
    best = np.maximum if _direction(objective) == "maximize" else np.minimum
    numbers = [t.number for t in complete]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(numbers, values, "o", alpha=0.6, label="trial")
    ax.step(numbers, best.accumulate(values), where="post", label="best so far")
    ax.set_xlabel("trial")
    ax.set_ylabel(objective)
    ax.legend()
    fig.tight_layout()
    fig.savefig(sweep_dir / HISTORY_PLOT, dpi=120)
    plt.close(fig)
    return ["## Optimisation history", "", f"![history]({HISTORY_PLOT})", ""]


def _importance(sweep_dir: Path, study: Any, complete: int) -> list[str]:
    """fANOVA's parameter importances, as a table and a plot, with a caveat for few trials."""
    importances = _importances(study, complete)
    if not importances:
        return ["Parameter importances need at least 2 complete trials.", ""]
    lines = ["## Parameter importances (fANOVA)", ""]
    if complete < IMPORTANCE_TRIALS:
        lines += [
            f"Fitted to {complete} complete trials only: importances need at least "
            f"{IMPORTANCE_TRIALS} to mean much.",
            "",
        ]
    lines += ["| parameter | importance |", "|---|---|"]
    lines += [f"| `{k}` | {v:.3f} |" for k, v in importances.items()]
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 0.6 + 0.5 * len(importances)))
    ax.barh(list(importances)[::-1], list(importances.values())[::-1])
    ax.set_xlabel("importance")
    fig.tight_layout()
    fig.savefig(sweep_dir / IMPORTANCE_PLOT, dpi=120)
    plt.close(fig)
    return [*lines, "", f"![importances]({IMPORTANCE_PLOT})", ""]


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _cell(value: Any) -> str:
    return _g(value) if isinstance(value, float) else str(value)


def _importances(study: Any, complete: int) -> dict[str, float]:
    import optuna

    if complete < 2:
        return {}
    evaluator = optuna.importance.FanovaImportanceEvaluator(seed=0)
    try:
        return dict(optuna.importance.get_param_importances(study, evaluator=evaluator))
    except (RuntimeError, ValueError):  # e.g. every trial with the same value
        return {}


def storage_error(error: BaseException) -> str:
    """The first line of a study storage's error, without SQLAlchemy's ``(sqlite3.X)`` prefix."""
    text = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
    return text.split(") ", 1)[1] if text.startswith("(") and ") " in text else text


def main(argv: list[str] | None = None) -> None:
    from hrl_trpo.sweeps.objective import STUDY_FILE

    parser = OneLineParser(
        prog="hrl_trpo.report.search",
        description="Write a search's report (search.md and its plots) again, from the study "
        "and the runs in its sweep directory: the best configuration and the preset's baseline "
        "re-evaluated on fresh seeds, the optimisation history and the parameter importances.",
    )
    parser.add_argument("directory", type=Path, help="the search's sweep directory")
    parser.add_argument(
        "--study-name",
        default="search",
        help="the study's name in its SQLite file (default: %(default)s)",
    )
    args = parser.parse_args(argv)
    db = args.directory / STUDY_FILE
    if not db.is_file():
        fail(PROG, f"{str(args.directory)!r} holds no search ({STUDY_FILE})")
    import sqlalchemy.exc

    try:
        path = write_search_report(args.directory, f"sqlite:///{db.resolve()}", args.study_name)
    except KeyError:
        fail(PROG, f"{str(db)!r} has no study named {args.study_name!r}")
    except sqlalchemy.exc.SQLAlchemyError as e:
        fail(PROG, f"{str(db)!r} cannot be read: {storage_error(e)}")
    print(path)


if __name__ == "__main__":
    main()
