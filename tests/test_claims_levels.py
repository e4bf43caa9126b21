"""tools/claims_levels.py: the claims of two sittings side by side, and where they disagree."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TOOL = ROOT / "tools" / "claims_levels.py"


def _test(env: str, verdict: str, effect: float) -> dict[str, object]:
    return {"figure": "fig3_1", "claim": "KNN converges faster", "variant": "knn",
            "reference": "vanilla", "env": env, "criterion": "converges faster", "metric": "auc",
            "seeds": 50, "iterations": 100, "margin": 10.0, "effect": effect,
            "ci_low": effect - 5, "ci_high": effect + 5, "confidence": 0.99,
            "p_holm": 0.01, "verdict": verdict, "claim_verdict": verdict}  # fmt: skip


def _levels(tmp_path: Path, sittings: dict[str, list[dict[str, object]]]) -> str:
    """Write each sitting's ``claims.json`` under ``tmp_path/LABEL/fig3_1``; the tool's page."""
    for label, tests in sittings.items():
        (tmp_path / label / "fig3_1").mkdir(parents=True)
        claims = {"commits": [f"{label}{'0' * 39}"], "tests": tests}
        (tmp_path / label / "fig3_1" / "claims.json").write_text(json.dumps(claims))
    out = tmp_path / "levels.md"
    labels = [f"{label}={tmp_path / label}" for label in sittings]
    subprocess.run([sys.executable, str(TOOL), *labels, "--out", str(out)], check=True)
    return out.read_text()


def test_two_sittings_are_set_side_by_side_and_a_flipped_verdict_is_marked(
    tmp_path: Path,
) -> None:
    text = _levels(tmp_path, {
        label: [_test("CartPole-v0", "supported", 20.0), _test("Acrobot-v1", acrobot, 12.0)]
        for label, acrobot in (("A", "supported"), ("B", "undecided"))
    })  # fmt: skip
    assert "2 primary tests, 2 of them run at every level, 1 of those with the same" in text
    rows = [line for line in text.splitlines() if line.startswith("| fig3_1")]
    assert [row.split("|")[3].strip() for row in rows] == ["Acrobot-v1", "CartPole-v0"]
    assert rows[0].endswith("| **no** |") and rows[1].endswith("| yes |")
    assert "12 [7, 17], p = 0.01: undecided" in rows[0]


def test_a_test_one_sitting_lacks_is_not_compared(tmp_path: Path) -> None:
    text = _levels(tmp_path, {
        "A": [_test("CartPole-v0", "supported", 20.0), _test("Acrobot-v1", "supported", 20.0)],
        "B": [_test("CartPole-v0", "supported", 20.0)],
    })  # fmt: skip
    assert "2 primary tests, 1 of them run at every level, 1 of those with the same" in text
    acrobot = next(line for line in text.splitlines() if "Acrobot-v1" in line)
    assert acrobot.endswith("| – | – |") and "50/–" in acrobot


def test_a_directory_without_claims_is_one_line(tmp_path: Path) -> None:
    done = subprocess.run([sys.executable, str(TOOL), f"A={tmp_path}"], capture_output=True,
                          text=True)  # fmt: skip
    assert done.returncode != 0
    assert done.stderr.strip() == f"claims_levels: no claims.json under {tmp_path}"
