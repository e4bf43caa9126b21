"""Whole episodes (Alg. 1, step 2) for one run or several sharing one vector env: the
:class:`Sampler`, its one bookkeeping of episode starts, ends, faults, pauses and quotas, and
its two ways to step the sub-envs (Python, or a compiled loop)."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np

from hrl_trpo.core.hier_policy import StackedOptionActors
from hrl_trpo.core.policies import (
    Actor,
    BatchActor,
    GumbelActor,
    OneByOne,
    SingleEnv,
    StackedGumbelActors,
)
from hrl_trpo.envs.vector import GymVector, VectorEnv
from hrl_trpo.shared import Episodes, concat_episodes

VALUE_LIMIT = 1e100
"""Largest magnitude a reward or observation may have: beyond it, the returns, the gradient's
products and the squares in variances and KL terms come too near float64's overflow."""


def first_bad(values: np.ndarray) -> tuple[int, float] | None:
    """The first row (leading axis) of ``values`` holding a value that is not finite or is
    beyond :data:`VALUE_LIMIT`, and its first such value; ``None`` if there is none."""
    if not values.size or np.abs(values).max() <= VALUE_LIMIT:  # NaN's max is NaN: not <=
        return None
    bad = ~(np.abs(values) <= VALUE_LIMIT)
    row = int(np.flatnonzero(bad.reshape(len(values), -1).any(axis=1))[0])
    return row, float(values[bad][0])


def fault(episode: Episodes) -> str | None:
    """Why an episode cannot be learned from: its first non-finite or overflowing (beyond
    :data:`VALUE_LIMIT`) reward or observation, or ``None`` if it has none."""
    for name, values in (("reward", episode.rewards), ("observation", episode.obs)):
        if (found := first_bad(values)) is not None:
            return f"{name} {found[1]!r} at step {found[0]}"
    return None


def sample_episodes(env: gym.Env, act: Actor, min_steps: int) -> Episodes:
    """Whole episodes of ``env`` played with the one-state actor ``act`` until their good ones
    (no :func:`fault`) hold at least ``min_steps`` steps, as one batch: a :class:`Sampler` on
    one env. No episode is cut at the batch edge; a time-limit truncation ends an episode like
    a terminal state (SPEC 1). Seed ``env`` once with ``env.reset(seed=...)`` before the first
    call."""
    sampler = Sampler(GymVector([env]), [SingleEnv(act)], min_steps)
    return concat_episodes([episode for _, episode in sampler])


@dataclass
class _Batch:
    """One run's batch in the making: every episode it started (number -> its length once
    finished, 0 before and if faulty), the finished ones not yet yielded, the faulty ones
    (number -> :func:`fault`'s reason) and the paused ones (stopped as unneeded, their sub-envs
    kept as they were: number -> sub-env)."""

    lengths: list[int] = field(default_factory=list)
    finished: dict[int, Episodes] = field(default_factory=dict)
    faulty: dict[int, str] = field(default_factory=dict)
    paused: dict[int, int] = field(default_factory=dict)
    yielded: int = 0


@dataclass(frozen=True)
class Rows:
    """The sub-envs that play the next steps (``idx``) and their runs (``runs``, sorted: run
    ``m``'s rows are ``bounds[m]:bounds[m + 1]``), what a step adds to each run's count
    (``step_counts``) and which runs play several episodes at once (``several``: those may turn
    out unneeded). Kept, the same arrays, while no episode starts, ends or stops."""

    idx: np.ndarray
    runs: np.ndarray
    bounds: np.ndarray
    step_counts: np.ndarray
    several: np.ndarray
    drops: bool
    """Whether any run plays several episodes at once."""


