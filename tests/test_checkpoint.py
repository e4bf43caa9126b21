"""Checkpoints: what they keep comes back exactly, damage is named, a run directory's state."""

from __future__ import annotations

import io
import json
import os
import pickle
import struct
import warnings
import zipfile
import zlib
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

from hrl_trpo.app.run import run
from hrl_trpo.config import CONF_DIR
from hrl_trpo.logs import DONE_FILE, ERROR_FILE, METRICS_FILE
from hrl_trpo.logs.checkpoint import (
    CHECKPOINT_FILE,
    Checkpoint,
    CheckpointError,
    inspect_run,
    load,
    peek,
    save,
)
from hrl_trpo.shared import UserError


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
    learner = back.learner.restore(Holder())  # into one built afresh, as a resume does
    assert learner.same_rng is learner.rng  # sharing survives
    assert np.array_equal(learner.rng.random(5), held.rng.random(5))
    assert torch.equal(
        torch.rand(4, generator=learner.generator), torch.rand(4, generator=held.generator)
    )
    assert torch.equal(learner.theta, held.theta) and learner.theta.dtype == torch.float64
    assert [p.name for p in tmp_path.iterdir()] == [CHECKPOINT_FILE]  # no temporary file left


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


def test_a_finished_run_is_known_by_its_done_json_and_without_one_by_its_tables(
    tmp_path: Path,
) -> None:
    """``done.json`` records how the run ended and its log's bytes. A log without one (a run
    stopped as it closed its log, or written before done.json) that lost its end after its
    tables began is still a finished run, damaged; one cut before them is what a kill
    leaves. An unreadable done.json is damage too, never a run to re-run."""
    run(make_cfg(*TINY), tmp_path / "done", progress=False)
    done = json.loads((tmp_path / "done" / DONE_FILE).read_text())
    log = tmp_path / "done" / METRICS_FILE
    data = log.read_bytes()
    assert (done["ended"], done["iterations"], done["log"]["bytes"]) == ("finished", 4, len(data))
    log.rename(tmp_path / "elsewhere")
    state = inspect_run(tmp_path / "done")
    assert (state.kind, state.iterations) == ("damaged", 4) and "is missing" in state.detail
    with pytest.raises(UserError, match="is missing"):
        run(make_cfg(*TINY, "resume=true"), tmp_path / "done", progress=False)
    assert not log.exists()  # not started again either
    (tmp_path / "elsewhere").rename(log)
    assert inspect_run(tmp_path / "done").kind == "finished"
    (tmp_path / "done" / DONE_FILE).unlink()
    log.write_bytes(data[:-100])
    state = inspect_run(tmp_path / "done")
    assert (state.kind, state.closed) == ("damaged", True) and "lost its end" in state.detail
    log.write_bytes(data[: data.find(b"PAR1") - 200])
    assert inspect_run(tmp_path / "done").kind == "partial"
    (tmp_path / "done" / DONE_FILE).write_text("{not json")
    state = inspect_run(tmp_path / "done")
    assert (state.kind, state.closed) == ("damaged", True) and DONE_FILE in state.detail


def test_inspect_names_a_run_stopped_at_a_bad_value_failed(tmp_path: Path) -> None:
    from hrl_trpo.shared import RunFault

    args = ("env.id=FaultyCartPole-v1", "+env.kwargs.p=0.5", *TINY)
    with pytest.raises(RunFault), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run(make_cfg(*args), tmp_path / "bad", progress=False)
    state = inspect_run(tmp_path / "bad")
    assert state.kind == "failed" and state.closed and "reward nan" in state.detail


