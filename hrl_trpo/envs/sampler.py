"""Single-path sampling of whole episodes (Alg. 1, step 2), one env or many stepped together."""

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
from hrl_trpo.shared import Episodes
from hrl_trpo.shared import concat_episodes as concat_episodes  # its home now; kept importable

VALUE_LIMIT = 1e100
"""Largest magnitude a reward or observation may have: beyond it, the returns, the gradient's
products and the squares in variances and KL terms come too near float64's overflow."""


def fault(episode: Episodes) -> str | None:
    """Why an episode cannot be learned from: its first non-finite or overflowing (beyond
    :data:`VALUE_LIMIT`) reward or observation, or ``None`` if it has none."""
    for name, values in (("reward", episode.rewards), ("observation", episode.obs)):
        if not values.size or np.abs(values).max() <= VALUE_LIMIT:  # NaN's max is NaN: False
            continue
        bad = ~(np.abs(values) <= VALUE_LIMIT)
        flat = np.flatnonzero(bad.reshape(len(values), -1).any(axis=1))[0]
        value = values[flat] if values.ndim == 1 else values[flat][bad[flat]][0]
        return f"{name} {float(value)!r} at step {int(flat)}"
    return None


def sample_episodes(env: gym.Env, act: Actor, min_steps: int) -> Episodes:
    """Play whole episodes with ``act`` until they hold at least ``min_steps`` steps.

    No episode is cut at the batch edge; a time-limit truncation ends an episode like a terminal
    state (SPEC 1). Seed ``env`` once with ``env.reset(seed=...)`` before the first call.
    """
    obs_buf: list[np.ndarray] = []
    act_buf: list[np.ndarray] = []
    rew_buf: list[float] = []
    lengths: list[int] = []
    terminated: list[bool] = []
    while len(rew_buf) < min_steps:
        obs, _ = env.reset()
        n = 0
        while True:
            obs = np.asarray(obs, dtype=np.float64)
            action = act(obs)
            obs_buf.append(obs)
            act_buf.append(action)
            obs, reward, term, trunc, _ = env.step(action)
            rew_buf.append(float(reward))
            n += 1
            if term or trunc:
                break
        lengths.append(n)
        terminated.append(bool(term))
    return Episodes(
        obs=np.stack(obs_buf),
        actions=np.stack(act_buf),
        rewards=np.asarray(rew_buf),
        lengths=np.asarray(lengths, dtype=np.int64),
        terminated=np.asarray(terminated),
    )


def play_episodes(
    venv: VectorEnv, act: BatchActor, min_steps: int, episodes: bool = False
) -> Iterator[Episodes]:
    """Whole episodes until they hold at least ``min_steps`` steps (with ``episodes``: until
    there are ``min_steps`` of them), yielded one by one: one gymnasium env plays them in turn
    (:func:`sample_episodes`, the fastest for one), several sub-envs together
    (:func:`play_together`, which gives the same batch for one). An episode with a
    :func:`fault` is yielded too but does not count: another is played in its place."""
    if isinstance(venv, GymVector) and venv.num_envs == 1:
        return _play_in_turn(venv.envs[0], OneByOne(act), min_steps, episodes)
    return play_together(venv, act, min_steps, episodes)


def _play_in_turn(
    env: gym.Env, act: Actor, min_steps: int, episodes: bool = False
) -> Iterator[Episodes]:
    done = 0
    while done < min_steps:
        episode = sample_episodes(env, act, 1)
        if fault(episode) is None:
            done += 1 if episodes else episode.steps
        yield episode


def play_together(
    venv: VectorEnv, act: BatchActor, min_steps: int, episodes: bool = False
) -> Iterator[Episodes]:
    """Whole episodes on all of ``venv``'s sub-envs for one run: :func:`play_group` with one
    member."""
    owner = np.zeros(venv.num_envs, dtype=np.int64)
    counts = np.array([episodes])
    return (episode for _, episode in play_group(venv, [act], owner, min_steps, counts))