class Tape:
    """What the running episodes have played so far: each sub-env's current observation
    (``obs_now``) and step (``pos``), and its episode's observations, actions and rewards
    (``obs``, ``actions``, ``rewards``, ``(num_envs, steps, ...)``, grown as episodes grow)."""

    def __init__(self, num_envs: int, shape: tuple[int, ...], action_dtype: type | None) -> None:
        self.obs_now = np.zeros((num_envs, *shape))
        self.pos = np.zeros(num_envs, dtype=np.int64)
        self.obs = np.zeros((num_envs, 0, *shape))
        self.rewards = np.zeros((num_envs, 0))
        self.actions = None if action_dtype is None else np.zeros((num_envs, 0), action_dtype)

    def room(self, idx: np.ndarray) -> int:
        """Steps sub-envs ``idx`` may take before the tape is full, at least 1 (it doubles)."""
        longest = int(self.pos[idx].max())
        if longest >= self.rewards.shape[1]:
            self.obs, self.rewards = _longer(self.obs), _longer(self.rewards)
            self.actions = None if self.actions is None else _longer(self.actions)
        return self.rewards.shape[1] - longest

    def fit(self, actions: np.ndarray) -> np.ndarray:
        """The actions' tape, made for ``actions``' shape and dtype on their first step."""
        if self.actions is None:
            shape = (*self.rewards.shape, *actions.shape[1:])
            self.actions = np.zeros(shape, dtype=actions.dtype)
        return self.actions

    def episode(self, i: int, terminated: bool) -> Episodes:
        """Sub-env ``i``'s episode, as long as it has played."""
        n = int(self.pos[i])
        assert self.actions is not None  # an episode has at least one step
        return Episodes(
            obs=self.obs[i, :n].copy(),
            actions=self.actions[i, :n].copy(),
            rewards=self.rewards[i, :n].copy(),
            lengths=np.array([n]),
            terminated=np.array([terminated]),
        )


def _longer(buf: np.ndarray) -> np.ndarray:
    """``buf`` with room for twice as many steps per sub-env (at least 64)."""
    extra = np.zeros((buf.shape[0], max(buf.shape[1], 64), *buf.shape[2:]), dtype=buf.dtype)
    return np.concatenate([buf, extra], axis=1)


Played = tuple[int, np.ndarray, np.ndarray]
"""What a stretch of steps gives: the steps taken, and the last step's terminations and
truncations of the rows (an episode ends only at a stretch's last step)."""


