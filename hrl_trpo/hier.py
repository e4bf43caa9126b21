"""Hierarchical TRPO (thesis 4.2): Alg. 3, one option per outer step, and Alg. 4, WGPPI-
hierarchical TRPO with an option drawn every step and per-policy sample buffers.

Both alternate TRPO steps on one policy at a time, the others fixed (eq. 4.1 for a sub-policy,
eq. 4.2 for the gating network), with the Monte Carlo ``Q`` as the advantage as in vanilla TRPO.
Every step gets an ``/update`` record; each iteration one ``/iteration`` record with the option
usage, the update counts and the metrics of its last update. Options whose gating probability
starves can be pruned (thesis ch. 5, off by default), logged as ``/event`` records.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from omegaconf import DictConfig
from torch import Tensor

from hrl_trpo.distances import Divergence, get_divergence
from hrl_trpo.hier_policy import EpisodeStartOption, GatingSoftmax, StepOption
from hrl_trpo.policies import DTYPE, Policy, PolicySpec, make_policy
from hrl_trpo.recorder import Recorder
from hrl_trpo.sampler import Episodes, discounted_returns
from hrl_trpo.sampler import sample_episodes as sample
from hrl_trpo.trpo import normalize
from hrl_trpo.trust_region import (
    PolicyBatch,
    StepResult,
    TrustRegion,
    make_policy_batch,
    trpo_step,
)
from hrl_trpo.wgppi import GradientMemory, observe_and_weight

UPDATE, EVENT = "/update", "/event"
GATE = "gate"
NO_UPDATE: dict[str, Any] = {
    "surrogate_before": math.nan,
    "surrogate_after": math.nan,
    "kl": math.nan,
    "step_size": math.nan,
    "backtracks": math.nan,
    "accepted": False,
    "grad_norm": math.nan,
    "expected_improvement": math.nan,
    "step_status": "none",
    "entropy": math.nan,
}
"""The core TRPO metrics of an iteration in which no policy was updated."""
NO_WGPPI_UPDATE: dict[str, Any] = {
    **NO_UPDATE,
    "wgppi_ess": math.nan,
    "wgppi_current_weight": math.nan,
    "wgppi_min_distance": math.nan,
    "wgppi_mean_distance": math.nan,
    "wgppi_memory": math.nan,
}


@dataclass
class Hierarchy:
    """The learner's parameters: the gating network's ``phi`` and one ``theta`` per option."""

    gating: GatingSoftmax
    sub: Policy
    phi: Tensor
    thetas: list[Tensor]

    @property
    def n_options(self) -> int:
        return self.gating.n_options

    def policy(self, index: int) -> tuple[Policy, Tensor]:
        """Policy ``index``: sub-policy ``index < K``, the gating network for ``index == K``."""
        if index == self.n_options:
            return self.gating, self.phi
        return self.sub, self.thetas[index]

    def set_params(self, index: int, theta: Tensor) -> None:
        if index == self.n_options:
            self.phi = theta
        else:
            self.thetas[index] = theta


def make_hierarchy(cfg: DictConfig, env: gym.Env, generator: torch.Generator) -> Hierarchy:
    """Sub-policies 0..K-1 are initialised in order from ``generator`` (so sub-policy 0 starts
    where a flat policy of the same seed would); the gating network starts uniform (zeros)."""
    sub = make_policy(
        env.observation_space,
        env.action_space,
        PolicySpec(cfg.policy.hidden_units, cfg.policy.init_log_std),
    )
    thetas = [sub.init_params(generator) for _ in range(cfg.algo.options)]
    gating = GatingSoftmax(sub.obs_dim, cfg.algo.options)
    return Hierarchy(gating, sub, gating.init_params(generator), thetas)


def policy_name(index: int, n_options: int) -> str:
    return GATE if index == n_options else f"sub{index}"


def trust_regions(algo: DictConfig) -> tuple[TrustRegion, TrustRegion]:
    """The sub-policies' (``delta_sub``) and the gating network's (``delta_option``) regions."""
    rest = (algo.cg_iters, algo.cg_damping, algo.backtrack_ratio, algo.max_backtracks)
    return TrustRegion(algo.delta_sub, *rest), TrustRegion(algo.delta_option, *rest)


def policy_batch(
    policy: Policy,
    theta: Tensor,
    obs: np.ndarray,
    actions: np.ndarray,
    q: np.ndarray,
    advantage_norm: str = "none",
) -> PolicyBatch:
    """``(s, a, Q)`` samples of one policy with ``A = Q`` (unless normalised), ``pi_old`` =
    the policy's current parameters (eq. 4.1 / 4.2)."""
    obs_t = torch.as_tensor(obs, dtype=DTYPE)
    act_t = torch.as_tensor(actions, dtype=torch.long if policy.discrete else DTYPE)
    adv = torch.as_tensor(normalize(q, advantage_norm))
    return make_policy_batch(policy, theta, obs_t, act_t, adv)


