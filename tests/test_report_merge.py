"""Reports made apart, merged, give the claims table of one report over every sweep; a later
report's figure replaces an earlier one's; a bad input is refused in one line, writing nothing."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_report import SPREAD, options, write_pairs

from hrl_trpo.report.build import make_report
from hrl_trpo.report.merge import MergeError, merge, read

OFFSETS = np.array([30.0, 45, -12, 60, 25, 50, 35, 40])


@pytest.fixture(scope="module")
def reports(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Fig. 3.1's and Fig. 3.2's fake sweeps reported apart and together."""
    root = tmp_path_factory.mktemp("merge")
    fig3_1 = write_pairs(root / "fig3_1", "fig3_1", ("knn", "vanilla"), OFFSETS)
    fig3_2 = write_pairs(root / "fig3_2", "fig3_2", ("wgppi", "vanilla"), SPREAD[:12])
    out = {}
    for name, dirs in (("a", [fig3_1]), ("b", [fig3_2]), ("both", [fig3_1, fig3_2])):
        make_report(options(*dirs), root / name)
        out[name] = root / name / "claims.json"
    return out


def _without_date(data: dict) -> dict:
    return {k: v for k, v in data.items() if k != "date"}


def test_reports_made_apart_merge_into_the_report_of_both(
    reports: dict[str, Path], tmp_path: Path
) -> None:
    out = tmp_path / "claims_full.json"
    done = subprocess.run([sys.executable, "-m", "hrl_trpo.report.merge", str(out),
                           str(reports["b"]), str(reports["a"])],
                          capture_output=True, text=True, check=True)  # fmt: skip
    assert "tests of fig3_1, fig3_2" in done.stdout
    both = read(reports["both"])
    merged = read(out)
    assert [t["figure"] for t in merged.data["tests"]] == ["fig3_1"] * 2 + ["fig3_2"]
    assert _without_date(merged.data) == _without_date(both.data)
    assert merged.header == both.header and merged.rows == both.rows
    assert out.with_suffix(".md").read_text() == reports["both"].with_suffix(".md").read_text()


def test_a_later_table_replaces_a_figure_and_keeps_the_others(
    reports: dict[str, Path], tmp_path: Path
) -> None:
    both, b = read(reports["both"]), read(reports["b"])
    changed = json.loads(json.dumps(b.data))
    changed["tests"][0]["effect"], changed["commits"] = 99.0, ["def"]
    later = type(b)(changed, b.header, (b.rows[0].replace("fig3_2", "fig3_2 ", 1),))
    merged = merge([both, later])
    (fig3_2,) = [t for t in merged.data["tests"] if t["figure"] == "fig3_2"]
    assert fig3_2["effect"] == 99.0
    assert [t for t in merged.data["tests"] if t["figure"] == "fig3_1"] == both.data["tests"][:2]
    assert len(merged.rows) == len(both.rows) and merged.rows[-1] == later.rows[0]
    assert merged.data["commits"] == ["abc", "def"]  # the commits of the tables used
    assert merge([both, both]).data["tests"] == both.data["tests"]  # nothing twice


def test_a_bad_input_is_refused_in_one_line_and_nothing_is_written(
    reports: dict[str, Path], tmp_path: Path
) -> None:
    out = tmp_path / "out.json"
    lone = tmp_path / "lone.json"
    lone.write_text(reports["a"].read_text())  # no lone.md beside it
    other = tmp_path / "other.json"
    other.write_text(reports["b"].read_text())
    other.with_suffix(".md").write_text("| a | b |\n|---|---|\n")
    for args, says in (
        ([str(out), str(lone)], "lone.md"),
        ([str(out), str(reports["a"]), str(other)], "columns differ"),
        ([str(out)], "at least one IN.json"),
        ([str(tmp_path / "out.md"), str(reports["a"])], "must end in .json"),
    ):
        done = subprocess.run([sys.executable, "-m", "hrl_trpo.report.merge", *args],
                              capture_output=True, text=True)  # fmt: skip
        assert done.returncode != 0 and says in done.stderr, done.stderr
        assert len(done.stderr.strip().splitlines()) == 1 and "Traceback" not in done.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lone.json", "other.json", "other.md"]
    with pytest.raises(MergeError, match="no claims table"):
        merge([])
