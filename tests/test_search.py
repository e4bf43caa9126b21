"""The search sweeper: search spaces, out-of-range refusal, a study stored and continued through
the CLI, trial values that are the mean of their seeds' objectives, and the search's report."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys

import optuna
import pytest

from hrl_trpo.config import ConfigError
from hrl_trpo.sweeps.objective import OBJECTIVE_FILE
from hrl_trpo.sweeps.search import (
    STUDY_FILE,
    check_search,
    extremes,
    search_settings,
    search_space,
)
from hrl_trpo.sweeps.status import job_dirs


def test_search_spaces_in_hydras_override_syntax() -> None:
    space = search_space(
        {
            "algo.beta": "tag(log, interval(5, 5000))",
            "algo.delta": "interval(0.001, 0.01)",
            "algo.k": "tag(int, interval(1, 9))",
            "algo.alpha": "interval(1, 9)",
            "algo.memory": "range(1, 101, 10)",
            "algo.distance": "choice(symmetric_kl, total_variation)",
        }
    )
    d = optuna.distributions
    assert space["algo.beta"] == d.FloatDistribution(5.0, 5000.0, log=True)
    assert space["algo.delta"] == d.FloatDistribution(0.001, 0.01)
    assert space["algo.k"] == d.IntDistribution(1, 9)
    assert space["algo.alpha"] == d.FloatDistribution(1.0, 9.0)  # Hydra's intervals are floats
    assert space["algo.memory"] == d.IntDistribution(1, 91, step=10)
    assert space["algo.distance"] == d.CategoricalDistribution(["symmetric_kl", "total_variation"])


@pytest.mark.parametrize(
    ("text", "needle"),
    [("5", "is not a search space"), ("interval(3, 1)", "needs low < high"),
     ("range(5, 5)", "needs an integer range"), ("interval(", "cannot be parsed"),
     ("tag(log, interval(0, 1))", "a log scale needs low > 0"),
     ("interval(0, inf)", "both finite")],
)  # fmt: skip
def test_a_bad_search_space_is_named(text: str, needle: str) -> None:
    with pytest.raises(ConfigError, match=needle.replace("(", r"\(")):
        search_space({"algo.beta": text})


def test_the_seed_is_no_search_space() -> None:
    with pytest.raises(ConfigError, match="seed is set by the search"):
        search_space({"algo.beta": "interval(1, 2)", "seed": "range(0, 3)"})


SETTINGS = {"n_trials": 2, "n_jobs": 1, "seeds": 2, "fresh_seeds": 0, "fresh_seed_start": 1000,
            "sampler_seed": 0, "study_name": "s", "storage": None,
            "params": {"algo.beta": "interval(1, 2)"}}  # fmt: skip


@pytest.mark.parametrize(
    ("key", "value", "needle"),
    [("n_trials", 0, "n_trials=0 is invalid: must be >= 1"),
     ("seeds", 0, "seeds=0 is invalid: must be >= 1"),
     ("fresh_seeds", -1, "fresh_seeds=-1 is invalid: must be >= 0"),
     ("fresh_seed_start", 1, "fresh_seed_start=1 overlaps the search's seeds 0..1"),
     ("sampler_seed", -1, "sampler_seed=-1 is invalid: must be in 0..4294967295"),
     ("sampler_seed", 2**32, "sampler_seed=4294967296 is invalid"),
     ("study_name", " ", "study_name=' ' is invalid"),
     ("bogus", 1, "bogus is not a key of the search sweeper: its keys are n_trials")],
)  # fmt: skip
def test_a_bad_setting_of_the_search_is_named(key: str, value: object, needle: str) -> None:
    assert search_settings(SETTINGS).params == SETTINGS["params"]
    with pytest.raises(ConfigError, match=re.escape(f"hydra.sweeper.{needle}")):
        search_settings({**SETTINGS, key: value})


def test_a_search_is_checked_once_per_process(monkeypatch: pytest.MonkeyPatch) -> None:
    """The Hydra edge checks a search before its directory is claimed, then the sweeper runs
    it: the same settings and command line are not checked again; a refused one is, each time,
    and another command line is checked anew."""
    import hrl_trpo.sweeps.search as search

    checks: list[list[str]] = []

    def check_space(space: object, compose: object) -> None:
        checks.append(list(space))  # type: ignore[call-overload]
        if "algo.alpha" in space:  # type: ignore[operator]
            raise ConfigError("refused")

    monkeypatch.setattr(search, "check_space", check_space)
    settings = search_settings({**SETTINGS, "study_name": "checked-once"})
    space = check_search(settings, ["iterations=3"], lambda o: None)
    assert check_search(settings, ["iterations=3"], lambda o: None) == space
    assert checks == [["algo.beta"]]
    check_search(settings, ["iterations=4"], lambda o: None)
    assert len(checks) == 2
    refused = search_settings({**SETTINGS, "params": {"algo.alpha": "interval(1, 2)"}})
    for _ in range(2):
        with pytest.raises(ConfigError, match="refused"):
            check_search(refused, [], lambda o: None)
    assert len(checks) == 4


def test_extremes_reach_every_bound_and_choice() -> None:
    space = search_space({"a": "interval(1.0, 2.0)", "b": "choice(x, y, z)", "c": "range(1, 4)"})
    points = extremes(space)
    assert points[0] == {"a": 1.0, "b": "x", "c": 1}
    assert {p["a"] for p in points} == {1.0, 2.0} and {p["b"] for p in points} == {"x", "y", "z"}
    assert {p["c"] for p in points} == {1, 3} and len(points) == 5


def cli(*args: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
    return subprocess.run([sys.executable, "-m", "hrl_trpo", *args], capture_output=True,
                          text=True, env=env, timeout=600)  # fmt: skip


SEARCH = ("-m", "experiment=tune_wgppi", "iterations=6", "hydra.sweeper.n_trials=3",
          "hydra.sweeper.n_jobs=2", "hydra.sweeper.seeds=2",
          "hydra.sweeper.fresh_seeds=3")  # fmt: skip


@pytest.mark.slow
def test_a_search_runs_stores_its_study_and_the_same_command_continues_it(tmp_path) -> None:
    sweep = tmp_path / "search"
    proc = cli(*SEARCH, f"hydra.sweep.dir={sweep}")
    assert proc.returncode == 0, proc.stderr[-3000:]
    storage = f"sqlite:///{sweep / STUDY_FILE}"
    study = optuna.load_study(study_name="search", storage=storage)
    assert [t.number for t in study.trials] == [0, 1, 2]
    dirs = job_dirs(sweep)
    for t in study.trials:  # a trial's value is the mean of its 2 seeds' objectives
        runs = [json.loads((dirs[2 * t.number + s] / OBJECTIVE_FILE).read_text()) for s in (0, 1)]
        assert t.value == pytest.approx((runs[0]["value"] + runs[1]["value"]) / 2, rel=1e-12)
    first = {n: (d / "metrics.mcap").read_bytes() for n, d in dirs.items() if n < 6}
    report = (sweep / "search.md").read_text()
    assert "## Re-evaluated on 3 fresh seeds (1000..1002" in report
    text = proc.stdout + proc.stderr
    best = study.best_trial
    assert f"(best so far: trial {best.number}, " in text  # each trial's line
    assert (
        text.strip()
        .splitlines()[-1]
        .endswith(f"search: 3 trials, best trial {best.number} -> {sweep / 'search.md'}")
    )
    assert (sweep / "history.png").is_file()

    proc = cli(*SEARCH, f"hydra.sweep.dir={sweep}")  # the same command: the search goes on
    assert proc.returncode == 0, proc.stderr[-3000:]
    study = optuna.load_study(study_name="search", storage=storage)
    assert [t.number for t in study.trials] == [0, 1, 2, 3, 4, 5]
    params = [tuple(sorted(t.params.items())) for t in study.trials]
    assert len(set(params)) == 6  # no trial repeated
    dirs = job_dirs(sweep)
    assert all((dirs[n] / "metrics.mcap").read_bytes() == b for n, b in first.items())
    assert all(n in dirs for n in range(12))  # the new trials' jobs numbered on


@pytest.mark.slow
def test_an_out_of_range_search_space_is_refused_before_any_trial(tmp_path) -> None:
    sweep = tmp_path / "search"
    space = (
        'hydra.sweeper.params={algo.delta: "tag(log, interval(0.001, 2))", '
        'algo.beta: "interval(-5, 5)"}'
    )
    proc = cli(*SEARCH, space, f"hydra.sweep.dir={sweep}")
    assert proc.returncode == 2
    assert proc.stderr.splitlines()[-1] == (
        "hrl_trpo: error: the search space reaches a value no run can use: algo.beta=-5.0 is "
        "invalid: must be >= 0 (inf gives vanilla TRPO)"
    )
    assert not (sweep / STUDY_FILE).exists() and not job_dirs(sweep)
    assert not (sweep / "multirun.yaml").exists()


@pytest.mark.parametrize(
    "storage,reason",
    [
        ("notaurl", "Could not parse SQLAlchemy URL"),
        ("sqlite:////nonexistent/dir/study.db", "unable to open database file"),
    ],
)
def test_a_storage_that_cannot_be_opened_is_refused_before_any_trial(
    tmp_path, storage: str, reason: str
) -> None:
    sweep = tmp_path / "search"
    proc = cli(*SEARCH, f"hydra.sweeper.storage={storage}", f"hydra.sweep.dir={sweep}")
    assert proc.returncode == 2, proc.stderr[-2000:]
    last = proc.stderr.splitlines()[-1]
    assert last.startswith(f"hrl_trpo: error: hydra.sweeper.storage='{storage}' cannot be opened:")
    assert reason in last and "Traceback" not in proc.stderr
    assert not (sweep / STUDY_FILE).exists() and not job_dirs(sweep)
    assert not (sweep / "multirun.yaml").exists()
