"""Learners plugged into the loop: the README's worked example, advantage-centred TRPO, equals
vanilla TRPO with ``algo.advantage_norm=center`` record for record; the first-order learners,
and WGPPI's first-order variants in their limits equal to the plain methods."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from hydra import compose, initialize_config_dir

from hrl_trpo.app.run import METRICS_FILE, run
from hrl_trpo.config import CONF_DIR
from hrl_trpo.logs.mcaplog import read_run

SAME = ["return_mean", "surrogate_before", "surrogate_after", "kl", "step_size", "grad_norm",
        "accepted", "backtracks", "entropy", "env_steps", "step_status"]  # fmt: skip
TIMES = ["wall_time", "sample_seconds", "update_seconds"]


def iterations(tmp_path, name: str, *overrides: str) -> pd.DataFrame:
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose("config", overrides=["iterations=4", "algo.batch_steps=300", *overrides])
    run(cfg, tmp_path / name, progress=False)
    return read_run(tmp_path / name / METRICS_FILE).iterations


def test_centred_learner_is_vanilla_trpo_with_centred_advantages(tmp_path) -> None:
    centred = iterations(tmp_path, "c", "algo=centred", "seed=3")
    reference = iterations(tmp_path, "v", "algo=vanilla", "algo.advantage_norm=center", "seed=3")
    pd.testing.assert_frame_equal(centred[SAME], reference[SAME], check_exact=True)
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


FIRST_ORDER = {
    "reinforce": ("algo=reinforce",),
    "ppo": ("algo=ppo", "algo.minibatch_size=50", "algo.epochs=3"),
    "ppo_kl": ("algo=ppo_kl", "algo.minibatch_size=50", "algo.epochs=3", "algo.baseline=linear"),
    "gae": ("algo=ppo", "algo.baseline=mlp", "algo.gae_lambda=0.9"),
    "wgppi_ppo": ("algo=wgppi_ppo", "algo.minibatch_size=50", "algo.epochs=3", "algo.beta=0"),
    "wgppi_reinforce": ("algo=wgppi_reinforce", "algo.wgppi_reading=surrogate", "algo.beta=0"),
}


@pytest.mark.parametrize("name", FIRST_ORDER)
def test_first_order_learners_draw_trpos_first_batch_then_step_their_own_way(
    tmp_path, name: str
) -> None:
    """The first batch is drawn as vanilla TRPO draws it (the minibatch shuffles have their own
    stream); the step then differs, and the records of a step are there."""
    ours = iterations(tmp_path, name, *FIRST_ORDER[name], "seed=2")
    trpo = iterations(tmp_path, "v", "algo=vanilla", "seed=2")
    first = ["return_mean", "env_steps"]  # the same episodes; the entropy by another backend
    pd.testing.assert_frame_equal(ours[first].iloc[:1], trpo[first].iloc[:1], check_exact=True)
    assert ours["entropy"].iloc[0] == pytest.approx(trpo["entropy"].iloc[0], rel=1e-12)
    assert not ours["return_mean"].iloc[1:].equals(trpo["return_mean"].iloc[1:])
    assert (ours["gradient_steps"] >= 1).all() and (ours["kl"] > 0).all()
    assert ours["surrogate_before"].notna().all() and ours["grad_norm"].gt(0).all()


def test_ppos_penalty_adapts_to_each_batchs_kl(tmp_path) -> None:
    records = iterations(tmp_path, "k", "algo=ppo_kl", "algo.kl_target=0.001", "seed=1")
    coef, kl = records["kl_coef"].to_numpy(), records["kl"].to_numpy()
    assert coef[0] == 1.0
    for i in range(len(coef) - 1):
        expected = (
            coef[i] / 2 if kl[i] < 0.001 / 1.5 else coef[i] * 2 if kl[i] > 0.0015 else coef[i]
        )
        assert coef[i + 1] == expected


@pytest.mark.parametrize("limit", ["algo.memory=1", "algo.beta=inf"])
@pytest.mark.parametrize("plain", ["reinforce", "ppo"])
def test_wgppi_in_its_limits_is_exactly_the_plain_first_order_method(
    tmp_path, plain: str, limit: str
) -> None:
    """A memory of one batch, or beta = inf (every batch's parameters differ: the step always
    moves them), leaves the current batch all the weight: every record of the whole run is the
    plain method's, bit for bit, in both readings."""
    args = (*FIRST_ORDER[plain][1:], "seed=6")
    reference = iterations(tmp_path, "p", f"algo={plain}", *args)
    for reading in ("gradient", "surrogate"):
        ours = iterations(tmp_path, reading, f"algo=wgppi_{plain}", limit,
                          f"algo.wgppi_reading={reading}", *args)  # fmt: skip
        pd.testing.assert_frame_equal(ours[reference.columns].drop(columns=TIMES),
                                      reference.drop(columns=TIMES))  # fmt: skip
        assert (ours["wgppi_current_weight"] == 1.0).all()
    assert list(ours["wgppi_memory"]) == [1, 1, 1, 1] if limit.endswith("=1") else [1, 2, 3, 4]


@pytest.mark.parametrize("plain", ["reinforce", "ppo"])
def test_wgppi_weights_every_earlier_batch_into_the_step(tmp_path, plain: str) -> None:
    """beta = 0: equal weights over the memory, which moves the steps off the plain method's."""
    args = (*FIRST_ORDER[plain][1:], "seed=6")
    reference = iterations(tmp_path, "p", f"algo={plain}", *args)
    ours = iterations(tmp_path, "w", f"algo=wgppi_{plain}", "algo.beta=0", "algo.memory=3", *args)
    assert list(ours["wgppi_memory"]) == [1, 2, 3, 3]
    np.testing.assert_allclose(ours["wgppi_current_weight"], 1 / ours["wgppi_memory"])
    np.testing.assert_allclose(ours["wgppi_ess"], ours["wgppi_memory"])
    assert ours["kl"].iloc[0] == reference["kl"].iloc[0]  # the first batch has no history
    assert (ours["kl"].iloc[1:] != reference["kl"].iloc[1:]).all()


@pytest.mark.parametrize("name", ["reinforce", "ppo", "wgppi_ppo"])
def test_a_stopped_first_order_run_resumes_to_the_uninterrupted_records(
    tmp_path, monkeypatch, name: str
) -> None:
    """Adam's moments and the shuffle stream are checkpointed: a resumed run is the whole one."""
    from hrl_trpo.logs.checkpoint import CHECKPOINT_FILE
    from tests.test_resume import assert_same_records, make_cfg, stop_at

    args = ("iterations=5", "checkpoint_interval_s=0", "seed=4", "algo.batch_steps=300")
    args += FIRST_ORDER[name]
    run(make_cfg(*args), tmp_path / "whole", progress=False)
    with monkeypatch.context() as m:
        stop_at(m, 3)
        with pytest.raises(KeyboardInterrupt):
            run(make_cfg(*args), tmp_path / "cut", progress=False)
    assert (tmp_path / "cut" / CHECKPOINT_FILE).exists()
    run(make_cfg(*args, "resume=true"), tmp_path / "cut", progress=False)
    assert_same_records(tmp_path / "whole", tmp_path / "cut")