@dataclass
class _Batch:
    """One run's batch in the making: every episode it started (number -> its length once
    finished, 0 before and if faulty), the finished ones not yet yielded, and the paused ones
    (stopped as unneeded, their sub-envs kept as they were: number -> sub-env)."""

    lengths: list[int] = field(default_factory=list)
    finished: dict[int, Episodes] = field(default_factory=dict)
    faulty: set[int] = field(default_factory=set)
    paused: dict[int, int] = field(default_factory=dict)
    yielded: int = 0


def play_group(
    venv: VectorEnv,
    acts: Sequence[BatchActor],
    owner: np.ndarray,
    min_steps: int | np.ndarray,
    episodes: np.ndarray | None = None,
    fused: bool = True,
) -> Iterator[tuple[int, Episodes]]:
    """Whole episodes for several runs at once: sub-env ``i`` belongs to run ``owner[i]`` (each
    run's sub-envs contiguous), every step calls each run's actor on its own sub-envs (one call
    for all when they stack, :func:`_one_call`) and steps all sub-envs together, and
    each run's episodes are yielded as ``(run, episode)`` until they hold at least ``min_steps``
    steps. A run whose batch is complete waits for the others without playing, so each run
    plays exactly what it plays alone.

    A run's episodes are numbered in the order they start, and its batch is episodes ``0..E-1``
    with ``E`` the first count whose lengths reach ``min_steps``: what one env playing them in
    turn gives (with one sub-env, exactly that). Whether episode ``e`` belongs to the batch
    depends only on the lengths of the episodes before it, never on its own, so the batch is
    unbiased, faults or not. An episode that is started while it may still be needed and turns
    out not to be (:func:`_reconsider`) is paused, its sub-env idle with its state kept: if an
    episode before it then turns out faulty and it is needed after all, it plays on from where
    it stopped; else it is dropped whole, never cut, and the sub-env's next episode starts with
    a reset. Episode ``e`` is yielded once it and every episode before it are finished. An
    episode with a :func:`fault` is yielded but counts as no steps, so the batch plays on in
    its place. ``min_steps`` may differ per run: an int64 array is read at
    every step, so setting a run's entry to 0 stops it at once (the loop does so for a run that
    fails), its running episodes unfinished and unyielded.

    A run whose ``episodes`` entry is true counts episodes instead of steps: its batch is its
    first ``min_steps`` good episodes (Alg. 3's M, read literally). It must play on one sub-env
    (then no episode is ever started that the batch may not need).

    Gumbel actors on CartPole or Acrobot play stretches of steps in one compiled call
    (:func:`_compiled_actors`), the same steps bit for bit; ``fused=False`` plays every step
    here (the reference the tests hold the compiled loop to).
    """
    n_envs, shape, n_runs = venv.num_envs, venv.observation_space.shape, len(acts)
    if not isinstance(min_steps, np.ndarray):
        min_steps = np.full(n_runs, min_steps, dtype=np.int64)
    counts = np.zeros(n_runs, dtype=bool) if episodes is None else np.asarray(episodes, bool)
    if counts.any() and (np.bincount(owner, minlength=n_runs)[counts] > 1).any():
        raise ValueError("a run that counts episodes plays on one sub-env")
    per_step = (~counts).astype(np.int64)  # what a step adds to a run's count: 1, or 0
    batches = [_Batch() for _ in acts]
    played = np.zeros(n_runs, dtype=np.int64)  # steps (or episodes) of episodes not dropped
    kept = np.zeros(n_runs, dtype=np.int64)  # steps (or episodes) yielded
    together = _one_call(acts)
    compiled = _compiled_actors(venv, acts, together, counts) if fused else None
    obs_now = np.zeros((n_envs, *shape))
    obs_buf, act_buf, rew_buf = np.zeros((n_envs, 0, *shape)), None, np.zeros((n_envs, 0))
    if compiled is not None:
        together, act_buf = compiled, np.zeros((n_envs, 0), dtype=np.intp)  # argmax's dtype
    pos = np.zeros(n_envs, dtype=np.int64)  # steps of the episode running in each sub-env
    running = np.full(n_envs, -1)  # its number in its run, -1 when the sub-env is idle
    paused = np.full(n_envs, -1)  # the number of the episode an idle sub-env holds paused, or -1
    changed = True  # sub-envs started, ended or stopped, or the caller ran: re-read who plays
    run_numbers = np.arange(n_runs + 1)
    while (kept < min_steps).any():
        if changed:  # else the sub-envs that play and their runs are the last step's
            running[(running >= 0) & (min_steps[owner] == 0)] = -1  # stopped runs
            free = (running < 0) & (paused < 0)  # a paused episode's sub-env waits for it
            for i in np.flatnonzero(free & (played[owner] < min_steps[owner])):
                b = batches[owner[i]]
                obs_now[i], running[i], pos[i] = venv.reset(int(i)), len(b.lengths), 0
                b.lengths.append(0)
                played[owner[i]] += counts[owner[i]]  # an episode counted as it starts
            idx = np.flatnonzero(running >= 0)
            runs = owner[idx]
            bounds = np.searchsorted(runs, run_numbers)
            per_run = bounds[1:] - bounds[:-1]
            step_counts = per_run * per_step
            several = per_run > 1  # runs with episodes that may turn out unneeded
            may_drop = several.any()
            changed = False
        steps = 0
        if compiled is not None:
            longest = int(pos[idx].max())
            if longest >= rew_buf.shape[1]:  # longer episodes than any so far: double
                obs_buf, act_buf, rew_buf = (_longer(b) for b in (obs_buf, act_buf, rew_buf))
            quota = several if may_drop else None
            room = rew_buf.shape[1] - longest
            steps = _stretch(compiled, runs, bounds, room, played, min_steps, quota, step_counts)
        if steps:  # several steps in one compiled call, exactly as the steps below take them
            bufs = (obs_buf, act_buf, rew_buf)
            taken, terminated, truncated = venv.play(idx, runs, compiled, steps, obs_now, pos, bufs)
            played += step_counts * taken
        else:
            current = obs_now[idx]
            actions = together(current, runs, bounds)
            if act_buf is None:
                act_buf = np.zeros((n_envs, 0, *actions.shape[1:]), dtype=actions.dtype)
            t = pos[idx]
            if t.max() >= rew_buf.shape[1]:  # longer episodes than any so far: double the buffers
                obs_buf, act_buf, rew_buf = (_longer(b) for b in (obs_buf, act_buf, rew_buf))
            obs, reward, terminated, truncated = venv.step(idx, actions)
            obs_buf[idx, t], act_buf[idx, t], rew_buf[idx, t] = current, actions, reward
            pos[idx] = t + 1
            obs_now[idx] = obs
            played += step_counts
        ended = np.flatnonzero(terminated | truncated)
        faulted: set[int] = set()  # runs with an episode found faulty: paused ones may be due
        for j in ended:
            i, n = idx[j], int(pos[idx[j]])
            b, e = batches[owner[i]], int(running[i])
            episode = Episodes(
                obs=obs_buf[i, :n].copy(),
                actions=act_buf[i, :n].copy(),
                rewards=rew_buf[i, :n].copy(),
                lengths=np.array([n]),
                terminated=np.array([bool(terminated[j])]),
            )
            b.finished[e] = episode
            if fault(episode) is None:
                b.lengths[e] = n
            else:  # it fills no part of the batch: another one is played in its place
                b.lengths[e] = 0
                b.faulty.add(e)
                played[owner[i]] -= 1 if counts[owner[i]] else n
                faulted.add(int(owner[i]))
            running[i] = -1
            changed = True
        full = runs[several[runs] & (played[runs] >= min_steps[runs])] if may_drop else runs[:0]
        # the few runs whose episodes ended, as Python ints: cheaper than np.unique of so few
        for m in sorted({*runs[ended].tolist(), *full.tolist()}) if len(ended) or len(full) else ():
            b, quota = batches[m], int(min_steps[m])
            if (played[m] >= quota and several[m]) or (b.paused and m in faulted):
                envs = idx[runs == m]
                played[m] += _reconsider(b, envs[running[envs] >= 0], running, paused, pos, quota)
                changed = True
            while b.yielded in b.finished and kept[m] < min_steps[m]:  # read live
                episode = b.finished.pop(b.yielded)
                good = b.yielded not in b.faulty
                kept[m] += (1 if counts[m] else episode.steps) if good else 0
                b.yielded += 1
                changed = True  # the caller may stop a run (min_steps[m] = 0)
                yield int(m), episode


