"""``logs.recorder.GroupProgress``: a seed group's one progress line, at most every interval,
with iterations done of all, runs finished and the time that remains at this process's pace."""

from __future__ import annotations

import logging

import pytest

from hrl_trpo.logs import recorder
from hrl_trpo.logs.recorder import GroupProgress


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


@pytest.fixture
def clock(monkeypatch: pytest.MonkeyPatch) -> Clock:
    c = Clock()
    monkeypatch.setattr(recorder.time, "perf_counter", c)
    return c


def lines(caplog: pytest.LogCaptureFixture) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.name == "hrl_trpo"]


def test_a_line_at_most_every_interval_with_counts_and_what_remains(
    clock: Clock, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.INFO, logger="hrl_trpo")
    group = GroupProgress("group 0", totals=[10, 10], done=[0, 0], interval=5.0)
    clock.now += 4.0
    group.tick(0, 0)  # 4 s: before the first interval, nothing
    assert lines(caplog) == []
    clock.now += 1.0
    group.tick(1, 0)  # 5 s: 2 of 20 iterations at 0.4/s, 18 remain: 45 s
    clock.now += 1.0
    group.tick(0, 1)  # 6 s: within the interval of the last line
    clock.now += 14.0
    group.tick(0, 9)  # 20 s: run 0 finished, 11 of 20 done at 0.55/s: 9 left, 16 s
    assert lines(caplog) == [
        "group 0: 2/20 iterations, 0/2 runs finished, 5s, about 45s remain",
        "group 0: 11/20 iterations, 1/2 runs finished, 20s, about 16s remain",
    ]


def test_a_resumed_group_counts_its_pace_from_its_own_start(
    clock: Clock, caplog: pytest.LogCaptureFixture
) -> None:
    """Two runs resumed at iteration 50 of 100: one more iteration in 10 s is this process's
    pace, so the 99 left take about 990 s (not the 10 s a pace counted from iteration 0 gives)."""
    caplog.set_level(logging.INFO, logger="hrl_trpo")
    group = GroupProgress("group 3", totals=[100, 100], done=[50, 50], interval=1.0)
    clock.now += 10.0
    group.tick(0, 50)
    assert lines(caplog) == [
        "group 3: 101/200 iterations, 0/2 runs finished, 10s, about 990s remain"
    ]
