"""Checkpoints: what they keep comes back exactly, damage is named, a run directory's state."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

from hrl_trpo.checkpoint import (
    CHECKPOINT_FILE,
    Checkpoint,
    CheckpointError,
    inspect_run,
    load,
    peek,
    save,
)
from hrl_trpo.config import CONF_DIR
from hrl_trpo.logs import ERROR_FILE, METRICS_FILE
from hrl_trpo.run import run


def make_cfg(*overrides: str):
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose("config", overrides=list(overrides))


class Holder:
    """Stands in for a learner: generators shared between attributes, as a learner's are."""

    def __init__(self) -> None:
        self.rng = np.random.default_rng(3)
        self.generator = torch.Generator().manual_seed(11)
        self.same_rng = self.rng
        self.theta = torch.randn(5, generator=self.generator, dtype=torch.float64)


def test_a_checkpoint_brings_back_every_generator_mid_stream(tmp_path: Path) -> None:
    held = Holder()
    held.rng.random(7)  # mid-stream, not at a seed
    torch.rand(3, generator=held.generator)
    save(tmp_path, Checkpoint(4, 123, held, {"env_steps": 9}, [{"a": 1}]))
    back = load(tmp_path)
    assert (back.iteration, back.messages, back.recorder, back.env_rngs) == (
        4, 123, {"env_steps": 9}, [{"a": 1}],
    )  # fmt: skip
    assert back.learner.same_rng is back.learner.rng  # sharing survives
    assert np.array_equal(back.learner.rng.random(5), held.rng.random(5))
    assert torch.equal(
        torch.rand(4, generator=back.learner.generator), torch.rand(4, generator=held.generator)
    )
    assert torch.equal(back.learner.theta, held.theta)
    assert not (tmp_path / (CHECKPOINT_FILE + ".tmp")).exists()


def test_no_checkpoint_is_none_and_a_new_one_replaces_the_old(tmp_path: Path) -> None:
    assert load(tmp_path) is None and peek(tmp_path) is None
    save(tmp_path, Checkpoint(1, 10, Holder(), {}, []))
    save(tmp_path, Checkpoint(2, 20, Holder(), {}, []))
    assert load(tmp_path).iteration == 2 and peek(tmp_path)[0] == 2


@pytest.mark.parametrize("where", [0, 25, 40, -1], ids=["magic", "header", "payload", "last"])
def test_a_damaged_checkpoint_is_named_never_loaded(tmp_path: Path, where: int) -> None:
    save(tmp_path, Checkpoint(1, 10, Holder(), {}, []))
    path = tmp_path / CHECKPOINT_FILE
    data = bytearray(path.read_bytes())
    data[where] ^= 0x10
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match=f"{CHECKPOINT_FILE}: (damaged|not a checkpoint)"):
        load(tmp_path)


def test_a_truncated_checkpoint_is_named(tmp_path: Path) -> None:
    save(tmp_path, Checkpoint(1, 10, Holder(), {}, []))
    path = tmp_path / CHECKPOINT_FILE
    path.write_bytes(path.read_bytes()[:-3])
    with pytest.raises(CheckpointError, match="damaged"):
        load(tmp_path)


TINY = ("iterations=4", "algo.batch_steps=200", "checkpoint_interval_s=0")


def interrupted(tmp_path: Path, name: str, at: int, *overrides: str) -> Path:
    """A run stopped (KeyboardInterrupt) while recording iteration ``at``, as Ctrl-C does."""
    import hrl_trpo.logs.recorder as recorder

    real = recorder.Recorder.record

    def record(self, it, batch, metrics):
        if it == at:
            raise KeyboardInterrupt
        real(self, it, batch, metrics)

    recorder.Recorder.record = record
    try:
        with pytest.raises(KeyboardInterrupt):
            run(make_cfg(*TINY, *overrides), tmp_path / name, progress=False)
    finally:
        recorder.Recorder.record = real
    return tmp_path / name


def test_inspect_names_every_state_of_a_run_directory(tmp_path: Path) -> None:
    assert inspect_run(tmp_path / "nothing").kind == "new"
    run(make_cfg(*TINY), tmp_path / "done", progress=False)
    done = inspect_run(tmp_path / "done")
    assert (done.kind, done.iterations, done.closed, done.checkpoint) == ("finished", 4, True, None)
    assert done.summary["env_steps"] > 0 and "iterations: 4" in done.config
    assert not (tmp_path / "done" / CHECKPOINT_FILE).exists()  # a finished run keeps none

    cut = inspect_run(interrupted(tmp_path, "cut", 2))
    assert (cut.kind, cut.iterations, cut.closed, cut.checkpoint) == ("partial", 2, False, 1)

    early = inspect_run(interrupted(tmp_path, "early", 0))
    assert (early.kind, early.iterations, early.checkpoint) == ("partial", 0, None)

    (tmp_path / "cut" / ERROR_FILE).write_text("Traceback ...\nOSError: disk full\n")
    failed = inspect_run(tmp_path / "cut")
    assert (failed.kind, failed.detail, failed.checkpoint) == ("failed", "OSError: disk full", 1)


def test_inspect_names_a_damaged_finished_log_and_a_damaged_checkpoint(tmp_path: Path) -> None:
    run(make_cfg(*TINY), tmp_path / "done", progress=False)
    log = tmp_path / "done" / METRICS_FILE
    data = bytearray(log.read_bytes())
    data[len(data) // 3] ^= 0x01
    log.write_bytes(bytes(data))
    state = inspect_run(tmp_path / "done")
    assert state.kind == "damaged" and state.detail

    cut = interrupted(tmp_path, "cut", 2)
    (cut / CHECKPOINT_FILE).write_bytes(b"junk")
    state = inspect_run(cut)
    assert state.kind == "damaged" and "not a checkpoint" in state.detail


def test_inspect_names_a_run_stopped_at_a_bad_value_failed(tmp_path: Path) -> None:
    from hrl_trpo.loop import RunFault

    args = ("env.id=FaultyCartPole-v1", "+env.kwargs.p=0.5", *TINY)
    with pytest.raises(RunFault), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run(make_cfg(*args), tmp_path / "bad", progress=False)
    state = inspect_run(tmp_path / "bad")
    assert state.kind == "failed" and state.closed and "reward nan" in state.detail
