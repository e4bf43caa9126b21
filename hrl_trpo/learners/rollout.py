"""PPO on fixed-length rollouts, the loop Stable-Baselines3 runs (``algo=ppo_rollout``, beyond
the thesis: our PPO's external anchor). Each iteration plays ``n_steps`` steps of every
sub-env of a :class:`hrl_trpo.envs.vector.VectorEnv`, restarting a sub-env whose episode ends
(so episodes run across iterations), then takes ``epochs`` of minibatch Adam steps on the
clipped objective with a value loss (:func:`hrl_trpo.core.rollout.ppo_loss`).

It is not a :class:`hrl_trpo.learners.base.Learner`: that loop plays whole episodes and hands
them over as a batch, while here a batch is a ``(n_steps, envs)`` stretch that cuts episodes,
whose value bootstraps their ends. Its records are the runs' ``/episode`` and ``/iteration``
(:func:`train`); an iteration's ``return_mean`` is the mean return of the last
:data:`RETURN_WINDOW` episodes finished so far (sb3's ``ep_rew_mean``).
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from hrl_trpo.config import PPORolloutConfig
from hrl_trpo.core.rollout import (
    LOSS_TERMS,
    ActorCritic,
    Normaliser,
    act,
    gae,
    ppo_loss,
    scheduled,
)
from hrl_trpo.envs.sampler import first_bad
from hrl_trpo.envs.vector import VectorEnv, make_vector_env
from hrl_trpo.lazy import lazy_torch
from hrl_trpo.shared import EPISODE, ITERATION, EnvSettings, RunFault, UserError

torch = lazy_torch()

RETURN_WINDOW = 100
"""Episodes in an iteration's ``return_mean``: sb3's ``stats_window_size``."""

ADAM_EPS = 1e-5
"""The Adam epsilon of sb3's ``ActorCriticPolicy``."""

Write = Callable[[str, dict[str, Any]], None]
"""Where records go: ``(topic, record)``, e.g. :meth:`hrl_trpo.logs.mcaplog.RunLog.write`."""


@dataclass
class Rollout:
    """One iteration's ``(n_steps, envs)`` stretch: what the minibatches are drawn from, and
    the (normalised, bootstrapped) rewards, values and episode starts GAE took."""

    obs: np.ndarray
    actions: np.ndarray
    log_probs: np.ndarray
    advantages: np.ndarray
    returns: np.ndarray
    rewards: np.ndarray
    values: np.ndarray
    starts: np.ndarray


@dataclass
class Finished:
    """The episodes that ended, in order: the run's env steps when each ended, its return
    (undiscounted, of the raw rewards), length and whether it terminated (else truncated)."""

    env_steps: list[int] = field(default_factory=list)
    returns: list[float] = field(default_factory=list)
    lengths: list[int] = field(default_factory=list)
    terminated: list[bool] = field(default_factory=list)


