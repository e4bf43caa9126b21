"""Learners plugged into the loop: the README's worked example, advantage-centred TRPO, equals
vanilla TRPO with ``algo.advantage_norm=center`` record for record."""

from __future__ import annotations

import pandas as pd
from hydra import compose, initialize_config_dir

from hrl_trpo.app.run import METRICS_FILE, run
from hrl_trpo.config import CONF_DIR
from hrl_trpo.logs.mcaplog import read_run

SAME = ["return_mean", "surrogate_before", "surrogate_after", "kl", "step_size", "grad_norm",
        "accepted", "backtracks", "entropy", "env_steps", "step_status"]  # fmt: skip


def iterations(tmp_path, name: str, *overrides: str) -> pd.DataFrame:
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose("config", overrides=["iterations=4", "algo.batch_steps=300", *overrides])
    run(cfg, tmp_path / name, progress=False)
    return read_run(tmp_path / name / METRICS_FILE).iterations


def test_centred_learner_is_vanilla_trpo_with_centred_advantages(tmp_path) -> None:
    centred = iterations(tmp_path, "c", "algo=centred", "seed=3")
    reference = iterations(tmp_path, "v", "algo=vanilla", "algo.advantage_norm=center", "seed=3")
    pd.testing.assert_frame_equal(centred[SAME], reference[SAME])
    plain = iterations(tmp_path, "p", "algo=vanilla", "seed=3")
    assert not plain["surrogate_after"].equals(centred["surrogate_after"])


def test_readme_examples_are_the_code() -> None:
    """The README's worked example is ``centred.py``'s class line for line (signatures aside,
    which the README shortens), and its account of the interface names every member of
    ``base.Learner``."""
    from hrl_trpo.learners.base import Learner

    root = CONF_DIR.parent
    readme = (root / "README.md").read_text()
    example = readme.split("```python\nclass CentredLearner:\n", 1)[1].split("```", 1)[0]
    source = (root / "hrl_trpo" / "learners" / "centred.py").read_text()
    code_lines = {line.strip() for line in source.splitlines()}
    for line in example.splitlines():
        if line.strip() and not line.lstrip().startswith("def "):
            assert line.strip() in code_lines, line
    section = readme.split("## Adding an algorithm", 1)[1].split("\n## ", 1)[0]
    members = [m for m in vars(Learner) if not m.startswith("_")] + list(Learner.__annotations__)
    assert sorted(set(members)) == ["actor", "batch_steps", "observe", "update"]
    for member in members:
        assert f"`{member}" in section, member
