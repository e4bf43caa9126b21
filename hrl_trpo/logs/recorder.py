"""Per-iteration bookkeeping shared by every algorithm: counters, MCAP records, progress lines."""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from hrl_trpo.envs.sampler import Episodes
from hrl_trpo.logs.mcaplog import RunLog
from hrl_trpo.shared import EPISODE, ITERATION

log = logging.getLogger("hrl_trpo")


@dataclass(frozen=True)
class RunSummary:
    iterations: int
    env_steps: int
    episodes: int
    final_return_mean: float
    wall_time: float
    objective: float = float("nan")  # the config's objective (hrl_trpo.sweeps.objective)

    @property
    def steps_per_second(self) -> float:
        return self.env_steps / self.wall_time if self.wall_time > 0 else float("nan")


class GroupProgress:
    """One progress line for the runs a sweep trains together (a seed group) every ``interval``
    seconds: iterations done of all, runs finished, the time so far and about how long remains
    at the pace so far. Each run's :class:`Recorder` reports its iterations."""

    def __init__(self, label: str, totals: list[int], done: list[int], interval: float) -> None:
        self.label, self.totals, self.done = label, list(totals), list(done)
        self.interval = interval
        self.begun = sum(self.done)  # iterations a resumed run had done before this process
        self.start = time.perf_counter()
        self._last_print = 0.0

    def tick(self, run: int, iteration: int) -> None:
        """Run ``run`` finished ``iteration``; print the line if ``interval`` has passed."""
        self.done[run] = iteration + 1
        wall = time.perf_counter() - self.start
        if wall - self._last_print < self.interval:
            return
        self._last_print = wall
        done, total = sum(self.done), sum(self.totals)
        pace = (done - self.begun) / wall if wall > 0 else 0.0
        left = f"about {(total - done) / pace:.0f}s remain" if pace > 0 else "starting"
        finished = sum(d >= t for d, t in zip(self.done, self.totals, strict=True))
        log.info(
            "%s: %d/%d iterations, %d/%d runs finished, %.0fs, %s",
            self.label, done, total, finished, len(self.totals), wall, left,
        )  # fmt: skip


class Recorder:
    """Turns each iteration's episodes and update metrics into ``/episode`` and ``/iteration``
    records, flushes the log after every iteration and prints progress at most every
    ``progress_interval_s`` seconds (first and last iteration always; never if ``None``)."""

    def __init__(
        self,
        runlog: RunLog,
        iterations: int,
        progress_interval_s: float | None,
        group: tuple[GroupProgress, int] | None = None,
    ) -> None:
        self.runlog, self.iterations = runlog, iterations
        self.interval = progress_interval_s
        self.group = group  # the seed group's progress line and this run's place in it
        self.env_steps = self.episodes = 0
        self.last_return = float("nan")
        self.curve: list[tuple[float, int]] = []  # each iteration's mean return and env steps
        self.start = time.perf_counter()
        self._last_print = -float("inf")

    def record(self, iteration: int, batch: Episodes, metrics: Mapping[str, Any]) -> None:
        returns = batch.returns
        for ret, length, term in zip(returns, batch.lengths, batch.terminated, strict=True):
            self.env_steps += int(length)
            self.episodes += 1
            self.runlog.write(
                EPISODE,
                {
                    "iteration": iteration,
                    "env_steps": self.env_steps,
                    "return": float(ret),
                    "length": int(length),
                    "terminated": bool(term),
                },
            )
        wall = time.perf_counter() - self.start
        self.last_return = float(returns.mean())
        self.curve.append((self.last_return, self.env_steps))
        record = {
            "iteration": iteration,
            "env_steps": self.env_steps,
            "episodes": self.episodes,
            "batch_steps": batch.steps,
            "batch_episodes": len(returns),
            "return_mean": self.last_return,
            "return_std": float(returns.std()),
            "return_min": float(returns.min()),
            "return_max": float(returns.max()),
            **metrics,
            "wall_time": wall,
        }
        self.runlog.write(ITERATION, record)
        self.runlog.flush()
        self._progress(iteration, record, wall)
        if self.group is not None:
            self.group[0].tick(self.group[1], iteration)

    def _progress(self, iteration: int, rec: Mapping[str, Any], wall: float) -> None:
        last = iteration == self.iterations - 1
        if self.interval is None or not (
            iteration == 0 or last or wall - self._last_print >= self.interval
        ):
            return
        self._last_print = wall
        log.info(
            "iter %d/%d  steps %d  return %.1f ± %.1f  kl %.2g  %s  %.0f steps/s",
            iteration + 1,
            self.iterations,
            rec["env_steps"],
            rec["return_mean"],
            rec["return_std"],
            rec.get("kl", np.nan),
            "accepted" if rec.get("accepted") else rec.get("step_status", "-"),
            rec["env_steps"] / wall if wall > 0 else np.nan,
        )

    def state(self) -> dict[str, Any]:
        """The counters a checkpoint keeps (the wall time as time spent so far)."""
        elapsed = time.perf_counter() - self.start
        return {"env_steps": self.env_steps, "episodes": self.episodes,
                "last_return": self.last_return, "curve": list(self.curve),
                "elapsed": elapsed}  # fmt: skip

    def restore(self, state: dict[str, Any]) -> None:
        """Continue from :meth:`state`: the wall time goes on from the time spent then."""
        self.env_steps, self.episodes = state["env_steps"], state["episodes"]
        self.last_return, self.curve = state["last_return"], list(state["curve"])
        self.start = time.perf_counter() - state["elapsed"]

    def summary(self, iterations: int, objective: float = float("nan")) -> RunSummary:
        return RunSummary(
            iterations,
            self.env_steps,
            self.episodes,
            self.last_return,
            time.perf_counter() - self.start,
            objective,
        )
