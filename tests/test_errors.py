"""Hydra's flags anywhere on the command line, and one-line errors for conflicting modes."""

from __future__ import annotations

import pytest

from hrl_trpo.errors import flags_first


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (
            ["algo=wgppi", "env=cartpole", "-m", "seed=range(50)"],
            ["-m", "algo=wgppi", "env=cartpole", "seed=range(50)"],
        ),
        (["algo=knn", "--cfg", "job", "seed=1"], ["--cfg", "job", "algo=knn", "seed=1"]),
        (["seed=1", "-c", "hydra", "--resolve"], ["-c", "hydra", "--resolve", "seed=1"]),
        (["seed=1", "--info"], ["--info", "seed=1"]),
        (["seed=1", "--info", "defaults", "x=2"], ["--info", "defaults", "seed=1", "x=2"]),
        (["seed=1", "--info", "x=2"], ["--info", "seed=1", "x=2"]),
        (["-cn", "report", "a=1", "-p", "algo"], ["-cn", "report", "-p", "algo", "a=1"]),
        (["a=1", "--nonsense", "b=2"], ["--nonsense", "a=1", "b=2"]),
        (["-m"], ["-m"]),
        ([], []),
    ],
)
def test_flags_move_before_the_overrides_with_their_values(argv, expected) -> None:
    assert flags_first(argv) == expected


def test_override_order_is_kept() -> None:
    """Later overrides win in Hydra, so their relative order must not change."""
    argv = ["seed=1", "-m", "seed=2", "algo=knn", "seed=3"]
    assert [a for a in flags_first(argv) if a != "-m"] == ["seed=1", "seed=2", "algo=knn", "seed=3"]
