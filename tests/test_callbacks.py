"""Each pre-run check once per run: :func:`hrl_trpo.app.run.preflight`'s checks, made by the
single run's callback (:class:`hrl_trpo.app.callbacks.RunGuard`) or by the caller of ``run``,
are taken by the run, which makes none of them again."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import pytest
from hydra import compose, initialize_config_dir

import hrl_trpo.app.run as run_module
from hrl_trpo.app.callbacks import RunGuard, checks_made
from hrl_trpo.app.run import preflight, run
from hrl_trpo.config import CONF_DIR
from hrl_trpo.logs import METRICS_FILE

TINY = ("iterations=1", "algo.batch_steps=50", "resume=true")


def make_cfg(*overrides: str, hydra: bool = False):
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose("config", overrides=list(overrides), return_hydra_config=hydra)


@pytest.fixture
def checks(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """The names of the checks the run module makes (``validate``, ``check_resume``), in order."""
    made: list[str] = []
    for name in ("validate", "check_resume"):
        real = getattr(run_module, name)

        def counted(*args: Any, _name: str = name, _real: Any = real) -> Any:
            made.append(_name)
            return _real(*args)

        monkeypatch.setattr(run_module, name, counted)
    return made


def test_a_run_given_its_checks_makes_none_again(tmp_path: Path, checks: list[str]) -> None:
    cfg = make_cfg(*TINY)
    checked = preflight(cfg, tmp_path / "a")
    assert checks == ["validate", "check_resume"] and not checked.finished
    run(cfg, tmp_path / "a", progress=False, checked=checked)
    assert checks == ["validate", "check_resume"]
    again = preflight(cfg, tmp_path / "a")  # resume=true finds it finished: not re-run
    summary = run(cfg, tmp_path / "a", progress=False, checked=again)
    assert again.finished and summary.iterations == 1
    assert checks == ["validate", "check_resume"] * 2


def test_a_run_given_no_checks_makes_each_once(tmp_path: Path, checks: list[str]) -> None:
    run(make_cfg(*TINY), tmp_path / "a", progress=False)
    assert checks == ["validate", "check_resume"]


def test_the_guards_checks_are_taken_once_by_the_run(tmp_path: Path, checks: list[str]) -> None:
    """The callback checks the run and claims its directory; the checks it made are the run's to
    take, once (a second run in the process checks for itself)."""
    directory = tmp_path / "run"
    guard = RunGuard()
    guard.on_run_start(make_cfg(*TINY, f"hydra.run.dir={directory}", hydra=True))
    try:
        assert checks == ["validate", "check_resume"]
        checked = checks_made(directory)
        assert checked is not None and checked.resume is None
        assert checks_made(directory) is None
        assert not (directory / METRICS_FILE).exists()
    finally:
        for fd in guard.claims:
            os.close(fd)


def test_a_refused_run_leaves_no_checks_and_nothing_written(tmp_path: Path, capsys) -> None:
    directory = tmp_path / "run"
    cfg = make_cfg(*TINY, "algo.delta=-1", f"hydra.run.dir={directory}", hydra=True)
    with pytest.raises(SystemExit) as refused:
        RunGuard().on_run_start(cfg)
    assert refused.value.code == 2
    assert capsys.readouterr().err.startswith("hrl_trpo: error: algo.delta=-1.0 is invalid")
    assert checks_made(directory) is None and not directory.exists()


def test_more_seeds_extend_a_sweep_and_nothing_else_does() -> None:
    from hrl_trpo.app.callbacks import extends_seeds

    assert extends_seeds(
        ["algo=vanilla,knn", "seed=range(2)"], ["algo=vanilla,knn", "seed=range(5)"]
    )
    assert extends_seeds(["seed=0,1"], ["seed=range(3)"]) and extends_seeds(
        ["seed=3"], ["seed=1,3"]
    )
    assert not extends_seeds(["seed=range(3)"], ["seed=range(1,3)"])  # seed 0 dropped
    assert not extends_seeds(["algo=vanilla", "seed=range(2)"], ["algo=knn", "seed=range(3)"])
    assert not extends_seeds(["seed=range(2)"], ["seed=range(2)", "iterations=5"])
    assert not extends_seeds(["seed=range(2)"], ["seed=range("])  # unreadable: not an extension
