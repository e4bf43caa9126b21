"""The reproduction's time against a reference commit's: ``./reproduce.sh full FIG`` of each
figure but Fig. 2.3, the reference's and this tree's in turn, figure by figure, in one sitting;
then every job's records compared between the two, timings aside.

Each side runs from its own tree (the reference checked out by ``git worktree``) with this
environment's packages and nothing else on its path, so neither side imports the other's code.
This tree runs with ``SEQUENTIAL=0``: the thesis's seed counts, as the reference runs them.
The table gives each figure's wall and CPU seconds (the children's user + system) on both
sides and their ratio; the last line says whether every record matched. It runs the
reproduction twice, so it is not part of ``make bench`` (record it with
``tools/bench_record.py``).

Usage: python benchmarks/reproduction_ab.py --reference COMMIT [--figures FIG ...] [--keep DIR]
"""

from __future__ import annotations

import argparse
import os
import resource
import site
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from hrl_trpo.logs import METRICS_FILE  # noqa: E402
from hrl_trpo.logs.mcaplog import read_run  # noqa: E402
from hrl_trpo.shared import RESUME, TIMING  # noqa: E402

FIGURES = ("fig3_1", "fig3_2", "fig3_3", "fig3_4", "fig4_2", "puddle")


def bare_python(tmp: Path) -> Path:
    """A venv whose only path beyond the standard library is this environment's site-packages,
    read as a plain directory: the project's editable install (a ``.pth`` there) is not run, so
    a side's code comes from its ``PYTHONPATH`` alone."""
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    packages = next(Path(p) for p in site.getsitepackages() if Path(p).is_dir())
    (lib,) = (venv / "lib").glob("python*/site-packages")
    (lib / "packages.pth").write_text(f"{packages}\n")
    return venv / "bin" / "python"


def run_figure(tree: Path, python: Path, fig: str, out: Path) -> tuple[float, float]:
    """Wall and CPU seconds of ``./reproduce.sh full FIG`` in ``tree``, its runs and reports
    under ``out``."""
    env = {
        **os.environ,
        "PYTHON": str(python),
        "PYTHONPATH": str(tree),
        "RUNS": str(out / "runs"),
        "REPORTS": str(out / "reports"),
        "SEQUENTIAL": "0",
    }
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run(["./reproduce.sh", "full", fig], cwd=tree, env=env, check=True,
                   stdout=subprocess.DEVNULL)  # fmt: skip
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def records(run: Path) -> dict[str, pd.DataFrame]:
    """Every topic of a run's log but ``/resume``, without its timing columns."""
    data = read_run(run / METRICS_FILE)
    return {
        topic: df.drop(columns=[c for c in TIMING if c in df])
        for topic, df in data.tables.items()
        if topic != RESUME
    }


def differing(ref: Path, ours: Path) -> list[str]:
    """The jobs of one figure's sweep whose records differ between the two sides (or that one
    side lacks), by directory name."""
    names = {p.parent.name for side in (ref, ours) for p in side.glob(f"*/{METRICS_FILE}")}
    bad = []
    for name in sorted(names):
        a, b = ref / name, ours / name
        if not (a / METRICS_FILE).exists() or not (b / METRICS_FILE).exists():
            bad.append(name)
            continue
        ra, rb = records(a), records(b)
        same = ra.keys() == rb.keys() and all(ra[t].equals(rb[t]) for t in ra)
        bad += [] if same else [name]
    return bad


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reference", required=True, help="the commit to measure against")
    parser.add_argument("--figures", nargs="+", default=list(FIGURES))
    parser.add_argument("--keep", type=Path, help="keep both sides' runs here")
    args = parser.parse_args()
    unknown = [fig for fig in args.figures if fig not in FIGURES]
    if unknown:
        parser.error(f"--figures {' '.join(unknown)}: not one of {' '.join(FIGURES)}")
    parse = ["git", "rev-parse", "--verify", f"{args.reference}^{{commit}}"]
    found = subprocess.run(parse, cwd=ROOT, capture_output=True, text=True)
    if found.returncode:
        parser.error(f"--reference {args.reference!r}: no such commit in this checkout")
    reference = found.stdout.strip()
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(args.keep or tmp_name)
        python, ref = bare_python(Path(tmp_name)), Path(tmp_name) / "reference"
        subprocess.run(["git", "worktree", "add", "--detach", str(ref), reference],
                       cwd=ROOT, check=True, capture_output=True)  # fmt: skip
        try:
            rows, bad = [], []
            for fig in args.figures:
                r = run_figure(ref, python, fig, tmp / "reference")
                o = run_figure(ROOT, python, fig, tmp / "ours")
                rows.append((fig, *r, *o))
                print(f"{fig}: reference {r[0]:.0f} s, ours {o[0]:.0f} s", file=sys.stderr)
                sweeps = (tmp / side / "runs" / "full" / fig for side in ("reference", "ours"))
                bad += differing(*sweeps)
        finally:
            remove = ["git", "worktree", "remove", "--force", str(ref)]
            subprocess.run(remove, cwd=ROOT, check=False)
    print(f"reference {reference}: ./reproduce.sh full FIG on each side in turn")
    print(f"{'figure':<8}  {'ref wall':>9}  {'ref CPU':>8}  {'our wall':>9}  {'our CPU':>8}  "
          f"{'wall':>6}  {'CPU':>6}")  # fmt: skip
    total = [sum(r[k] for r in rows) for k in range(1, 5)]
    for name, rw, rc, ow, oc in [*rows, ("all", *total)]:
        print(f"{name:<8}  {rw:>8.0f}s  {rc:>7.0f}s  {ow:>8.0f}s  {oc:>7.0f}s  "
              f"{ow / rw:>5.2f}x  {oc / rc:>5.2f}x")  # fmt: skip
    if sorted(args.figures) == sorted(FIGURES):
        met = "met" if total[2] <= 0.5 * total[0] else "not met"
        print(f"target: ours <= 0.5x the reference's wall time: {total[2] / total[0]:.2f}x, {met}")
    else:  # the target is the whole reproduction's
        print(f"target: not judged on {len(args.figures)} of the {len(FIGURES)} figures")
    print("records: identical in every job" if not bad else f"records differ: {', '.join(bad)}")


if __name__ == "__main__":
    main()