class RunsAShellCommand:
    """Unpickling this runs ``touch <marker>``: what a crafted checkpoint can do to a loader
    that unpickles it."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


def files_in(directory: Path) -> dict[str, bytes]:
    return {str(p.relative_to(directory)): p.read_bytes() for p in directory.rglob("*")
            if p.is_file()}  # fmt: skip


def pickle_checkpoint(payload: bytes, iteration: int = 1, messages: int = 0) -> bytes:
    """A checkpoint as the pickle format wrote them: its magic, header and a CRC that matches
    (anyone can compute one), then ``payload``."""
    counts = struct.pack("<qq", iteration, messages)
    head = struct.pack("<qqI", iteration, messages, zlib.crc32(counts + payload))
    return b"hrl_trpo checkpoint 1\n" + head + payload


def test_a_pickle_checkpoint_is_refused_in_one_line_and_runs_nothing(tmp_path: Path) -> None:
    """A killed run's directory given a crafted ``checkpoint.pkl`` (a valid header and CRC, and
    a pickle whose loading runs a shell command): resume=true refuses it in one line naming the
    file, runs nothing and changes nothing."""
    cut = interrupted(tmp_path, "cut", 2)
    marker = tmp_path / "ran"
    for name in cut.glob("checkpoint*"):
        name.unlink()
    legacy = cut / "checkpoint.pkl"
    legacy.write_bytes(pickle_checkpoint(pickle.dumps(RunsAShellCommand(marker))))
    before = files_in(cut)
    with pytest.raises(UserError) as refused:
        run(make_cfg(*TINY, "resume=true"), cut, progress=False)
    assert not marker.exists(), "the checkpoint ran a command"
    message = str(refused.value)
    assert str(legacy) in message and "\n" not in message, message
    assert files_in(cut) == before
    state = inspect_run(cut)
    assert state.kind == "damaged" and str(legacy) in state.detail
    assert not marker.exists()


def test_writing_a_checkpoint_never_follows_a_symlink(tmp_path: Path) -> None:
    """Symlinks planted in a run directory under the names a checkpoint's temporary file ever
    had point to a file of someone else's: a run checkpointing there leaves it untouched. A
    symlink named as the checkpoint itself is refused in one line, and its target untouched."""
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    directory = tmp_path / "r"
    directory.mkdir()
    for name in ("checkpoint.pkl.tmp", "checkpoint.ckpt.tmp", ".checkpoint.ckpt.tmp"):
        (directory / name).symlink_to(victim)
    run(make_cfg(*TINY), directory, progress=False)
    assert victim.read_text() == "precious"

    target = tmp_path / "elsewhere"
    target.write_text("precious")
    (directory / CHECKPOINT_FILE).symlink_to(target)
    with pytest.raises(CheckpointError, match="symbolic link") as refused:
        save(directory, Checkpoint(1, 10, Holder(), {}, []))
    assert str(directory / CHECKPOINT_FILE) in str(refused.value)
    assert target.read_text() == "precious" and (directory / CHECKPOINT_FILE).is_symlink()


def archive(state: dict, members: dict[str, bytes]) -> bytes:
    """A checkpoint's payload made by hand: ``state.json`` and any other members."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("state.json", json.dumps(state))
        for name, data in members.items():
            z.writestr(name, data)
    return buf.getvalue()


def npy(array: np.ndarray, allow_pickle: bool = False) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array(buf, array, allow_pickle=allow_pickle)
    return buf.getvalue()


def with_crc(payload: bytes, iteration: int, messages: int) -> bytes:
    """A checkpoint file of this format around ``payload``, its CRC right (anyone can compute
    one): a crafted file passes every check but what its payload holds."""
    head = struct.pack("<qqI", iteration, messages,
                       zlib.crc32(struct.pack("<qq", iteration, messages) + payload))  # fmt: skip
    return b"hrl_trpo checkpoint 2\n" + head + payload


def learner_node(state: dict, cls: str) -> dict:
    """The first object node of class ``cls`` in the learner's tree."""
    stack = [state["learner"]]
    while stack:
        node = stack.pop()
        if isinstance(node, dict):
            if node.get("class") == cls:
                return node
            stack.extend(node.values())
        elif isinstance(node, list):
            stack.extend(node)
    raise AssertionError(f"no {cls} in the checkpoint")


def class_named(name: str, attrs: dict) -> Callable[[dict, dict, Path], None]:
    """The learner's trust region made an object of class ``name``, with ``attrs``."""

    def craft(state: dict, members: dict, marker: Path) -> None:
        node = learner_node(state, "hrl_trpo.core.step:TrustRegion")
        node["class"], node["attrs"] = name, attrs

    return craft


def pickled_array(state: dict, members: dict, marker: Path) -> None:
    """The learner's parameters as an array of Python objects: a pickle inside the .npy."""
    members["a0.npy"] = npy(np.array([RunsAShellCommand(marker)], dtype=object), True)


