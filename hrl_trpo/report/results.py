"""What the report computes for each figure, as plain data: what :mod:`build` produces and
:mod:`markdown` renders (so neither imports the other)."""

from __future__ import annotations

import datetime
import os
import platform
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import pandas as pd

from hrl_trpo.report import stats
from hrl_trpo.report.catalog import FigureSpec

if TYPE_CHECKING:
    from matplotlib.figure import Figure


@dataclass
class Panel:
    """One environment of one figure: per-run metrics, their summary, paired comparisons."""

    env: str
    threshold: float
    length: int
    per_run: pd.DataFrame
    summary: pd.DataFrame
    comparisons: list[stats.Comparison]


@dataclass(frozen=True)
class ClaimTest:
    """One primary test of a claim: a criterion in an env, decided on its primary metric."""

    env: str
    criterion: str
    decision: stats.Decision


@dataclass(frozen=True)
class Look:
    """The level a claim was decided at: ``alpha`` of look ``index`` (0-based) of the planned
    seed counts ``looks`` (:class:`stats.SequentialPlan`), or the report's ``alpha`` with no
    plan or before its first look (``index`` None); ``next_seeds``: the seeds the claim needs
    next while it is undecided, None once it is decided or at the cap."""

    alpha: float
    index: int | None = None
    looks: tuple[int, ...] = ()
    next_seeds: int | None = None


@dataclass
class ClaimResult:
    """A thesis claim for one variant/reference pair: per env and criterion, then overall;
    its primary tests (one Holm family) and the secondary metrics' effects, per env."""

    text: str
    variant: str
    reference: str
    criteria: dict[str, dict[str, str]]  # env -> criterion -> verdict
    per_env: dict[str, str]
    overall: str
    tests: list[ClaimTest] = field(default_factory=list)
    secondary: dict[str, list[stats.Effect]] = field(default_factory=dict)  # env -> effects
    look: Look = Look(0.05)


@dataclass
class FigureResult:
    spec: FigureSpec
    envs: list[str]
    methods: list[str]
    parameters: list[tuple[str, str, str]]  # label, the runs' value(s), the thesis value
    seeds: dict[str, int]  # method -> runs
    panels: list[Panel]
    claims: list[ClaimResult]
    best_100_episode: pd.DataFrame | None
    files: dict[str, list[Path]] = field(default_factory=dict)
    figures: dict[str, Figure] = field(default_factory=dict)


def machine() -> str:
    """This machine's CPU model and architecture, as ``/proc/cpuinfo`` and the platform name
    them (the machine a report, and the runs it reads when made where they ran, came from)."""
    model = platform.processor() or "unknown CPU"
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.exists():
        names = [line for line in cpuinfo.read_text().splitlines() if line.startswith("model name")]
        if names:
            model = names[0].split(":", 1)[1].strip()
    return f"{model} ({platform.machine()}, {os.cpu_count()} cores)"


def claims_records(results: list[FigureResult], commits: list[str]) -> dict[str, object]:
    """The claims table as data (``claims.json``): one record per primary test (``effect``: the
    Hodges-Lehmann shift, ``ci_low``/``ci_high``: its signed-rank CI), with the run commits it
    was computed from and the machine and date (UTC) of the report, so tables of other
    sittings or processors can be set side by side (``tools/claims_levels.py``)."""
    tests = []
    for result in results:
        lengths = {p.env: p.length for p in result.panels}
        for claim in result.claims:
            for test in claim.tests:
                e, d = test.decision.effect, test.decision
                tests.append(
                    {"figure": result.spec.key, "claim": claim.text, "variant": claim.variant,
                     "reference": claim.reference, "env": test.env, "criterion": test.criterion,
                     "metric": e.metric, "seeds": e.n, "iterations": lengths[test.env],
                     "margin": d.margin, "effect": e.shift, "ci_low": e.ci_low,
                     "ci_high": e.ci_high, "mean_difference": e.mean,
                     "confidence": e.confidence, "p_holm": d.p_holm,
                     "alpha": claim.look.alpha, "look": claim.look.index,
                     "looks": list(claim.look.looks), "next_seeds": claim.look.next_seeds,
                     "verdict": d.verdict, "claim_verdict": claim.overall}
                )  # fmt: skip
    date = datetime.datetime.now(datetime.UTC).date().isoformat()
    return {"commits": commits, "machine": machine(), "date": date, "tests": tests}
