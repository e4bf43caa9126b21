"""Per-module mutation score from mutmut 3's results (``make mutate`` prints this table).

mutmut 3 keeps one verdict per mutant, as an exit code, in ``mutants/<path>.py.meta``
(JSON, key ``exit_code_by_key``). This script reads those files, maps each exit code to
mutmut's status ("killed", "survived", "no tests", "timeout", ...) and prints, per module:
mutants, killed, survived, no tests, timeout, other, equivalent, score.

    score = (killed + timeout + caught by type check)
            / (mutants - equivalent - skipped - not checked)

as mutmut's own badge counts it (killed and timeout are detected), except that mutants
listed as equivalent in ``docs/mutation_equivalent.txt`` (one ``mutant_name  # reason`` a
line) and mutants not yet checked are left out of the denominator.

Usage::

    python tools/mutation_score.py [MODULE ...]       # e.g. hrl_trpo/wgppi.py
    python tools/mutation_score.py --survivors        # also list the undetected mutants
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

try:  # the tool's own table, so a newer mutmut's codes are read as it means them
    from mutmut.stats import status_by_exit_code as _MUTMUT_STATUS
except ImportError:  # pragma: no cover - mutmut not installed: mutmut 3.8.1's table
    _MUTMUT_STATUS = {}

# mutmut 3.8.1 (mutmut/stats.py); unknown codes are "suspicious" there too.
_FALLBACK_STATUS: dict[int | None, str] = {
    1: "killed",
    3: "killed",
    0: "survived",
    5: "no tests",
    2: "check was interrupted by user",
    None: "not checked",
    33: "no tests",
    34: "skipped",
    35: "suspicious",
    36: "timeout",
    37: "caught by type check",
    -24: "timeout",
    24: "timeout",
    152: "timeout",
    255: "timeout",
    -11: "segfault",
    -9: "segfault",
}

DETECTED = frozenset({"killed", "timeout", "caught by type check"})
UNDETECTED = frozenset({"survived", "no tests"})
NOT_COUNTED = frozenset({"skipped", "not checked"})


def status_of(exit_code: int | None) -> str:
    """mutmut's name for a mutant's exit code."""
    if exit_code in _MUTMUT_STATUS:
        return str(_MUTMUT_STATUS[exit_code])
    return _FALLBACK_STATUS.get(exit_code, "suspicious")


@dataclass
class ModuleScore:
    """Verdict counts of one module's mutants."""

    module: str
    statuses: Counter[str] = field(default_factory=Counter)
    equivalent: int = 0

    @property
    def total(self) -> int:
        return sum(self.statuses.values()) + self.equivalent

    @property
    def detected(self) -> int:
        return sum(self.statuses[s] for s in DETECTED)

    @property
    def scored(self) -> int:
        """Mutants the score is over: non-equivalent ones with a verdict."""
        return sum(n for s, n in self.statuses.items() if s not in NOT_COUNTED)

    @property
    def other(self) -> int:
        """All but killed, survived, no tests and timeout: suspicious, segfault, type check,
        interrupted, skipped and not checked."""
        named = {"killed", "survived", "no tests", "timeout"}
        return sum(n for s, n in self.statuses.items() if s not in named)

    @property
    def score(self) -> float | None:
        return 100.0 * self.detected / self.scored if self.scored else None

    def add(self, other: ModuleScore) -> None:
        self.statuses.update(other.statuses)
        self.equivalent += other.equivalent


def read_equivalent(path: Path) -> set[str]:
    """Mutant names from ``path``: one per line, ``#`` starts a comment; missing file: none."""
    if not path.exists():
        return set()
    names = set()
    for line in path.read_text(encoding="utf-8").splitlines():
        name = line.split("#", 1)[0].strip()
        if name:
            names.add(name)
    return names


def read_results(mutants_dir: Path) -> dict[str, dict[str, int | None]]:
    """``module path -> {mutant name: exit code}`` from every ``*.py.meta`` under mutants/."""
    results = {}
    for meta in sorted(mutants_dir.rglob("*.py.meta")):
        module = meta.relative_to(mutants_dir).as_posix().removesuffix(".meta")
        data = json.loads(meta.read_text(encoding="utf-8"))
        results[module] = dict(data.get("exit_code_by_key", {}))
    return results


