"""Run benchmark scripts and record each one's output with where and when it ran, as the JSON
``tools/benchmarks_md.py`` turns into ``docs/benchmarks.md``.

    python tools/bench_record.py benchmarks/bench_log.py [ARGS...]   # one script
    python tools/bench_record.py --all                               # what `make bench` runs
    python tools/bench_record.py --name anchor_ppo_acrobot benchmarks/anchor_ppo.py --env ...

Each script writes ``benchmarks/results/<script>.json`` (``<name>.json`` with ``--name``: one
script's records of different arguments side by side): the command, its printed output, the
machine (CPU, cores, memory, the load average as it started), the commit (and whether the code
had local changes), the date and the numerics packages' versions.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import re
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results"
PACKAGES = ("numpy", "torch", "numba", "gymnasium", "mujoco", "hydra-core")
CODE = ("hrl_trpo", "benchmarks", "conf", "hydra_plugins")  # what a measurement depends on


def make_bench_scripts(makefile: Path = ROOT / "Makefile") -> list[str]:
    """The scripts ``make bench`` runs, in its order (read from the Makefile, not repeated)."""
    text = makefile.read_text()
    body = text.split("\nbench:", 1)[1].split("\n\n", 1)[0]
    return re.findall(r"\$\(PY\) (benchmarks/\S+\.py)", body)


def machine() -> dict[str, Any]:
    """The CPU, cores, memory and load average of this machine."""
    cpu = platform.processor() or platform.machine()
    memory = None
    for line in _read("/proc/cpuinfo").splitlines():
        if line.startswith("model name"):
            cpu = line.split(":", 1)[1].strip()
            break
    for line in _read("/proc/meminfo").splitlines():
        if line.startswith("MemTotal:"):
            memory = round(int(line.split()[1]) / 2**20, 1)
    return {
        "cpu": cpu,
        "arch": platform.machine(),
        "cores": len(os.sched_getaffinity(0)),
        "memory_gib": memory,
        "load_1min": round(os.getloadavg()[0], 2),
        "python": platform.python_version(),
    }


def _read(path: str) -> str:
    try:
        return Path(path).read_text()
    except OSError:
        return ""


def commit() -> tuple[str | None, bool]:
    """The checkout's commit and whether the code it measures has local changes."""

    def git(*args: str) -> str | None:
        try:
            out = subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True)
        except OSError:
            return None
        return out.stdout.strip() if out.returncode == 0 else None

    head = git("rev-parse", "HEAD")
    return head, bool(git("status", "--porcelain", "--", *CODE))


def versions() -> dict[str, str]:
    found = {}
    for name in PACKAGES:
        try:
            found[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return found


def record(script: str, args: list[str], out_dir: Path = RESULTS, name: str | None = None) -> Path:
    """Run ``python SCRIPT ARGS`` from the repository's root (its output echoed) and write its
    record as ``NAME.json`` (the script's name by default); a script that fails writes nothing
    and exits with its status."""
    started, load = time.perf_counter(), machine()
    head, dirty = commit()
    date = datetime.datetime.now(datetime.UTC).replace(microsecond=0).isoformat()
    proc = subprocess.Popen(
        [sys.executable, script, *args], cwd=ROOT, stdout=subprocess.PIPE, text=True
    )
    assert proc.stdout is not None
    lines = []
    for line in proc.stdout:
        print(line, end="", flush=True)
        lines.append(line)
    if proc.wait() != 0:
        raise SystemExit(f"bench_record: {script} failed (exit status {proc.returncode})")
    entry = {
        "script": script,
        "args": args,
        "command": " ".join(["python", script, *args]),
        "output": "".join(lines).rstrip("\n"),
        "seconds": round(time.perf_counter() - started, 1),
        "date": date,
        "commit": head,
        "local_changes": dirty,
        "machine": load,
        "versions": versions(),
    }
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{name or Path(script).stem}.json"
    path.write_text(json.dumps(entry, indent=1) + "\n")
    return path


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("script", nargs="?", help="a script of benchmarks/")
    parser.add_argument("args", nargs=argparse.REMAINDER, help="the script's arguments")
    parser.add_argument("--all", action="store_true", help="every script `make bench` runs")
    parser.add_argument("--out", type=Path, default=RESULTS, help="where the records go")
    parser.add_argument("--name", help="the record's file name (default: the script's)")
    ns = parser.parse_args(argv)
    if ns.all == (ns.script is not None):
        parser.error("give one script, or --all")
    if ns.name is not None and (ns.all or not ns.name or Path(ns.name).name != ns.name):
        parser.error(f"--name {ns.name!r}: one record's file name, with one script")
    scripts = make_bench_scripts() if ns.all else [ns.script]
    for script in scripts:
        if not (ROOT / script).is_file():
            parser.error(f"no script {script!r} (give its path from the repository's root)")
        print(f"recorded {record(script, ns.args, ns.out, ns.name)}")


if __name__ == "__main__":
    main()
