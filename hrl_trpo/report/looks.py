"""What ``reproduce.sh`` runs for a figure's claims besides its preset's sweep.

``python -m hrl_trpo.report.looks CLAIMS_JSON``: the seeds the sequential rule adds next to a
reproduced figure, ``LO HI`` (seeds LO..HI-1) on one line, or nothing when every claim is
decided or at the cap (docs/statistics.md). ``reproduce.sh`` runs it after each report.

``python -m hrl_trpo.report.looks --arms FIGURE``: the override of each of the figure's split
claims' other arm (``algo.gamma=0.9999`` for Fig. 2.3), one a line: the preset runs the
reference arm, ``reproduce.sh`` sweeps the preset again with each of these."""

from __future__ import annotations

import json
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from hrl_trpo.app.errors import fail

PROG = "hrl_trpo.report.looks"


def next_block(tests: Sequence[Mapping[str, Any]]) -> tuple[int, int] | None:
    """The next block of seeds of the figure whose primary tests are ``tests`` (the records of
    its ``claims.json``): from the look its claims reached to the furthest next look an
    undecided one needs; None when no claim needs one (decided, at the cap, or before the
    plan's first look: a fixed-sample report, no look)."""
    planned = [t for t in tests if t.get("look") is not None and t.get("next_seeds")]
    if not planned:
        return None
    reached = min(t["looks"][t["look"]] for t in planned)
    return reached, max(t["next_seeds"] for t in planned)


def arms(figure: str) -> list[str]:
    """The overrides of ``figure``'s split claims' variant arms (:class:`SplitClaim`)."""
    from hrl_trpo.report.catalog import figure_spec

    return [f"{s.key}={s.variant}" for s in figure_spec(figure).split_claims]


def main(argv: Sequence[str] | None = None) -> None:
    args = sys.argv[1:] if argv is None else list(argv)
    if len(args) == 2 and args[0] == "--arms":
        for arm in arms(args[1]):
            print(arm)
        return
    if len(args) != 1:
        fail(PROG, f"give one claims.json, or --arms FIGURE, not {len(args)} arguments")
    path = Path(args[0])
    try:
        tests = json.loads(path.read_text())["tests"]
    except (OSError, ValueError, KeyError, TypeError) as ex:
        fail(PROG, f"{str(path)!r} is not a report's claims.json ({type(ex).__name__}: {ex})")
    block = next_block(tests)
    if block is not None:
        print(*block)


if __name__ == "__main__":
    main()