class Sampler:
    """Whole episodes for several runs at once: sub-env ``i`` belongs to run ``owner[i]`` (each
    run's sub-envs contiguous; all of them to run 0 by default), and iterating yields each
    run's episodes as ``(run, episode)`` until they hold at least ``quotas[run]`` steps (an int:
    for every run). A run whose batch is complete waits for the others without playing, so
    each run plays exactly what it plays alone.

    A run's episodes are numbered in the order they start, and its batch is episodes ``0..E-1``
    with ``E`` the first count whose lengths reach its quota: what one env playing them in turn
    gives (with one sub-env, exactly that). Whether episode ``e`` belongs to the batch depends
    only on the lengths of the episodes before it, never on its own, so the batch is unbiased,
    faults or not. An episode that is started while it may still be needed and turns out not
    to be (:meth:`_reconsider`) is paused, its sub-env idle with its state kept: if an episode
    before it then turns out faulty and it is needed after all, it plays on from where it
    stopped; else it is dropped whole, never cut, and the sub-env's next episode starts with a
    reset. Episode ``e`` is yielded once it and every episode before it are finished. An
    episode with a :func:`fault` is yielded but counts as no steps, so the batch plays on in
    its place. :meth:`stop` ends a run at once (the loop does so for a run that fails).

    A run whose ``count_episodes`` entry is true counts episodes instead of steps: its batch is
    its first ``quotas[run]`` good episodes (Alg. 3's M, read literally). It must play on one
    sub-env (then no episode is ever started that the batch may not need).

    Steps are taken in stretches, each up to the next step at which an episode ends or a run
    with several sub-envs reaches its quota, by one of two strategies: Gumbel actors on
    CartPole or Acrobot in one compiled call per stretch (:class:`CompiledSteps`), any others
    in Python (:class:`PythonSteps`); ``fused=False`` plays every step in Python (the
    reference the tests hold the compiled loop to).
    """

    def __init__(
        self,
        venv: VectorEnv,
        acts: Sequence[BatchActor],
        quotas: int | Sequence[int] | np.ndarray,
        owner: np.ndarray | None = None,
        count_episodes: Sequence[bool] | np.ndarray | None = None,
        fused: bool = True,
    ) -> None:
        n_runs = len(acts)
        self.venv = venv
        self.owner = np.zeros(venv.num_envs, np.int64) if owner is None else np.asarray(owner)
        self.quotas = np.array(np.broadcast_to(quotas, (n_runs,)), dtype=np.int64)
        counts = np.zeros(n_runs, bool) if count_episodes is None else count_episodes
        self.counts = np.asarray(counts, dtype=bool)
        if self.counts.any() and (np.bincount(self.owner, minlength=n_runs)[self.counts] > 1).any():
            raise ValueError("a run that counts episodes plays on one sub-env")
        self.per_step = (~self.counts).astype(np.int64)  # what a step adds to a run's count
        self.batches = [_Batch() for _ in acts]
        self.played = np.zeros(n_runs, dtype=np.int64)  # steps (or episodes), none dropped
        self.kept = np.zeros(n_runs, dtype=np.int64)  # steps (or episodes) yielded
        self.running = np.full(venv.num_envs, -1)  # each sub-env's episode number, -1: idle
        self.paused = np.full(venv.num_envs, -1)  # the episode an idle sub-env holds, or -1
        self.steps = _strategy(venv, acts, self.counts, fused)
        self.tape = Tape(venv.num_envs, venv.observation_space.shape, self.steps.action_dtype)
        self._rows: Rows | None = None  # None: re-read who plays
        self._freed: list[int] = []  # sub-envs whose episode ended well since the last stretch
        self._run_numbers = np.arange(n_runs + 1)

    def stop(self, run: int) -> None:
        """Run ``run`` plays no more: its running episodes stay unfinished and unyielded."""
        self.quotas[run] = 0
        self._rows = None

    def __iter__(self) -> Iterator[tuple[int, Episodes]]:
        while (self.kept < self.quotas).any():
            for m, episode, _ in self._stretch():
                yield m, episode

    def stretches(self) -> Iterator[list[tuple[int, Episodes, str | None]]]:
        """The episodes as iterating yields them, each with its :func:`fault` (``None`` for a
        good one), in one list per stretch of steps: all that are ready after a stretch, before
        the next one is played, so a caller can handle together what they trigger (Alg. 4's
        updates). A run stopped (:meth:`stop`) while its list is handled may have later
        episodes in that list: the caller skips them."""
        while (self.kept < self.quotas).any():
            ready = list(self._stretch())
            if ready:
                yield ready

    def _stretch(self) -> Iterator[tuple[int, Episodes, str | None]]:
        """One stretch of steps, then the episodes it made ready, run by run."""
        rows = self._rows = self._start() if self._rows is None else self._restart(self._rows)
        taken, terminated, truncated = self.steps.play(rows, self._limit(rows), self.tape)
        self.played += rows.step_counts * taken
        ended = np.flatnonzero(terminated | truncated)
        faulted = self._finish(rows, ended, terminated)
        if rows.drops:
            full = rows.several[rows.runs] & (self.played[rows.runs] >= self.quotas[rows.runs])
            done = rows.runs[full]
        else:
            done = rows.runs[:0]
        if len(ended) or len(done):  # as Python ints: cheaper than np.unique of so few
            for m in sorted({*rows.runs[ended].tolist(), *done.tolist()}):
                self._settle(rows, m, faulted)
                yield from self._ready(m)

    def _start(self) -> Rows:
        """Start an episode on every free sub-env whose run needs more, and read who plays."""
        running, owner = self.running, self.owner
        running[(running >= 0) & (self.quotas[owner] == 0)] = -1  # stopped runs
        free = (running < 0) & (self.paused < 0)  # a paused episode's sub-env waits for it
        self._freed = []
        for i in np.flatnonzero(free & (self.played[owner] < self.quotas[owner])).tolist():
            self._begin(i)
        idx = np.flatnonzero(running >= 0)
        runs = owner[idx]
        bounds = np.searchsorted(runs, self._run_numbers)
        per_run = bounds[1:] - bounds[:-1]
        several = per_run > 1
        return Rows(idx, runs, bounds, per_run * self.per_step, several, bool(several.any()))

    def _restart(self, rows: Rows) -> Rows:
        """:meth:`_start` after a stretch that only ended good episodes (no fault, pause or
        stop): the same rows if every freed sub-env's run needs more, so each starts again."""
        freed, owner = self._freed, self.owner
        if not freed:
            return rows
        runs = owner[freed]
        if (self.played[runs] >= self.quotas[runs]).any():
            return self._start()
        self._freed = []
        for i in freed:
            self._begin(i)
        return rows

    def _begin(self, i: int) -> None:
        """Start the next episode of sub-env ``i``'s run on it."""
        m = int(self.owner[i])
        b = self.batches[m]
        self.tape.obs_now[i], self.tape.pos[i] = self.venv.reset(i), 0
        self.running[i] = len(b.lengths)
        b.lengths.append(0)
        self.played[m] += self.counts[m]  # an episode counted as it starts

    def _limit(self, rows: Rows) -> int:
        """The most steps the next stretch may take: while the tape has room, and up to the
        step at which a run with several sub-envs reaches its quota (its unneeded episodes are
        paused then)."""
        room = self.tape.room(rows.idx)
        if not rows.drops:
            return room
        m = np.flatnonzero(rows.several)
        due = -((self.played[m] - self.quotas[m]) // rows.step_counts[m])  # ceil
        return min(room, max(int(due.min()), 1))

    def _finish(self, rows: Rows, ended: np.ndarray, terminated: np.ndarray) -> set[int]:
        """Take the episodes that ended on rows ``ended``; returns the runs of the faulty ones
        (paused episodes of theirs may be needed after all)."""
        faulted: set[int] = set()
        for j in ended.tolist():
            i = int(rows.idx[j])
            m, e = int(self.owner[i]), int(self.running[i])
            b, episode = self.batches[m], self.tape.episode(i, bool(terminated[j]))
            b.finished[e] = episode
            why = fault(episode)
            if why is None:
                b.lengths[e] = episode.steps
                self._freed.append(i)
            else:  # it fills no part of the batch: another one is played in its place
                b.faulty[e] = why
                self.played[m] -= 1 if self.counts[m] else episode.steps
                faulted.add(m)
                self._rows = None
            self.running[i] = -1
        return faulted

    def _settle(self, rows: Rows, m: int, faulted: set[int]) -> None:
        """Pause run ``m``'s unneeded episodes once its quota is reached, and resume paused
        ones when one before them turned out faulty."""
        b, quota = self.batches[m], int(self.quotas[m])
        if (self.played[m] >= quota and rows.several[m]) or (b.paused and m in faulted):
            envs = rows.idx[rows.runs == m]
            self.played[m] += self._reconsider(b, envs[self.running[envs] >= 0], quota)
            self._rows = None

    def _ready(self, m: int) -> Iterator[tuple[int, Episodes, str | None]]:
        """Run ``m``'s finished episodes whose predecessors are all yielded, in order, each
        with its fault, while its quota (read at each, :meth:`stop` may set it) is not
        reached."""
        b = self.batches[m]
        while b.yielded in b.finished and self.kept[m] < self.quotas[m]:
            episode = b.finished.pop(b.yielded)
            why = b.faulty.pop(b.yielded, None)
            if why is None:
                self.kept[m] += 1 if self.counts[m] else episode.steps
            b.yielded += 1
            yield m, episode, why

    def _reconsider(self, b: _Batch, envs: np.ndarray, quota: int) -> int:
        """Pause the run's running episodes (on ``envs``) whose predecessors already hold
        ``quota`` steps, and resume its paused ones whose predecessors no longer do (one of
        them turned out faulty), counting unfinished episodes at their length so far. A paused
        episode is not lost: it plays on, from where it stopped, as soon as the batch may need
        it, so the batch is the episodes one env playing them in turn gives, faults or not.
        Returns the change in the run's steps played (of episodes not paused)."""
        running, paused, pos = self.running, self.paused, self.tape.pos
        held = np.fromiter(b.paused.values(), np.int64, len(b.paused))
        current = np.array(b.lengths)
        current[running[envs]] = pos[envs]
        current[paused[held]] = pos[held]
        before = np.cumsum(current) - current
        stop = envs[before[running[envs]] >= quota]
        due = held[before[paused[held]] < quota]
        for e, i in zip(running[stop].tolist(), stop.tolist(), strict=True):
            b.paused[e] = i
        for e in paused[due].tolist():
            del b.paused[e]
        paused[stop], running[stop] = running[stop], -1
        running[due], paused[due] = paused[due], -1
        return int(pos[due].sum() - pos[stop].sum())


class PythonSteps:
    """Steps taken here, one call of every run's actor (:func:`_one_call`) and one of the
    vector env per step; a run alone with one gymnasium sub-env playing calls that env and the
    actor's one-state form (:func:`_one_state`) directly, as fast as one env played in turn."""

    def __init__(self, venv: VectorEnv, call: StepActor, alone: BatchActor | None = None) -> None:
        self.venv, self.call = venv, call
        self.one = _one_state(alone) if alone is not None and isinstance(venv, GymVector) else None

    action_dtype = None
    """The actions' dtype, known once the first actions are drawn."""

    def play(self, rows: Rows, steps: int, tape: Tape) -> Played:
        """Up to ``steps`` steps of ``rows``, recorded on ``tape``; stops after a step that ends
        an episode."""
        if self.one is not None and len(rows.idx) == 1:
            return self._play_one(int(rows.idx[0]), steps, tape)
        idx, runs, bounds = rows.idx, rows.runs, rows.bounds
        for t in range(steps):
            current, p = tape.obs_now[idx], tape.pos[idx]
            actions = self.call(current, runs, bounds)
            obs, reward, terminated, truncated = self.venv.step(idx, actions)
            tape.obs[idx, p], tape.rewards[idx, p] = current, reward
            tape.fit(actions)[idx, p] = actions
            tape.pos[idx], tape.obs_now[idx] = p + 1, obs
            if (terminated | truncated).any():
                return t + 1, terminated, truncated
        return steps, terminated, truncated

    def _play_one(self, i: int, steps: int, tape: Tape) -> Played:
        """Up to ``steps`` steps of sub-env ``i`` alone: its gymnasium env's own step."""
        assert self.one is not None and isinstance(self.venv, GymVector)
        env, obs, p = self.venv.envs[i], tape.obs_now[i].copy(), int(tape.pos[i])
        observed, acted, rewards = tape.obs[i], None, tape.rewards[i]
        for t in range(steps):
            action = self.one(obs)
            if acted is None:
                acted = tape.fit(np.asarray(action)[None])[i]
            observed[p + t], acted[p + t] = obs, action
            obs, reward, term, trunc, _ = env.step(action)
            obs = np.asarray(obs, dtype=np.float64)
            rewards[p + t] = reward
            if term or trunc:
                break
        tape.obs_now[i], tape.pos[i] = obs, p + t + 1
        return t + 1, np.array([term]), np.array([trunc])


def _one_state(act: BatchActor) -> Actor:
    """A batch actor's one-state form: a one-state actor made a batch one (:class:`SingleEnv`)
    is itself again, any other a batch of one (:class:`OneByOne`)."""
    return act.actor if isinstance(act, SingleEnv) else OneByOne(act)


class CompiledSteps:
    """Stretches of steps of Gumbel actors (a linear softmax, stacked: :class:`StackedGumbelActors`)
    on CartPole or Acrobot in one compiled call each (the backend's ``play``,
    :func:`hrl_trpo.envs.kernels.play_steps`), the steps :class:`PythonSteps` takes with the
    same stack, bit for bit; a step when a run's noise block is used up is taken there (it
    draws the next block)."""

    action_dtype = np.intp  # argmax's

    def __init__(self, venv: VectorEnv, stack: StackedGumbelActors) -> None:
        self.venv, self.stack, self.python = venv, stack, PythonSteps(venv, stack)

    def play(self, rows: Rows, steps: int, tape: Tape) -> Played:
        """As :meth:`PythonSteps.play`."""
        steps = min(steps, self.stack.steps_left(rows.runs, rows.bounds))
        if not steps:
            return self.python.play(rows, 1, tape)
        records = (tape.obs_now, tape.pos, tape.obs, tape.actions, tape.rewards)
        return self.venv.play(rows.idx, rows.runs, self.stack, steps, records)


def _strategy(
    venv: VectorEnv, acts: Sequence[BatchActor], counts: np.ndarray, fused: bool
) -> PythonSteps | CompiledSteps:
    """How the runs' steps are taken: compiled when the backend can play the runs' actors in
    its compiled loop (the ``play`` of :class:`hrl_trpo.envs.vector.CartPoleVector` and
    ``AcrobotVector``: Gumbel actors of one shape, every run counting steps), else in Python."""
    call = _one_call(acts)
    if fused and getattr(venv, "play_kind", None) is not None and not counts.any():
        stack = call if isinstance(call, StackedGumbelActors) else None
        if stack is None and len(acts) == 1:
            stack = StackedGumbelActors.of(acts)
        if stack is not None:
            return CompiledSteps(venv, stack)
    return PythonSteps(venv, call, acts[0] if len(acts) == 1 else None)


StepActor = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
"""``(obs, runs, bounds) -> actions`` for the rows of every playing run at once."""


def _one_call(acts: Sequence[BatchActor]) -> StepActor:
    """Every run's actor as one call a step. A run alone is its own actor. The actors of each
    kind that stacks (:class:`StackedGumbelActors`, :class:`StackedOptionActors`) are their
    stack; the others are called in turn, each on its own rows. A group of several algorithms
    has several kinds: one call per kind."""
    if len(acts) == 1:
        act = acts[0]
        return lambda obs, runs, bounds: np.asarray(act(obs))
    kinds: dict[object, list[int]] = {}
    for r, act in enumerate(acts):
        kinds.setdefault(_kind(act), []).append(r)
    parts: list[tuple[list[int], StepActor]] = []
    in_turn: list[int] = []
    for members in kinds.values():
        kind = [acts[r] for r in members]
        stack = (
            (StackedGumbelActors.of(kind) or StackedOptionActors.of(kind))
            if len(kind) > 1
            else None
        )
        if stack is None:
            in_turn += members
        else:
            parts.append((members, stack))
    if in_turn:
        in_turn.sort()
        parts.append((in_turn, _InTurn([acts[r] for r in in_turn])))
    return parts[0][1] if len(parts) == 1 else _Parts(parts, len(acts))


def _kind(act: BatchActor) -> object:
    """Actors of one kind may stack: Gumbel actors of one shape, or one class of actor."""
    inner = act.actor if isinstance(act, SingleEnv) else act
    if isinstance(inner, GumbelActor):
        return GumbelActor, inner.w.shape, inner.block
    return type(inner)


@dataclass(frozen=True)
class _InTurn:
    """Each run's actor on its own rows, one after another."""

    acts: Sequence[BatchActor]

    def __call__(self, obs: np.ndarray, runs: np.ndarray, bounds: np.ndarray) -> np.ndarray:
        return np.concatenate(
            [
                np.asarray(act(obs[bounds[m] : bounds[m + 1]]))
                for m, act in enumerate(self.acts)
                if bounds[m] < bounds[m + 1]
            ]
        )


class _Parts:
    """Runs' actions from one call per part of the runs (each part's runs numbered ``0..`` in
    its call); the rows each part gets are kept while the same ``runs`` array comes again."""

    def __init__(self, parts: Sequence[tuple[Sequence[int], StepActor]], n_runs: int) -> None:
        self.parts = [(np.asarray(members), call) for members, call in parts]
        self.part_of, self.local = np.empty(n_runs, np.int64), np.empty(n_runs, np.int64)
        for p, (members, _) in enumerate(self.parts):
            self.part_of[members], self.local[members] = p, np.arange(len(members))
        self._runs: np.ndarray | None = None
        self._split: list[tuple[np.ndarray, StepActor, np.ndarray, np.ndarray]] = []

    def __call__(self, obs: np.ndarray, runs: np.ndarray, bounds: np.ndarray) -> np.ndarray:
        if runs is not self._runs:  # the sampler passes the same array while no env changes
            self._runs, counts, which = runs, np.diff(bounds), self.part_of[runs]
            self._split = []
            for p, (members, call) in enumerate(self.parts):
                rows = np.flatnonzero(which == p)
                if len(rows):
                    local_bounds = np.concatenate([[0], np.cumsum(counts[members])])
                    self._split.append((rows, call, self.local[runs[rows]], local_bounds))
        out = None
        for rows, call, local_runs, local_bounds in self._split:
            actions = call(obs[rows], local_runs, local_bounds)
            if out is None:
                out = np.empty((len(obs), *actions.shape[1:]), actions.dtype)
            out[rows] = actions
        assert out is not None  # the sampler calls with at least one playing run
        return out