@dataclass(frozen=True)
class WGPPISettings:
    """One policy's WGPPI: its gradient memory, ``beta`` and per-state divergence (Alg. 2)."""

    memory: GradientMemory
    beta: float
    divergence: Divergence


def policy_update(
    policy: Policy,
    theta: Tensor,
    obs: np.ndarray,
    actions: np.ndarray,
    q: np.ndarray,
    tr: TrustRegion,
    wgppi: WGPPISettings | None = None,
    advantage_norm: str = "none",
    grad_mask: Tensor | None = None,
) -> tuple[StepResult, float, dict[str, Any]]:
    """One TRPO step on one policy's ``(s, a, Q)`` samples (eq. 4.1 / 4.2). With ``wgppi`` it is
    Alg. 2 on that buffer: the raw gradient joins the policy's memory and the step follows
    ``g_WGPPI`` (eq. 3.9; ``grad_mask`` zeroes the coordinates of pruned options). Returns the
    step, the policy's mean entropy on the samples before it and the WGPPI statistics."""
    batch = policy_batch(policy, theta, obs, actions, q, advantage_norm)
    grad, stats = None, {}
    if wgppi is not None:
        weighted = observe_and_weight(
            policy, theta, batch, wgppi.memory, wgppi.beta, wgppi.divergence
        )
        grad, stats = weighted.grad, weighted.metrics()
        if grad_mask is not None:
            grad = grad * grad_mask
    step = trpo_step(policy, theta, batch, tr, grad=grad)
    return step, float(policy.entropy(batch.dist_old).mean()), stats


