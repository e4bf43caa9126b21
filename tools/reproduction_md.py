"""Write ``docs/reproduction.md`` from what the repository holds: the presets
(``conf/experiment/*.yaml``, composed as the command line composes them), ``./reproduce.sh
--help``, and the claims the report wrote (its ``claims.json``) for the full-scale figures and
for any further sweeps (the readings). No number in the page is typed by hand.

    python tools/reproduction_md.py [--claims docs/claims_full.json] \
        [--extra "LABEL=reports/readings/fig3_2_centred/claims.json" ...] [--out PATH]
"""

from __future__ import annotations

import argparse
import json
import math
import re
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from hrl_trpo.report.catalog import FIGURES, figure_spec  # noqa: E402

OUT = ROOT / "docs" / "reproduction.md"
CLAIMS = ROOT / "docs" / "claims_full.json"
MARK = {"supported": "**supported**", "not supported": "**not supported**"}

INTRO = """\
One preset per figure in `conf/experiment/`, and one script that runs them and reports them.
Seeds are paired: run i of every method uses seed i, so the report's comparisons are paired
tests. Which values are the thesis's and which are readings of ours: [readings.md](readings.md);
how a claim is decided: [statistics.md](statistics.md)."""

SCRIPT = """\
Each figure runs as one Hydra sweep through the seed-group launcher and is then reported
(`report.md`, and `claims.md` and `claims.json` for a figure with a claim); the script prints
each command, one line per finished job, and after each figure its time and an estimate of
what remains. With `RESUME=1` a killed reproduction goes on, its finished jobs kept byte for
byte (`tests/test_reproduce.py`). The claims of all full-scale figures in one report:

```bash
hrl-trpo-report runs/reproduce/full/fig3_1 runs/reproduce/full/fig3_2 runs/reproduce/full/fig3_3 \\
    runs/reproduce/full/fig3_4 runs/reproduce/full/fig4_2 name=full_claims
```

Its `claims.md` is kept as [claims_full.md](claims_full.md) and its `claims.json` as
`docs/claims_full.json`, from which the tables below are generated; the same claims at two
dispatch levels: [claims_levels.md](claims_levels.md)."""

EXTRAS = """\
Each reading of ours ([readings.md](readings.md)) against its alternative is a paired sweep of
the figure's preset with the alternative's override (`python -m hrl_trpo -m experiment=FIG
[the alternative] hydra.sweep.dir=runs/readings/NAME`), reported together with the preset's
sweep (`hrl-trpo-report runs/readings/NAME runs/reproduce/full/FIG figure=FIG`). Its
`claims.json`, given to `tools/reproduction_md.py` as `--extra LABEL=PATH`, is a table here."""

OTHER = """\
The grid sweep over WGPPI's β ([sweeps.md](sweeps.md#grid-sweeps)) and the search over WGPPI's
settings ([search_tune_wgppi/search.md](search_tune_wgppi/search.md), the search's own report)
are reported by the report and the search report; a report's `claims.json` given as
`--extra` is a table in the section above."""


def _commit_date(commit: str) -> str | None:
    """The date of ``commit`` in this checkout's history, if it is there."""
    try:
        out = subprocess.run(
            ["git", "show", "-s", "--format=%cs", commit], cwd=ROOT, capture_output=True, text=True
        )
    except OSError:
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


def provenance(data: dict[str, Any], source: str) -> str:
    """Where a claims file's runs come from: its commits (and their dates), and the machine
    and date where the report recorded them."""
    commits = [f"{c} ({d})" if (d := _commit_date(c)) else c for c in data.get("commits", [])]
    where = data.get("machine") or "a machine the file does not name"
    when = f" on {data['date']}" if data.get("date") else ""
    return f"From `{source}`: runs at commit {', '.join(commits) or 'unknown'}, on {where}{when}."


def _num(x: float | None) -> str:
    return f"{x:.3g}" if x is not None and math.isfinite(x) else "–"


def test_row(test: dict[str, Any]) -> str:
    """One primary test as a table row."""
    confidence = test.get("confidence")
    level = f" ({100 * confidence:.3g}% CI)" if confidence else ""
    cells = [
        f"{test['variant']} vs {test['reference']}",
        test["env"],
        str(test["seeds"]),
        str(test["iterations"]),
        test["criterion"],
        test["metric"],
        _num(test["margin"]),
        f"{_num(test['effect'])} [{_num(test['ci_low'])}, {_num(test['ci_high'])}]{level}",
        _num(test["p_holm"]),
        MARK.get(test["verdict"], test["verdict"]),
        MARK.get(test["claim_verdict"], test["claim_verdict"]),
    ]
    return "| " + " | ".join(cells) + " |"


TABLE_HEAD = (
    "| pair | env | seeds | iterations | criterion | metric | margin | effect (variant - "
    "reference) [CI] | Holm p | verdict | claim verdict |\n|" + "---|" * 11
)