def _compiled_actors(
    venv: VectorEnv, acts: Sequence[BatchActor], together: StepActor, counts: np.ndarray
) -> StackedGumbelActors | None:
    """The runs' actors as one stack when the backend can play them in its compiled loop
    (the ``play`` of :class:`hrl_trpo.envs.vector.CartPoleVector` and ``AcrobotVector``):
    Gumbel actors (a linear softmax) on CartPole or Acrobot, every run counting steps.
    ``None`` otherwise."""
    if getattr(venv, "play_kind", None) is None or counts.any():
        return None
    if isinstance(together, StackedGumbelActors):
        return together
    return StackedGumbelActors.of(acts) if len(acts) == 1 else None


def _stretch(
    actor: StackedGumbelActors,
    runs: np.ndarray,
    bounds: np.ndarray,
    room: int,
    played: np.ndarray,
    min_steps: np.ndarray,
    several: np.ndarray | None,
    step_counts: np.ndarray,
) -> int:
    """How many steps the compiled loop may take before the sampler must look again (it stops
    itself after a step that ends an episode): while every run's noise block lasts, the buffers
    have room, and up to the step at which a run with several sub-envs reaches its quota (the
    sampler then drops its unneeded episodes; ``several``: those runs, ``None`` if there are
    none). 0: the next step is the sampler's own."""
    steps = min(actor.steps_left(runs, bounds), room)
    if steps and several is not None:
        m = np.flatnonzero(several)
        due = -((played[m] - min_steps[m]) // step_counts[m])  # steps until the quota: ceil
        steps = min(steps, max(int(due.min()), 1))
    return steps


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


def _reconsider(
    b: _Batch,
    envs: np.ndarray,
    running: np.ndarray,
    paused: np.ndarray,
    pos: np.ndarray,
    min_steps: int,
) -> int:
    """Pause the run's running episodes (on ``envs``) whose predecessors already hold
    ``min_steps`` steps, and resume its paused ones whose predecessors no longer do (one of them
    turned out faulty), counting unfinished episodes at their length so far. A paused episode is
    not lost: it plays on, from where it stopped, as soon as the batch may need it, so the batch
    is the episodes one env playing them in turn gives, faults or not. Returns the change in the
    run's steps played (of episodes not paused)."""
    held = np.fromiter(b.paused.values(), np.int64, len(b.paused))
    current = np.array(b.lengths)
    current[running[envs]] = pos[envs]
    current[paused[held]] = pos[held]
    before = np.cumsum(current) - current
    stop = envs[before[running[envs]] >= min_steps]
    due = held[before[paused[held]] < min_steps]
    for e, i in zip(running[stop].tolist(), stop.tolist(), strict=True):
        b.paused[e] = i
    for e in paused[due].tolist():
        del b.paused[e]
    paused[stop], running[stop] = running[stop], -1
    running[due], paused[due] = paused[due], -1
    return int(pos[due].sum() - pos[stop].sum())


def _longer(buf: np.ndarray) -> np.ndarray:
    """``buf`` with room for twice as many steps per sub-env (at least 64)."""
    extra = np.zeros((buf.shape[0], max(buf.shape[1], 64), *buf.shape[2:]), dtype=buf.dtype)
    return np.concatenate([buf, extra], axis=1)
