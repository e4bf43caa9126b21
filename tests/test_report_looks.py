"""``hrl_trpo.report.looks``: the block of seeds the sequential rule adds next, read from a
report's claims.json, as reproduce.sh reads it."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from hrl_trpo.report.looks import next_block


def record(verdict_next: int | None, look: int | None = 0, looks: tuple[int, ...] = (25, 50, 100),
           seeds: int = 25) -> dict[str, object]:  # fmt: skip
    return {"seeds": seeds, "look": look, "looks": list(looks), "next_seeds": verdict_next}


def test_the_next_block_runs_from_the_look_reached_to_the_furthest_look_needed() -> None:
    assert next_block([record(50), record(None)]) == (25, 50)
    assert next_block([record(100, look=1, seeds=50), record(None, look=1, seeds=50)]) == (50, 100)
    # a figure whose pairs reached the look with a failed run or two still adds from the look
    assert next_block([record(50, seeds=24), record(50)]) == (25, 50)
    assert next_block([record(None), record(None, look=2, seeds=100)]) is None  # decided, cap
    assert next_block([record(50, look=None, seeds=6)]) is None  # fixed-sample: no look
    assert next_block([]) is None


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "hrl_trpo.report.looks", *args],
                          capture_output=True, text=True, timeout=60)  # fmt: skip


def test_the_command_prints_the_block_or_nothing(tmp_path: Path) -> None:
    claims = tmp_path / "claims.json"
    claims.write_text(json.dumps({"commits": [], "tests": [record(50), record(100)]}))
    proc = run(str(claims))
    assert (proc.returncode, proc.stdout, proc.stderr) == (0, "25 100\n", "")
    claims.write_text(json.dumps({"commits": [], "tests": [record(None)]}))
    assert (run(str(claims)).stdout, run(str(claims)).returncode) == ("", 0)


@pytest.mark.parametrize(
    ("content", "args", "message"),
    [(None, ("missing.json",), "'missing.json' is not a report's claims.json (FileNotFoundError"),
     ("{", ("c.json",), "'c.json' is not a report's claims.json (JSONDecodeError"),
     ('{"x": 1}', ("c.json",), "'c.json' is not a report's claims.json (KeyError"),
     (None, (), "give one claims.json, or --arms FIGURE, not 0 arguments")],
)  # fmt: skip
def test_a_bad_claims_file_is_one_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, content: str | None, args: tuple, message: str
) -> None:
    monkeypatch.chdir(tmp_path)
    if content is not None:
        Path("c.json").write_text(content)
    proc = run(*args)
    assert proc.returncode == 2 and proc.stdout == ""
    (line,) = proc.stderr.splitlines()
    assert line.startswith(f"hrl_trpo.report.looks: error: {message}")


def test_the_arms_are_the_split_claims_variants() -> None:
    """Fig. 2.3's split claim needs the preset swept again at gamma 0.9999; Fig. 3.1 has none."""
    assert (run("--arms", "fig2_3").stdout, run("--arms", "fig3_1").stdout) == (
        "algo.gamma=0.9999\n",
        "",
    )
