"""One env plays the same numbers on gymnasium's env and on the array backend: every preset
whose env has an array backend, run at tiny scale each way (the backend forced), logs the same
records bit for bit, and a one-env run stopped on one backend resumes on either to the records
of the uninterrupted run (what :func:`hrl_trpo.envs.vector.one_env_is_compiled` relies on when
it picks the backend by the run's length)."""

from __future__ import annotations

from pathlib import Path

import pytest

import hrl_trpo.app.run as run_module
from hrl_trpo.app.run import run
from hrl_trpo.envs.vector import ARRAY_BACKENDS, GymVector, make_vector_env
from tests.test_golden import CONF_DIR, PRESETS, job_records, sweep_jobs
from tests.test_resume import assert_same_records, make_cfg, stop_at

pytestmark = pytest.mark.slow


def force(monkeypatch: pytest.MonkeyPatch, one_env: str, made: list[type]) -> None:
    """Runs make one env as ``one_env`` says (``gym`` or ``array``), appending the backend of
    each env made to ``made``."""

    def make(*args, **kwargs):
        venv = make_vector_env(*args, **kwargs, one_env=one_env)
        made.append(type(venv))
        return venv

    monkeypatch.setattr(run_module, "make_vector_env", make)


def env_id(preset: str, job: list[str]) -> str:
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose("config", overrides=[f"experiment={preset}", *job]).env.id


@pytest.mark.parametrize("preset", PRESETS)
def test_one_env_logs_the_same_records_on_either_backend(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, preset: str
) -> None:
    """Seed 0 of each job of ``preset``'s sweep (the golden records' tiny scale) on gymnasium's
    env and on the array backend: the same messages, every number equal."""
    jobs = [job for job in sweep_jobs(preset) if "seed=0" in job]
    jobs = [job for job in jobs if env_id(preset, job) in ARRAY_BACKENDS]
    assert jobs, "no job of the preset has an env with an array backend"
    got: dict[str, list] = {}
    for one_env in ("gym", "array"):
        made: list[type] = []
        with monkeypatch.context() as m:
            force(m, one_env, made)
            got[one_env] = [
                job_records(preset, job, tmp_path / f"{one_env}-{i}", [])
                for i, job in enumerate(jobs)
            ]
        arrays = [backend is not GymVector for backend in made]
        assert arrays == [one_env == "array"] * len(jobs), made
    for job, gym_records, array_records in zip(jobs, got["gym"], got["array"], strict=True):
        assert gym_records.keys() == array_records.keys(), job
        for topic, records in gym_records.items():
            assert records == array_records[topic], (job, topic)


RESUMED = {
    "vanilla": ("algo=vanilla", "algo.batch_steps=300"),
    "wgppi": ("algo=wgppi", "algo.memory=3", "env=acrobot", "algo.batch_steps=200"),
}


@pytest.mark.parametrize("algo", RESUMED)
@pytest.mark.parametrize("first, then", [("array", "array"), ("array", "gym"), ("gym", "array")])
def test_a_one_env_run_resumes_across_backends(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, algo: str, first: str, then: str
) -> None:
    """A one-env run stopped after a checkpoint on ``first`` and resumed on ``then`` logs what
    the uninterrupted run logs on gymnasium's env (the env's random streams, the checkpoint's
    ``env_rngs``, carry over between the backends)."""
    args = ("iterations=6", "checkpoint_interval_s=0", "seed=3", *RESUMED[algo])
    made: list[type] = []
    with monkeypatch.context() as m:
        force(m, "gym", [])
        run(make_cfg(*args), tmp_path / "whole", progress=False)
    with monkeypatch.context() as m:
        force(m, first, made)
        stop_at(m, 4)
        with pytest.raises(KeyboardInterrupt):
            run(make_cfg(*args), tmp_path / "cut", progress=False)
    with monkeypatch.context() as m:
        force(m, then, made)
        run(make_cfg(*args, "resume=true"), tmp_path / "cut", progress=False)
    assert [b is not GymVector for b in made] == [first == "array", then == "array"]
    assert_same_records(tmp_path / "whole", tmp_path / "cut")