def select(
    results: Mapping[str, Mapping[str, int | None]], modules: Sequence[str]
) -> dict[str, Mapping[str, int | None]]:
    """Only the named modules (paths like ``hrl_trpo/wgppi.py``); all when none are named."""
    if not modules:
        return dict(results)
    wanted = {Path(m).as_posix().removeprefix("./") for m in modules}
    missing = wanted - set(results)
    if missing:
        raise SystemExit(f"no mutmut results for {sorted(missing)}: run `make mutate` first")
    return {m: r for m, r in results.items() if m in wanted}


def score_modules(
    results: Mapping[str, Mapping[str, int | None]], equivalent: set[str]
) -> list[ModuleScore]:
    """One :class:`ModuleScore` per module, equivalent mutants counted apart."""
    scores = []
    for module, codes in results.items():
        score = ModuleScore(module)
        for name, code in codes.items():
            if name in equivalent:
                score.equivalent += 1
            else:
                score.statuses[status_of(code)] += 1
        scores.append(score)
    return scores


def format_table(scores: Iterable[ModuleScore]) -> str:
    """A plain-text table, one row per module and a total row."""
    header = ("module", "mutants", "killed", "survived", "no tests", "timeout", "other")
    header += ("equiv", "score%")
    total = ModuleScore("TOTAL")
    rows = []
    for s in scores:
        total.add(s)
        rows.append(_row(s))
    rows.append(_row(total))
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]

    def line(cells: Sequence[str]) -> str:
        first = cells[0].ljust(widths[0])
        return "  ".join([first, *(c.rjust(w) for c, w in zip(cells[1:], widths[1:], strict=True))])

    rule = "-" * len(line(header))
    return "\n".join([line(header), rule, *map(line, rows[:-1]), rule, line(rows[-1])])


def _row(s: ModuleScore) -> tuple[str, ...]:
    score = "n/a" if s.score is None else f"{s.score:.1f}"
    counts = (s.total, s.statuses["killed"], s.statuses["survived"], s.statuses["no tests"])
    counts += (s.statuses["timeout"], s.other, s.equivalent)
    return (s.module, *map(str, counts), score)


def warnings(
    results: Mapping[str, Mapping[str, int | None]], equivalent: set[str], scores: list[ModuleScore]
) -> list[str]:
    """Things the table hides: unchecked mutants, stale or killed 'equivalent' entries."""
    out = []
    unchecked = sum(s.statuses["not checked"] for s in scores)
    if unchecked:
        out.append(f"{unchecked} mutants not checked yet (left out of the score)")
    odd = Counter(
        status
        for s in scores
        for status in s.statuses.elements()
        if status not in DETECTED | UNDETECTED | NOT_COUNTED
    )
    for status, n in sorted(odd.items()):
        out.append(f"{n} mutants {status}")
    every = {name: code for codes in results.values() for name, code in codes.items()}
    for name in sorted(equivalent):
        if name not in every:
            out.append(f"equivalent list names an unknown mutant: {name}")
        elif status_of(every[name]) in DETECTED:
            out.append(f"listed as equivalent but killed, so not equivalent: {name}")
    return out


def survivors(
    results: Mapping[str, Mapping[str, int | None]], equivalent: set[str]
) -> dict[str, list[tuple[str, str]]]:
    """``module -> [(mutant name, status)]`` of undetected, non-equivalent mutants."""
    out: dict[str, list[tuple[str, str]]] = {}
    for module, codes in results.items():
        names = [
            (name, status_of(code))
            for name, code in sorted(codes.items())
            if name not in equivalent and status_of(code) in UNDETECTED
        ]
        if names:
            out[module] = names
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("modules", nargs="*", help="module paths to report (default: all)")
    parser.add_argument("--mutants-dir", type=Path, default=Path("mutants"))
    parser.add_argument("--equivalent", type=Path, default=Path("docs/mutation_equivalent.txt"))
    parser.add_argument(
        "--survivors", action="store_true", help="list undetected mutants by module"
    )
    args = parser.parse_args(argv)

    results = select(read_results(args.mutants_dir), args.modules)
    if not results:
        print(f"no mutmut results under {args.mutants_dir}/: run `make mutate` first")
        return 1
    equivalent = read_equivalent(args.equivalent)
    scores = score_modules(results, equivalent)
    print(format_table(scores))
    for message in warnings(results, equivalent, scores):
        print(f"note: {message}")
    if args.survivors:
        for module, names in survivors(results, equivalent).items():
            print(f"\n{module} ({len(names)} undetected)")
            for name, status in names:
                print(f"  {name}  [{status}]")
    return 0


if __name__ == "__main__":
    sys.exit(main())