def sample(log_probs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One action per row of ``log_probs`` by inverse CDF: ``u ~ U(0, 1)``, the first action
    whose cumulative probability exceeds ``u`` (times the row's total, against rounding)."""
    cdf = np.cumsum(np.exp(log_probs.astype(np.float64)), axis=1)
    u = rng.random(len(cdf))[:, None] * cdf[:, -1:]
    return np.minimum((cdf <= u).sum(axis=1), cdf.shape[1] - 1)


def check_action_space(space: gym.Space) -> None:
    """Refuse, in one line, an env whose actions are not discrete (the actor is categorical)."""
    if not isinstance(space, gym.spaces.Discrete):
        raise UserError(f"algo=ppo_rollout takes discrete actions; this env's are {space}")


def check_values(obs: np.ndarray, rewards: np.ndarray, steps: int) -> None:
    """Fail the run, in one line, on a step whose reward or observation is not finite or beyond
    :data:`hrl_trpo.envs.sampler.VALUE_LIMIT` (``env.on_fault=fail``; an episode that runs on
    across iterations cannot be dropped)."""
    for name, values in (("reward", rewards), ("observation", obs)):
        if (found := first_bad(values)) is not None:
            raise RunFault(
                f"env step {steps}: bad value in sub-env {found[0]}: {name} {found[1]!r} "
                "(algo=ppo_rollout fails on it: its episodes run across iterations, so none "
                "can be dropped)"
            )


class RolloutPPO:
    """The run's state: the actor-critic and its Adam, the normaliser, each sub-env's current
    (normalised) observation and episode so far, and the steps played."""

    def __init__(
        self,
        algo: PPORolloutConfig,
        venv: VectorEnv,
        iterations: int,
        rng: np.random.Generator,
        generator: torch.Generator,
    ) -> None:
        check_action_space(venv.action_space)
        self.algo, self.venv, self.rng = algo, venv, rng
        n, dim = venv.num_envs, venv.observation_space.shape[0]
        self.total_steps = iterations * n * algo.n_steps  # the schedules' horizon
        self.net = ActorCritic(dim, int(venv.action_space.n), list(algo.net_arch), generator)
        self.lr = lambda p: scheduled(algo.lr_schedule, algo.lr, p)
        self.clip = lambda p: scheduled(algo.clip_schedule, algo.clip, p)
        self.opt = torch.optim.Adam(
            self.net.parameters(), lr=self.lr(1.0), eps=ADAM_EPS, fused=True
        )  # fused: the same Adam in one kernel a step
        self.norm = Normaliser(dim, n, algo.gamma, algo.normalize_obs, algo.normalize_reward)
        self.obs = self.norm.observe(np.stack([venv.reset(i) for i in range(n)]))
        self.starts = np.ones(n, dtype=bool)
        self.ep_return, self.ep_length = np.zeros(n), np.zeros(n, dtype=np.int64)
        self.steps = 0

    def _value(self, weights: list[np.ndarray], obs: np.ndarray) -> np.ndarray:
        return act(weights, self.net.depth, obs)[1]

    def collect(self, finished: Finished) -> Rollout:
        """``n_steps`` steps of every sub-env; ended episodes are appended to ``finished``."""
        t_len, n, algo = self.algo.n_steps, self.venv.num_envs, self.algo
        obs = np.empty((t_len, n, self.obs.shape[1]), dtype=np.float32)
        actions, starts = np.empty((t_len, n), dtype=np.int64), np.empty((t_len, n))
        rewards, values, log_probs = (np.empty((t_len, n)) for _ in range(3))
        every, weights = np.arange(n), self.net.arrays()
        for t in range(t_len):
            logp, values[t] = act(weights, self.net.depth, self.obs)
            a = sample(logp, self.rng)
            raw, r, term, trunc = self.venv.step(every, a)
            self.steps += n
            check_values(raw, r, self.steps)
            done = term | trunc
            ended = self._end_episodes(raw, r, term, done, finished)
            reward = self.norm.reward(r, done)
            next_obs = self.norm.observe(raw)
            cut = trunc[done] & ~term[done]  # truncated, not terminated: bootstrap (sb3)
            if cut.any():
                reward[np.flatnonzero(done)[cut]] += algo.gamma * self._value(
                    weights, self.norm.obs(ended[cut])
                )
            obs[t], actions[t], rewards[t], starts[t] = self.obs, a, reward, self.starts
            log_probs[t] = logp[every, a]
            self.obs, self.starts = next_obs, done
        adv, ret = gae(rewards, values, starts, self._value(weights, self.obs), self.starts,
                       algo.gamma, algo.gae_lambda)  # fmt: skip
        return Rollout(obs, actions, log_probs, adv, ret, rewards, values, starts)

    def _end_episodes(
        self, raw: np.ndarray, r: np.ndarray, term: np.ndarray, done: np.ndarray, out: Finished
    ) -> np.ndarray:
        """Count this step's rewards; for each sub-env whose episode ended, log it to ``out``
        and restart it, its first observation replacing the last in ``raw``. Returns the
        ended episodes' last observations."""
        self.ep_return += r
        self.ep_length += 1
        idx = np.flatnonzero(done)
        last = raw[idx].copy()
        for i in idx.tolist():
            out.env_steps.append(self.steps)
            out.returns.append(float(self.ep_return[i]))
            out.lengths.append(int(self.ep_length[i]))
            out.terminated.append(bool(term[i]))
            raw[i] = self.venv.reset(i)
        self.ep_return[idx], self.ep_length[idx] = 0.0, 0
        return last

    def update(self, rollout: Rollout) -> dict[str, float]:
        """``epochs`` passes of shuffled minibatches over ``rollout`` at this point of the
        schedules (sb3 reads them after the rollout's steps); the mean of each loss term."""
        progress = 1.0 - self.steps / self.total_steps
        lr, clip, algo = self.lr(progress), self.clip(progress), self.algo
        for group in self.opt.param_groups:
            group["lr"] = lr
        data = (torch.as_tensor(rollout.obs.reshape(-1, rollout.obs.shape[-1])),
                torch.as_tensor(rollout.actions.reshape(-1)),
                *(torch.as_tensor(x.reshape(-1), dtype=torch.float32)
                  for x in (rollout.log_probs, rollout.advantages, rollout.returns)))  # fmt: skip
        size, terms = len(data[1]), []
        params = list(self.net.parameters())
        for _ in range(algo.epochs):
            order = torch.as_tensor(self.rng.permutation(size))
            for start in range(0, size, algo.minibatch_size):
                idx = order[start : start + algo.minibatch_size]
                loss, term = ppo_loss(self.net, tuple(x[idx] for x in data), clip,
                                      algo.ent_coef, algo.vf_coef,
                                      algo.advantage_norm == "standardize")  # fmt: skip
                self.opt.zero_grad()
                loss.backward()
                if algo.max_grad_norm > 0:
                    torch.nn.utils.clip_grad_norm_(params, algo.max_grad_norm, foreach=True)
                self.opt.step()
                terms.append(term)
        means = torch.stack(terms).mean(dim=0).tolist()
        return {"lr": lr, "clip_range": clip, **dict(zip(LOSS_TERMS, means, strict=True))}


@dataclass
class RolloutRun:
    """What a run did: its episodes, its iterations' records, the steps it played and the
    wall and CPU seconds of its training (start-up excluded)."""

    episodes: Finished
    iterations: list[dict[str, Any]]
    env_steps: int
    wall_time: float
    cpu_time: float

    @property
    def steps_per_second(self) -> float:
        return self.env_steps / self.wall_time if self.wall_time > 0 else float("nan")


def train(
    ppo: RolloutPPO,
    iterations: int,
    write: Write | None = None,
    after_iteration: Callable[[dict[str, Any]], None] | None = None,
) -> RolloutRun:
    """``iterations`` rollouts and updates of ``ppo``; each ended episode and each iteration as
    the runs' ``/episode`` and ``/iteration`` records, to ``write`` if given; then
    ``after_iteration(record)`` with the iteration's record (where a caller flushes its log)."""
    finished, records = Finished(), []
    window: deque[float] = deque(maxlen=RETURN_WINDOW)
    wall, cpu = time.perf_counter(), time.process_time()
    for it in range(iterations):
        begun, first = time.perf_counter(), len(finished.returns)
        rollout = ppo.collect(finished)
        sampled = time.perf_counter()
        metrics = ppo.update(rollout)
        new = finished.returns[first:]
        window.extend(new)
        ended = np.array(window) if window else np.full(1, np.nan)
        record = {
            "iteration": it, "env_steps": ppo.steps, "episodes": len(finished.returns),
            "batch_steps": rollout.actions.size, "batch_episodes": len(new),
            "return_mean": float(ended.mean()), "return_std": float(ended.std()),
            "return_min": float(ended.min()), "return_max": float(ended.max()),
            **metrics, "sample_seconds": sampled - begun,
            "update_seconds": time.perf_counter() - sampled,
            "wall_time": time.perf_counter() - wall,
        }  # fmt: skip
        records.append(record)
        if write is not None:
            for j in range(first, len(finished.returns)):
                write(EPISODE, {"iteration": it, "env_steps": finished.env_steps[j],
                                "return": finished.returns[j], "length": finished.lengths[j],
                                "terminated": finished.terminated[j]})  # fmt: skip
            write(ITERATION, record)
        if after_iteration is not None:
            after_iteration(record)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    return RolloutRun(finished, records, ppo.steps, wall, cpu)


def start_run(
    algo: PPORolloutConfig, env: EnvSettings, num_envs: int, seed: int, iterations: int
) -> RolloutPPO:
    """A run of ``algo`` on ``num_envs`` sub-envs of ``env``, before its first step (the caller
    closes ``ppo.venv``): ``SeedSequence(seed)`` spawns the sub-envs' seeds, the sampler's
    stream and torch's (the networks' initial weights)."""
    env_ss, act_ss, torch_ss = np.random.SeedSequence(seed).spawn(3)
    seeds = [int(s.generate_state(1)[0]) for s in env_ss.spawn(num_envs)]
    venv = make_vector_env(env, seeds, one_env="array")
    try:
        generator = torch.Generator().manual_seed(int(torch_ss.generate_state(1)[0]))
        return RolloutPPO(algo, venv, iterations, np.random.default_rng(act_ss), generator)
    except BaseException:
        venv.close()
        raise


def run_seed(
    algo: PPORolloutConfig,
    env: EnvSettings,
    num_envs: int,
    seed: int,
    iterations: int,
    write: Write | None = None,
) -> RolloutRun:
    """One run of ``algo`` (:func:`start_run`), trained for ``iterations``."""
    ppo = start_run(algo, env, num_envs, seed, iterations)
    try:
        return train(ppo, iterations, write)
    finally:
        ppo.venv.close()