def option_choices(
    batch: Episodes, option: int, q: np.ndarray, how: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Alg. 3's gating samples ``(state where o was drawn, o, discounted return from there)``.

    ``first_episode`` **[reading]**: the one draw of the outer step, at the first episode's
    ``s_0``, with that episode's return (Alg. 3 line 3 draws once). ``every_episode``: every
    episode start of the outer step counts as a choice of ``o`` with its own return.
    """
    starts = np.concatenate([[0], np.cumsum(batch.lengths)[:-1]])
    if how == "first_episode":
        starts = starts[:1]
    return batch.obs[starts], np.full(len(starts), option, dtype=np.int64), q[starts]


def options_to_prune(mean_probs: np.ndarray, alive: np.ndarray, threshold: float) -> list[int]:
    """Alive options whose mean gating probability is below ``threshold``; if that is every alive
    option, the most probable one is kept (the last option is never removed)."""
    low = alive & (mean_probs < threshold)
    if low.sum() == alive.sum():
        low[np.flatnonzero(alive)[np.argmax(mean_probs[alive])]] = False
    return [int(o) for o in np.flatnonzero(low)]


@dataclass
class UpdateLog:
    """Counts every policy's updates, writes one ``/update`` record per update and gathers the
    per-iteration fields: ``updated_policy``, ``update_counts`` and the last update's metrics."""

    recorder: Recorder
    n_options: int
    counts: list[int] = field(init=False)
    _names: list[str] = field(init=False, default_factory=list)
    _last: dict[str, Any] = field(init=False, default_factory=dict)

    def __post_init__(self) -> None:
        self.counts = [0] * (self.n_options + 1)

    def add(
        self,
        iteration: int,
        env_steps: int,
        index: int,
        step: StepResult,
        entropy: float,
        samples: int,
        extra: dict[str, Any] | None = None,
    ) -> None:
        self.counts[index] += 1
        name = policy_name(index, self.n_options)
        if name not in self._names:
            self._names.append(name)
        self._last = {**step.metrics(), "entropy": entropy, **(extra or {})}
        self.recorder.runlog.write(
            UPDATE,
            {
                "iteration": iteration,
                "env_steps": env_steps,
                "policy": name,
                "policy_index": index,
                "policy_updates": self.counts[index],
                "samples": samples,
                **self._last,
            },
        )

    def pruned(self, iteration: int, env_steps: int, pruned: dict[int, float], alive: int) -> None:
        """One ``/event`` record per pruned option."""
        for option, prob in pruned.items():
            self.recorder.runlog.write(
                EVENT,
                {
                    "iteration": iteration,
                    "env_steps": env_steps,
                    "event": "prune",
                    "option": option,
                    "mean_probability": prob,
                    "gating_updates": self.counts[-1],
                    "options_alive": alive,
                },
            )

    def take(self, no_update: dict[str, Any]) -> dict[str, Any]:
        """This iteration's fields (``no_update`` when nothing was updated); then reset."""
        out = {
            "updated_policy": ",".join(self._names) or "none",
            "update_counts": list(self.counts),
            **no_update,
            **self._last,
        }
        self._names, self._last = [], {}
        return out


def prune(
    h: Hierarchy, states: np.ndarray, threshold: float, min_updates: int, gate_updates: int
) -> dict[int, float]:
    """Thesis ch. 5's pruning: after ``min_updates`` gating updates, mask out every option whose
    mean ``pi_phi(o|s)`` over ``states`` (the last gating batch) is below ``threshold``.

    Returns ``{pruned option: its mean probability}``; ``threshold <= 0`` turns pruning off.
    """
    if threshold <= 0 or gate_updates < min_updates or h.gating.n_alive == 1:
        return {}
    with torch.no_grad():
        probs = h.gating.dist(h.phi, torch.as_tensor(states, dtype=DTYPE)).exp().mean(0).numpy()
    pruned = options_to_prune(probs, h.gating.alive, threshold)
    if pruned:
        h.gating = h.gating.without(pruned)
    return {option: float(probs[option]) for option in pruned}


@dataclass
class SampleBuffer:
    """Alg. 4's memory buffer of one policy: ``(s, a, Q)`` samples (for the gating network
    ``a`` is the option) waiting until at least ``threshold`` of them have arrived."""

    threshold: int
    parts: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=list)
    size: int = 0

    def add(self, obs: np.ndarray, actions: np.ndarray, q: np.ndarray) -> None:
        if len(q):
            self.parts.append((obs, actions, q))
            self.size += len(q)

    @property
    def due(self) -> bool:
        return self.size >= self.threshold

    def take(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """All samples in arrival order; the buffer is emptied."""
        obs, actions, q = (np.concatenate(c) for c in zip(*self.parts, strict=True))
        self.parts, self.size = [], 0
        return obs, actions, q


def fill_buffers(
    buffers: list[SampleBuffer],
    obs: np.ndarray,
    actions: np.ndarray,
    options: np.ndarray,
    q: np.ndarray,
) -> list[int]:
    """Alg. 4 line 7 at an episode's end: each sample ``(s, a, Q_t)`` goes to the buffer of its
    option, each option choice ``(s, o, Q_t)`` to the gating buffer (the last one). Returns the
    policies whose buffers are now due, sub-policies first."""
    *subs, gate = buffers
    for k, buffer in enumerate(subs):
        mine = options == k
        buffer.add(obs[mine], actions[mine], q[mine])
    gate.add(obs, options, q)
    return [i for i, buffer in enumerate(buffers) if buffer.due]


def concat_episodes(parts: list[Episodes]) -> Episodes:
    """Episodes played one after another, as one batch."""
    return Episodes(
        obs=np.concatenate([p.obs for p in parts]),
        actions=np.concatenate([p.actions for p in parts]),
        rewards=np.concatenate([p.rewards for p in parts]),
        lengths=np.concatenate([p.lengths for p in parts]),
        terminated=np.concatenate([p.terminated for p in parts]),
    )


def hier_metrics(h: Hierarchy, batch: Episodes, options: np.ndarray) -> dict[str, Any]:
    """``option_usage`` (fraction of the batch's steps per option), ``options_alive`` and
    ``gating_entropy`` (mean entropy of ``pi_phi(.|s)`` on the batch states, after the
    iteration's updates)."""
    usage = np.bincount(options, minlength=h.n_options) / max(len(options), 1)
    with torch.no_grad():
        dist = h.gating.dist(h.phi, torch.as_tensor(batch.obs, dtype=DTYPE))
        entropy = float(h.gating.entropy(dist).mean())
    return {
        "option_usage": [float(u) for u in usage],
        "options_alive": h.gating.n_alive,
        "gating_entropy": entropy,
    }


def train_hier(
    cfg: DictConfig,
    env: gym.Env,
    rng: np.random.Generator,
    generator: torch.Generator,
    recorder: Recorder,
) -> Hierarchy:
    """Vanilla hierarchical TRPO (thesis Alg. 3); one iteration is one outer step.

    Each outer step draws ``o_k ~ pi_phi(o|s_0)`` once, plays sub-policy k for whole episodes
    until ``batch_steps`` steps (M counts steps **[reading]**) and TRPO-updates it (eq. 4.1,
    ``delta_sub``). Every ``outer_steps`` (N) outer steps the gating network is TRPO-updated on
    the option choices made (eq. 4.2, ``delta_option``), unless one option is left (then
    ``pi_phi`` is constant). Options are drawn from their own stream (``rng.spawn``), so with
    K = 1 the run is vanilla TRPO's update for update.
    """
    algo = cfg.algo
    h = make_hierarchy(cfg, env, generator)
    option_rng = rng.spawn(1)[0]
    sub_tr, gate_tr = trust_regions(algo)
    log = UpdateLog(recorder, h.n_options)
    choose = h.gating.actor(h.phi, option_rng)
    choices: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    for it in range(cfg.iterations):
        t0 = time.perf_counter()
        actor = EpisodeStartOption(choose, [h.sub.actor(theta, rng) for theta in h.thetas])
        batch = sample(env, actor, algo.batch_steps)
        t1 = time.perf_counter()
        k, env_steps = int(actor.option), recorder.env_steps + batch.steps
        q = discounted_returns(batch.rewards, batch.lengths, algo.gamma)
        step, entropy, _ = policy_update(
            h.sub, h.thetas[k], batch.obs, batch.actions, q, sub_tr, None, algo.advantage_norm
        )
        h.thetas[k] = step.theta
        log.add(it, env_steps, k, step, entropy, batch.steps)
        choices.append(option_choices(batch, k, q, algo.option_choice))
        if (it + 1) % algo.outer_steps == 0:
            obs, opts, ret = (np.concatenate(c) for c in zip(*choices, strict=True))
            choices = []
            if h.gating.n_alive > 1:
                step, entropy, _ = policy_update(
                    h.gating, h.phi, obs, opts, ret, gate_tr, None, algo.advantage_norm
                )
                h.phi = step.theta
                log.add(it, env_steps, h.n_options, step, entropy, len(opts))
                pruned = prune(h, obs, algo.prune_threshold, algo.prune_min_updates, log.counts[-1])
                log.pruned(it, env_steps, pruned, h.gating.n_alive)
                choose = h.gating.actor(h.phi, option_rng)
        options = np.full(batch.steps, k, dtype=np.int64)
        recorder.record(
            it,
            batch,
            {
                **log.take(NO_UPDATE),
                **hier_metrics(h, batch, options),
                "sample_seconds": t1 - t0,
                "update_seconds": time.perf_counter() - t1,
            },
        )
    return h


def train_hier_wgppi(
    cfg: DictConfig,
    env: gym.Env,
    rng: np.random.Generator,
    generator: torch.Generator,
    recorder: Recorder,
) -> Hierarchy:
    """WGPPI-hierarchical TRPO (thesis Alg. 4); one iteration is whole episodes until at least
    ``batch_steps`` steps, with every update that fired inside them.

    Every step draws ``o ~ pi_phi(o|s)`` then ``a ~ pi_theta_o(a|s)``. At each episode end the
    samples ``(s, a, Q_t)`` go to their option's buffer and ``(s, o, Q_t)`` to the gating buffer;
    a buffer holding at least ``sub_buffer`` (``gate_buffer``) samples triggers a WGPPI-TRPO step
    of its policy (``delta_sub``, ``delta_option``) with ``pi_old`` = the current parameters,
    and is emptied. Each of the K + 1 policies has its own gradient memory. As in Alg. 3, the
    gating network is not updated while only one option is alive.
    """
    algo = cfg.algo
    h = make_hierarchy(cfg, env, generator)
    k_gate = h.n_options
    option_rng = rng.spawn(1)[0]
    sub_tr, gate_tr = trust_regions(algo)
    regions = [sub_tr] * k_gate + [gate_tr]
    wgppi = [
        WGPPISettings(GradientMemory(algo.memory), algo.beta, get_divergence(algo.distance, p))
        for p in [h.sub] * k_gate + [h.gating]
    ]
    buffers = [SampleBuffer(algo.sub_buffer) for _ in range(k_gate)]
    buffers.append(SampleBuffer(algo.gate_buffer))
    log = UpdateLog(recorder, k_gate)
    actor = StepOption(h.gating.actor(h.phi, option_rng), [h.sub.actor(t, rng) for t in h.thetas])
    for it in range(cfg.iterations):
        t0 = time.perf_counter()
        update_seconds = 0.0
        episodes: list[Episodes] = []
        options: list[np.ndarray] = []
        steps = 0
        while steps < algo.batch_steps:
            episode = sample(env, actor, 1)
            options.append(actor.take())
            episodes.append(episode)
            steps += episode.steps
            t1 = time.perf_counter()
            q = discounted_returns(episode.rewards, episode.lengths, algo.gamma)
            for i in fill_buffers(buffers, episode.obs, episode.actions, options[-1], q):
                obs, actions, qs = buffers[i].take()
                if i == k_gate and h.gating.n_alive == 1:
                    continue  # one option left: pi_phi is constant, nothing to learn
                policy, theta = h.policy(i)
                mask = h.gating.param_mask() if i == k_gate and h.gating.n_alive < k_gate else None
                step, entropy, stats = policy_update(
                    policy, theta, obs, actions, qs, regions[i], wgppi[i], algo.advantage_norm, mask
                )
                h.set_params(i, step.theta)
                log.add(it, recorder.env_steps + steps, i, step, entropy, len(qs), stats)
                if i < k_gate:
                    actor.subs[i] = h.sub.actor(h.thetas[i], rng)
                    continue
                pruned = prune(h, obs, algo.prune_threshold, algo.prune_min_updates, log.counts[-1])
                log.pruned(it, recorder.env_steps + steps, pruned, h.gating.n_alive)
                for option in pruned:
                    buffers[option] = SampleBuffer(algo.sub_buffer)
                actor.choose = h.gating.actor(h.phi, option_rng)
            update_seconds += time.perf_counter() - t1
        batch = concat_episodes(episodes)
        recorder.record(
            it,
            batch,
            {
                **log.take(NO_WGPPI_UPDATE),
                **hier_metrics(h, batch, np.concatenate(options)),
                "sample_seconds": time.perf_counter() - t0 - update_seconds,
                "update_seconds": update_seconds,
            },
        )
    return h