def code_named(state: dict, members: dict, marker: Path) -> None:
    """``os.system`` named as the code at the learner's trust region."""
    node = learner_node(state, "hrl_trpo.core.step:TrustRegion")
    node.clear()
    node.update({"t": "code", "id": 5, "what": "function posix:system"})


def generator_named(state: dict, members: dict, marker: Path) -> None:
    state["learner"]["attrs"]["rng"]["bit_generator"] = "system"


def dunder_attribute(state: dict, members: dict, marker: Path) -> None:
    node = learner_node(state, "hrl_trpo.core.step:TrustRegion")
    node["attrs"]["__class__"] = {"t": "code", "id": 99, "what": "class os:_wrap_close"}


CRAFTS: dict[str, Callable[[dict, dict, Path], None]] = {
    "an_array_of_pickled_objects": pickled_array,
    "a_class_that_runs_a_command": class_named("subprocess:Popen", {"args": "touch ran"}),
    "a_function_as_a_class": class_named("os:system", {}),
    "a_class_of_another_package": class_named("numpy:ndarray", {}),
    "code_it_names": code_named,
    "a_bit_generator_it_names": generator_named,
    "an_attribute_that_is_not_data": dunder_attribute,
}
"""Checkpoints of this format, valid but for what they hold: a pickle where an array is, JSON
naming classes or code to make or call."""


@pytest.mark.parametrize("craft", CRAFTS)
def test_a_crafted_checkpoint_of_this_format_runs_nothing_and_is_refused(
    tmp_path: Path, craft: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    cut = interrupted(tmp_path, "cut", 2)
    monkeypatch.chdir(tmp_path)  # where "touch ran" would make its file
    marker = tmp_path / "ran"
    path = cut / CHECKPOINT_FILE
    data = path.read_bytes()
    iteration, messages = struct.unpack_from("<qq", data, len(b"hrl_trpo checkpoint 2\n"))
    with zipfile.ZipFile(io.BytesIO(data[len(b"hrl_trpo checkpoint 2\n") + 20 :])) as z:
        state = json.loads(z.read("state.json"))
        members = {n: z.read(n) for n in z.namelist() if n != "state.json"}
    CRAFTS[craft](state, members, marker)
    path.write_bytes(with_crc(archive(state, members), iteration, messages))
    before = files_in(cut)
    with pytest.raises(UserError) as refused:
        run(make_cfg(*TINY, "resume=true"), cut, progress=False)
    assert not marker.exists(), "the checkpoint ran a command"
    message = str(refused.value)
    assert message.startswith(f"resume=true: {path}: ") and "\n" not in message, message
    assert files_in(cut) == before


def test_a_pickle_where_a_checkpoint_of_this_format_is_runs_nothing(tmp_path: Path) -> None:
    """The pickle as the payload of a file of this format, its CRC right, or as the whole
    file: not a checkpoint, never unpickled."""
    marker = tmp_path / "ran"
    evil = pickle.dumps(RunsAShellCommand(marker))
    for data in (with_crc(evil, 1, 10), evil, b"PK\x03\x04" + evil):
        (tmp_path / CHECKPOINT_FILE).write_bytes(data)
        with pytest.raises(CheckpointError, match=f"{CHECKPOINT_FILE}: not a checkpoint"):
            load(tmp_path)
        assert inspect_run(tmp_path).kind in ("new", "damaged")
    assert not marker.exists()


def test_a_pickle_checkpoint_beside_no_log_is_refused_not_deleted(tmp_path: Path) -> None:
    """A run directory holding only a ``checkpoint.pkl`` (its log gone, or never written):
    resume=true refuses it in one line and leaves it, rather than starting over without it."""
    directory = tmp_path / "r"
    directory.mkdir()
    legacy = directory / "checkpoint.pkl"
    legacy.write_bytes(pickle_checkpoint(pickle.dumps({"theta": [0.0]})))
    with pytest.raises(UserError) as refused:
        run(make_cfg(*TINY, "resume=true"), directory, progress=False)
    assert str(legacy) in str(refused.value) and "\n" not in str(refused.value)
    assert legacy.is_file() and not (directory / "metrics.mcap").exists()
