"""The search report (hrl_trpo/report/search.py) from a study written directly with Optuna: its
sections, the best trial first, and the caveat on importances fitted to few trials."""

from __future__ import annotations

import math

import optuna
import pytest

from hrl_trpo.report.search import IMPORTANCE_TRIALS, REPORT_FILE, write_search_report


def _study(tmp_path, values: list[float | None]) -> str:
    storage = f"sqlite:///{tmp_path / 'study.db'}"
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(study_name="s", storage=storage, direction="maximize")
    study.set_user_attr("objective", "auc")
    study.set_user_attr("seeds", 3)
    study.set_user_attr("fixed", ["experiment=tune_wgppi"])
    dists = {
        "algo.beta": optuna.distributions.FloatDistribution(1.0, 1000.0, log=True),
        "algo.memory": optuna.distributions.IntDistribution(1, 50),
    }
    for i, v in enumerate(values):
        state = optuna.trial.TrialState.FAIL if v is None else optuna.trial.TrialState.COMPLETE
        params = {"algo.beta": 1.0 + 37.0 * i, "algo.memory": 1 + (7 * i) % 50}
        study.add_trial(
            optuna.trial.create_trial(params=params, distributions=dists, value=v, state=state)
        )
    return storage


def test_the_report_ranks_trials_and_says_what_was_searched(tmp_path) -> None:
    values = [3.0, 9.5, None, 1.25, 7.0]
    text = write_search_report(tmp_path, _study(tmp_path, values), "s").read_text()
    assert "5 trials, 4 complete, 1 failed" in text and "`experiment=tune_wgppi`" in text
    assert "## Best configuration: trial 1" in text and "seeds 0..2" in text
    rows = [line for line in text.splitlines() if line.startswith("| ") and "`" not in line]
    assert [r.split(" | ")[0] for r in rows[:4]] == ["| 1", "| 4", "| 0", "| 3"]  # best first
    assert (tmp_path / "history.png").stat().st_size > 1000
    assert f"importances need at least {IMPORTANCE_TRIALS}" in text  # 4 < 10 complete trials


@pytest.mark.parametrize("n", [IMPORTANCE_TRIALS, IMPORTANCE_TRIALS + 3])
def test_enough_trials_drop_the_importance_caveat(tmp_path, n: int) -> None:
    values = [math.sin(i) * 10 + i for i in range(n)]
    text = write_search_report(tmp_path, _study(tmp_path, values), "s").read_text()
    assert "## Parameter importances (fANOVA)" in text
    assert "importances need at least" not in text
    assert "| `algo.beta` |" in text and "| `algo.memory` |" in text


def test_a_study_without_a_complete_trial_says_so(tmp_path) -> None:
    path = write_search_report(tmp_path, _study(tmp_path, [None, None]), "s")
    assert path == tmp_path / REPORT_FILE
    text = path.read_text()
    assert text.rstrip().endswith("No trial completed.") and "2 trials, 0 complete" in text
    assert not (tmp_path / "history.png").exists()


def test_its_help_says_what_it_writes_and_every_option(capsys) -> None:
    from hrl_trpo.report.search import main

    with pytest.raises(SystemExit) as done:
        main(["--help"])
    out = capsys.readouterr().out
    assert done.value.code == 0
    assert "Write a search's report (search.md and its plots) again" in out and "``" not in out
    assert "the study's name in its SQLite file (default: search)" in out
