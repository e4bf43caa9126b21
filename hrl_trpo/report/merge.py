"""``python -m hrl_trpo.report.merge OUT.json IN.json [IN.json ...]``: the claims of reports
made apart (figures reproduced in different sittings) as one claims table, ``OUT.json`` and
``OUT.md``. Each ``IN.json`` is a report's ``claims.json`` (or an earlier merge's) with its
table beside it (the same name, ``.md``); a figure takes the claims of the last input that has
it. A claim's Holm family and its looks are its figure's own (docs/statistics.md), so the
table is the one a report over every sweep would write (``tests/test_report_merge.py``)."""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hrl_trpo.app.errors import fail
from hrl_trpo.logs.files import WriteError, write_atomic
from hrl_trpo.report.catalog import FIGURES

PROG = "hrl_trpo.report.merge"


class MergeError(ValueError):
    """An input that is not a claims table (named in the message)."""


@dataclass(frozen=True)
class Claims:
    """One claims table: its records (``claims.json``) and its markdown's header and rows."""

    data: dict[str, Any]
    header: tuple[str, str]
    rows: tuple[str, ...]

    @property
    def figures(self) -> set[str]:
        return {t["figure"] for t in self.data["tests"]} | {_figure(r) for r in self.rows}


def _figure(row: str) -> str:
    return row.strip().strip("|").split("|")[0].strip()


def _order(figure: str) -> tuple[bool, str]:
    """The report's order of figures: the catalog's by key, then any other."""
    return figure not in FIGURES, figure


def read(path: Path) -> Claims:
    """The claims table of ``path`` (a ``claims.json``) and of the markdown beside it."""
    md = path.with_suffix(".md")
    try:
        data = json.loads(path.read_text())
        lines = md.read_text().splitlines()
        tests = data["tests"]
        ok = isinstance(tests, list) and all("figure" in t for t in tests)
    except (OSError, ValueError, KeyError, TypeError) as ex:
        raise MergeError(f"{str(path)!r} and {str(md)!r}: not a claims table ({ex})") from ex
    if not ok or len(lines) < 2 or not lines[0].startswith("|"):
        raise MergeError(f"{str(path)!r} and {str(md)!r}: not a claims table")
    return Claims(data, (lines[0], lines[1]), tuple(line for line in lines[2:] if line.strip()))


def merge(tables: Sequence[Claims]) -> Claims:
    """One table of ``tables``: each figure's tests and rows from the last table that has it,
    in the report's order of figures (a figure's own order kept), with the commits, machines
    and latest date of the tables used."""
    if not tables:
        raise MergeError("no claims table to merge")
    headers = {t.header for t in tables}
    if len(headers) > 1:
        raise MergeError(f"the tables' columns differ: {sorted(h[0] for h in headers)}")
    owner = {figure: i for i, table in enumerate(tables) for figure in table.figures}
    used = sorted(set(owner.values()))
    tests = [t for i in used for t in tables[i].data["tests"] if owner[t["figure"]] == i]
    rows = [r for i in used for r in tables[i].rows if owner[_figure(r)] == i]
    machines = sorted({str(tables[i].data.get("machine", "")) for i in used} - {""})
    data = {
        "commits": sorted({str(c) for i in used for c in tables[i].data.get("commits", [])}),
        "machine": "; ".join(machines),
        "date": max(str(tables[i].data.get("date", "")) for i in used),
        "tests": sorted(tests, key=lambda t: _order(t["figure"])),
    }
    return Claims(data, tables[0].header, tuple(sorted(rows, key=lambda r: _order(_figure(r)))))


def write(claims: Claims, path: Path) -> None:
    """``path`` (the records) and the markdown beside it, each written whole or not at all."""
    md = "\n".join([*claims.header, *claims.rows])  # as the report writes it
    write_atomic(path.with_suffix(".md"), md.encode())
    write_atomic(path, (json.dumps(claims.data, indent=1, allow_nan=True) + "\n").encode())


def main(argv: Sequence[str] | None = None) -> None:
    args = sys.argv[1:] if argv is None else list(argv)
    if len(args) < 2:
        fail(PROG, f"give OUT.json and at least one IN.json, not {len(args)} arguments", status=2)
    out, inputs = Path(args[0]), [Path(a) for a in args[1:]]
    if out.suffix != ".json":
        fail(PROG, f"OUT {str(out)!r} must end in .json (its table is written beside it, .md)")
    try:
        merged = merge([read(path) for path in inputs])
        write(merged, out)
    except (MergeError, WriteError) as ex:
        fail(PROG, str(ex))
    figures = sorted({t["figure"] for t in merged.data["tests"]}, key=_order)
    print(f"{out} and {out.with_suffix('.md')}: {len(merged.data['tests'])} tests of "
          f"{', '.join(figures)}")  # fmt: skip


if __name__ == "__main__":
    main()