def claims_table(tests: Sequence[dict[str, Any]]) -> str:
    """The tests of one claim as a table, after the claim's text."""
    lines = []
    for claim in dict.fromkeys(t["claim"] for t in tests):
        rows = [t for t in tests if t["claim"] == claim]
        lines += [f"*{claim}*", "", TABLE_HEAD, *map(test_row, rows), ""]
    return "\n".join(lines).rstrip()


def figures(data: dict[str, Any], docs: Path) -> str:
    """One section per figure of a claims file: its title, its regenerated figure if the
    docs hold one, and its claims' tests."""
    by_figure: dict[str, list[dict[str, Any]]] = {}
    for test in data["tests"]:
        by_figure.setdefault(test["figure"], []).append(test)
    for key in FIGURES:  # a regenerated figure with no claim (Fig. 2.3, the puddle world)
        if (docs / f"{key}_full.png").is_file():
            by_figure.setdefault(key, [])
    parts = []
    for key, tests in by_figure.items():
        spec = figure_spec(key)
        part = [f"### {spec.title}", ""]
        if (docs / f"{key}_full.png").is_file():
            part += [f"![{spec.title}, regenerated]({key}_full.png)", ""]
        table = claims_table(tests) if tests else "No primary test of a claim in this file."
        parts.append("\n".join(part) + "\n" + table)
    return "\n\n".join(parts)


def reading_figures(docs: Path) -> str:
    """The regenerated figures of readings' sweeps (``<figure>_<reading>_full.png``)."""
    names = sorted(
        p.name for p in docs.glob("*_full.png") if p.name.removesuffix("_full.png") not in FIGURES
    )
    return "\n\n".join(f"![{n.removesuffix('_full.png')}]({n})" for n in names)


def presets(conf: Path) -> str:
    """The table of every preset: its first comment line, what it sweeps, its iterations."""
    from hrl_trpo.api import compose_config

    lines = ["| preset | what | sweeps | iterations |", "|---|---|---|---|"]
    for path in sorted((conf / "experiment").glob("*.yaml")):
        cfg = compose_config([f"experiment={path.stem}"])
        params = cfg.hydra.sweeper.get("params") or {}
        swept = " ".join(f"`{k}={v}`" for k, v in params.items()) or "–"
        spec = figure_spec(path.stem)
        what = spec.title if spec.claim or spec.thesis_seeds else _comment(path)
        lines.append(f"| `{path.stem}` | {what} | {swept} | {cfg.iterations} |")
    return "\n".join(lines)


def _comment(path: Path) -> str:
    """A preset's opening comment, up to its first full stop, on one line."""
    text = []
    for line in path.read_text().splitlines():
        if line.startswith("# @package"):
            continue
        if not line.startswith("#"):
            break
        text.append(line.lstrip("#").strip())
    joined = " ".join(text)
    match = re.match(r"(.+?)(?<!Fig)(?<!Alg)[.:;](\s|$)", joined)
    return (match.group(1) if match else joined).replace("|", "\\|")


def usage() -> str:
    out = subprocess.run([str(ROOT / "reproduce.sh"), "--help"], capture_output=True, text=True)
    return out.stdout.rstrip()


def render(
    claims: dict[str, Any],
    source: str,
    extras: Sequence[tuple[str, dict[str, Any], str]],
    preset_table: str,
    help_text: str,
    docs: Path,
) -> str:
    """The whole page."""
    extra = [
        f"### {label}\n\n{provenance(data, src)}\n\n{claims_table(data['tests'])}"
        for label, data, src in extras
    ]
    sections = [
        "# Reproducing the thesis",
        f"Generated by `tools/reproduction_md.py` from `conf/experiment/`, `./reproduce.sh "
        f"--help` and `{source}`; edit the generator, not this page.",
        INTRO,
        preset_table,
        "## `./reproduce.sh`",
        f"```text\n{help_text}\n```",
        SCRIPT,
        "## Results",
        provenance(claims, source),
        figures(claims, docs),
        "## Readings that may move the claims",
        EXTRAS,
        reading_figures(docs),
        *(extra or ["No reading's claims file is given: none is tabled."]),
        "## Other experiments",
        OTHER,
    ]
    return "\n\n".join(sections) + "\n"


def _shown(path: Path) -> str:
    path = path.resolve()
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--claims", type=Path, default=CLAIMS)
    parser.add_argument("--extra", action="append", default=[], metavar="LABEL=PATH")
    parser.add_argument("--out", type=Path, default=OUT)
    ns = parser.parse_args(argv)
    extras = []
    for item in ns.extra:
        label, sep, path = item.partition("=")
        if not sep or not Path(path).is_file():
            parser.error(f"--extra {item!r}: give LABEL=PATH of a claims.json")
        extras.append((label, json.loads(Path(path).read_text()), _shown(Path(path))))
    if not ns.claims.is_file():
        parser.error(f"--claims {str(ns.claims)!r} does not exist")
    claims = json.loads(ns.claims.read_text())
    text = render(claims, _shown(ns.claims), extras, presets(ROOT / "conf"), usage(), ROOT / "docs")
    ns.out.write_text(text)
    print(f"wrote {ns.out}")


if __name__ == "__main__":
    main()
