"""The report of a search (``hydra/sweeper=search``): ``search.md`` in its sweep directory, with
the best configuration, its objective and the baseline's re-evaluated on fresh seeds (mean, sd,
95% bootstrap CI, and the paired difference with its CI and Wilcoxon p), the optimisation
history and the parameter importances (Optuna's fANOVA), and their plots.

``python -m hrl_trpo.report.search DIR`` writes it again from the study and the runs in DIR.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from hrl_trpo.app.errors import fail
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


def write_search_report(sweep_dir: Path, storage: str, study_name: str) -> Path:
    """Write ``search.md`` and its plots into ``sweep_dir``; returns the report's path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import optuna

    from hrl_trpo.report.stats import wilcoxon_p

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.load_study(study_name=study_name, storage=storage)
    attrs = study.user_attrs
    objective = attrs.get("objective", "?")
    direction = OBJECTIVES.get(objective, "maximize")
    trials = study.trials
    complete = [t for t in trials if t.value is not None]
    failed = [t for t in trials if t.state == optuna.trial.TrialState.FAIL]
    lines = [
        f"# Search `{study_name}`",
        "",
        f"Objective: `{objective}` ({direction}), each trial the mean over seeds "
        f"0..{attrs.get('seeds', '?') - 1 if isinstance(attrs.get('seeds'), int) else '?'}; "
        f"{len(trials)} trials, {len(complete)} complete, {len(failed)} failed. Fixed overrides: "
        f"`{' '.join(attrs.get('fixed', [])) or '-'}`.",
        "",
    ]
    if not complete:
        lines.append("No trial completed.")
        path = sweep_dir / REPORT_FILE
        path.write_text("\n".join(lines) + "\n")
        return path
    best = study.best_trial
    params = sorted(best.params)
    lines += [f"## Best configuration: trial {best.number}", ""]
    lines += [f"- `{k}` = {best.params[k]!r}" for k in params]
    lines += ["", f"Search objective (mean over its seeds): {_g(best.value)}", ""]

    fresh = attrs.get("fresh")
    if fresh:
        seeds = fresh["seeds"]
        b = np.array(_fresh_values(sweep_dir, fresh["best_jobs"]))
        r = np.array(_fresh_values(sweep_dir, fresh["baseline_jobs"]))
        d = b - r
        rows = [
            (f"best (trial {fresh['trial']})", _describe(b)),
            ("baseline", _describe(r)),
            ("best - baseline (paired)", _describe(d)),
        ]
        lines += [
            f"## Re-evaluated on {len(seeds)} fresh seeds ({seeds[0]}..{seeds[-1]}, never "
            "used by the search)",
            "",
            f"The baseline is the preset's own configuration (the fixed overrides only). "
            f"{int(CONFIDENCE * 100)}% CIs: BCa bootstrap of the mean, {RESAMPLES} resamples.",
            "",
            f"| configuration | n | mean {objective} | sd | {int(CONFIDENCE * 100)}% CI |",
            "|---|---|---|---|---|",
        ]
        for label, s in rows:
            lines.append(f"| {label} | {s['n']} | {_g(s['mean'])} | {_g(s['sd'])} | "
                         f"[{_g(s['low'])}, {_g(s['high'])}] |")  # fmt: skip
        p = wilcoxon_p(d[np.isfinite(d)])
        lines += ["", f"Paired Wilcoxon signed-rank test, best against baseline: p = {_g(p)}.", ""]

    lines += ["## Trials", "", "| trial | " + " | ".join(f"`{k}`" for k in params)
              + f" | {objective} |", "|---" * (len(params) + 2) + "|"]  # fmt: skip
    ranked = sorted(complete, key=lambda t: t.value, reverse=direction == "maximize")
    for t in ranked[:10]:
        cells = " | ".join(_cell(t.params.get(k)) for k in params)
        lines.append(f"| {t.number} | {cells} | {_g(t.value)} |")
    lines += ["", f"(the best 10 of {len(complete)} complete trials)", ""]

    numbers = [t.number for t in complete]
    values = np.array([t.value for t in complete])
    running = (np.maximum if direction == "maximize" else np.minimum).accumulate(values)
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(numbers, values, "o", alpha=0.6, label="trial")
    ax.step(numbers, running, where="post", label="best so far")
    ax.set_xlabel("trial")
    ax.set_ylabel(objective)
    ax.legend()
    fig.tight_layout()
    fig.savefig(sweep_dir / HISTORY_PLOT, dpi=120)
    plt.close(fig)
    lines += ["## Optimisation history", "", f"![history]({HISTORY_PLOT})", ""]

    importances = _importances(study, len(complete))
    if importances:
        lines += [
            "## Parameter importances (fANOVA)",
            "",
            "| parameter | importance |",
            "|---|---|",
        ]
        lines += [f"| `{k}` | {v:.3f} |" for k, v in importances.items()]
        fig, ax = plt.subplots(figsize=(6, 0.6 + 0.5 * len(importances)))
        ax.barh(list(importances)[::-1], list(importances.values())[::-1])
        ax.set_xlabel("importance")
        fig.tight_layout()
        fig.savefig(sweep_dir / IMPORTANCE_PLOT, dpi=120)
        plt.close(fig)
        lines += ["", f"![importances]({IMPORTANCE_PLOT})", ""]
    else:
        lines += ["Parameter importances need at least 2 complete trials.", ""]
    path = sweep_dir / REPORT_FILE
    path.write_text("\n".join(lines) + "\n")
    return path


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


def main(argv: list[str] | None = None) -> None:
    from hrl_trpo.sweeps.objective import STUDY_FILE

    parser = argparse.ArgumentParser(
        prog="hrl_trpo.report.search", description=__doc__.split("\n")[0]
    )
    parser.add_argument("directory", type=Path, help="the search's sweep directory")
    parser.add_argument("--study-name", default="search")
    args = parser.parse_args(argv)
    db = args.directory / STUDY_FILE
    if not db.is_file():
        fail(PROG, f"{str(args.directory)!r} holds no search ({STUDY_FILE})")
    try:
        path = write_search_report(args.directory, f"sqlite:///{db.resolve()}", args.study_name)
    except KeyError:
        fail(PROG, f"{str(db)!r} has no study named {args.study_name!r}")
    print(path)


if __name__ == "__main__":
    main()
