"""The command line under hostile overrides: keys taken from the schemas, values a user might
mistype. Each command either finishes its run (exit 0) or is refused in one line (exit 2) and
leaves no run directory; never a traceback.

The CLI runs in this process (``hrl_trpo.app.cli.main`` with its ``sys.argv``), not in a
subprocess per example: an interpreter's start-up would cost more than the tiny runs do.
"""

from __future__ import annotations

import dataclasses
import typing
from pathlib import Path

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from hrl_trpo.app.cli import main
from hrl_trpo.config import ALGO_SCHEMAS, Config, EnvConfig, PolicyConfig
from tests.helpers import in_process, tree

pytestmark = pytest.mark.slow  # forty tiny runs through Hydra

TINY = ["iterations=1", "algo.batch_steps=40", "env.max_episode_steps=30"]
"""Set before the fuzzed overrides, which win: a fuzzed key keeps its hostile value."""

HOSTILE = [
    "", "nan", "inf", "-inf", "-1", "0", "-0.0", "1e308", "1e-320", "99999999999999999999",
    "abc", "[1,2]", "[]", "{a: 1}", "null", "true", "False", "1.5", "'quoted'", "\"'\"",
    "'", "\"", "ünïcødé", "???", "${oc.env:HOME}", "${nosuch}", "a=b", "\\", " ",
]  # fmt: skip
"""Values for any key: empty, non-finite, negative, zero, huge, strings, lists, unicode,
quotes, interpolations."""

SIZES = {
    "iterations",
    "batch_steps",
    "batch_episodes",
    "record_steps",
    "outer_steps",
    "sub_buffer",
    "gate_buffer",
    "memory",
    "k",
    "cg_iters",
    "prune_min_updates",
    "epochs",
}
"""Keys whose large valid values only make a run long: they draw the hostile values but the
huge ones, and a small valid size. The keys that size memory or threads (``env.num_envs``,
``policy.hidden_units``, ``algo.options``, ``algo.max_backtracks``, ``torch_threads``) draw
them all: a run is refused past what the machine has."""
HUGE = {"1e308", "99999999999999999999", "inf"}

ENV_IDS = ["FrozenLake-v1", "Taxi-v3", "Blackjack-v1", "nosuchmod:X-v0", "ALE/Pong-v5",
           "CarRacing-v3", "Pendulum-v1", "MountainCar-v0", "CartPole-v1", "Acrobot-v1",
           "PuddleWorld-v0", "FaultyCartPole-v1"]  # fmt: skip
EXTRA = ["+env.kwargs.render_mode=human", "+env.kwargs.render_mode=rgb_array",
         "+env.kwargs.foo=1", "+env.kwargs.p=abc", "+nosuch=1", "+algo.nosuch=1",
         "env.num_envs=3000000", "~seed", "algo.name=knn"]  # fmt: skip


def schema_keys(schema: type, prefix: str = "") -> list[tuple[str, str]]:
    """``(key, leaf name)`` of every scalar field of ``schema`` (its dataclass fields, walked
    into :class:`Config`'s sections), as an override names it."""
    hints = typing.get_type_hints(schema)
    keys = []
    for f in dataclasses.fields(schema):
        if dataclasses.is_dataclass(hints[f.name]) or f.name == "kwargs":
            continue
        keys.append((f"{prefix}{f.name}", f.name))
    return keys


def override(key: str, leaf: str) -> st.SearchStrategy[str]:
    values = [v for v in HOSTILE if leaf not in SIZES or v not in HUGE]
    values += ["2"] if leaf in SIZES else []
    values += ENV_IDS if key == "env.id" else []
    return st.sampled_from(values).map(lambda v: f"{key}={v}")


@st.composite
def command(draw: st.DrawFn) -> list[str]:
    """``algo=<name>`` and up to three fuzzed overrides of that algorithm's, the env's, the
    policy's and the top-level keys (or one of :data:`EXTRA`)."""
    algo = draw(st.sampled_from(sorted(ALGO_SCHEMAS)))
    keys = (
        schema_keys(Config)
        + schema_keys(EnvConfig, "env.")
        + schema_keys(PolicyConfig, "policy.")
        + schema_keys(ALGO_SCHEMAS[algo], "algo.")
    )
    one = st.sampled_from(keys).flatmap(lambda kl: override(*kl))
    fuzzed = draw(st.lists(st.one_of(one, st.sampled_from(EXTRA)), min_size=1, max_size=3))
    tiny = [o for o in TINY if not (algo == "hier_wgppi" and "batch_steps" in o)]
    return [f"algo={algo}", *tiny, *fuzzed]


@settings(
    max_examples=40,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(argv=command())
def test_a_hostile_command_runs_or_is_refused_in_one_line_writing_nothing(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    argv: list[str],
) -> None:
    """Exit 0 and a finished run (its ``done.json``), or exit 2, one ``hrl_trpo: error:`` line
    on stderr and no run directory at all. An exception out of ``main`` (a traceback) fails."""
    run_dir = tmp_path / f"run_{abs(hash(tuple(argv)))}"
    if run_dir.exists():  # hypothesis replays an example: its first run is there
        return
    monkeypatch.chdir(tmp_path)  # a refusal that writes into the working directory shows
    before = tree(tmp_path)
    status, _, err = in_process(main, "hrl_trpo", [*argv, f"hydra.run.dir={run_dir}"],
                                monkeypatch, capsys)  # fmt: skip
    lines = [line for line in err.splitlines() if line.strip()]
    if status == 0:
        assert (run_dir / "done.json").is_file(), (argv, err)
        event("ran")
        return
    assert status == 2, (argv, status, err)
    assert len(lines) == 1 and lines[0].startswith("hrl_trpo: error: "), (argv, err)
    assert not run_dir.exists(), (argv, sorted(p.name for p in run_dir.rglob("*")))
    assert tree(tmp_path) == before, (argv, "a refusal wrote into the working directory")
    event("refused")
