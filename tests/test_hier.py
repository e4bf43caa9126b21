"""Hierarchical TRPO (Alg. 3 and 4): which parameters each update moves and by how much, buffers,
option-choice records, the K = 1 reduction to vanilla TRPO, pruning, and end-to-end logs."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

from hrl_trpo.app.cli import CONF_DIR
from hrl_trpo.app.run import METRICS_FILE, run
from hrl_trpo.config import ConfigError
from hrl_trpo.core import softmax_trpo
from hrl_trpo.core.distances import get_divergence, policy_distance
from hrl_trpo.core.hier_policy import GatingSoftmax
from hrl_trpo.core.hierarchy import (
    EVENT,
    NO_WGPPI_UPDATE,
    UPDATE,
    Hierarchy,
    SampleBuffer,
    StackedGradientMemory,
    UpdateLog,
    fill_buffers,
    hier_metrics,
    option_choices,
    options_to_prune,
    prune,
)
from hrl_trpo.core.policies import LinearSoftmax
from hrl_trpo.core.returns import discounted_returns, normalize
from hrl_trpo.core.trust_region import surrogate_grad
from hrl_trpo.core.update import WGPPISettings, policy_batch, policy_update
from hrl_trpo.core.wgppi import GradientMemory
from hrl_trpo.envs.make import make_env
from hrl_trpo.envs.sampler import Episodes, concat_episodes
from hrl_trpo.envs.vector import GymVector
from hrl_trpo.learners import LEARNERS
from hrl_trpo.learners import base as learner_base
from hrl_trpo.learners import hier_wgppi as alg4
from hrl_trpo.learners.base import default_trust_region as region
from hrl_trpo.learners.loop import train as loop_train
from hrl_trpo.logs.mcaplog import RunData, RunLog, read_run
from hrl_trpo.logs.recorder import Recorder

CORE = ("return_mean", "kl", "surrogate_before", "surrogate_after", "step_size", "entropy")


def update(policy, theta, obs, actions, advantages, tr, wgppi=None, grad_mask=None):
    """``policy_update`` as ``(step, entropy, wgppi statistics)``."""
    done = policy_update(policy, theta, obs, actions, advantages, tr, wgppi, grad_mask)
    return done.step, done.entropy, done.wgppi


def make_cfg(*overrides: str):
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose("config", overrides=list(overrides))


class Capture(Recorder):
    """A recorder that also keeps every batch it was given."""

    def __init__(self, runlog: RunLog, iterations: int) -> None:
        super().__init__(runlog, iterations, None)
        self.batches: list[Episodes] = []

    def record(self, iteration, batch, metrics) -> None:
        self.batches.append(batch)
        super().record(iteration, batch, metrics)


def train(
    path: Path, algo: str, iterations: int, *overrides: str
) -> tuple[Hierarchy, list[Episodes], RunData]:
    """``algo`` for ``iterations`` on CartPole-v0 from fixed seeds: the learner, the batches and
    the log."""
    cfg = make_cfg(f"algo={algo}", f"iterations={iterations}", *overrides)
    env = GymVector.make(cfg.env, [0])
    with RunLog(path, {}, "") as runlog:
        rec = Capture(runlog, iterations)
        learner = LEARNERS[algo](
            cfg, env, np.random.default_rng(0), torch.Generator().manual_seed(0)
        )
        loop_train(learner, env, iterations, rec)
        h = learner.h
    env.close()
    return h, rec.batches, read_run(path)


def blocks(h: Hierarchy) -> list[torch.Tensor]:
    return [*h.thetas, h.phi]


def mean_kl(policy, old: torch.Tensor, new: torch.Tensor, obs: np.ndarray) -> float:
    x = torch.as_tensor(obs, dtype=torch.float64)
    return float(policy.kl(policy.dist(old, x), policy.dist(new, x)).mean())


def spy_sub_actors(monkeypatch) -> tuple[list[torch.Tensor], list[int]]:
    """Tags every sub-policy actor the learner builds: ``built[v]`` is the ``theta`` of actor
    ``v`` (in build order), ``used`` the actor of every step played."""
    built: list[torch.Tensor] = []
    used: list[int] = []
    make_policy = learner_base.make_policy

    def spy(*args, **kwargs):
        policy = make_policy(*args, **kwargs)
        actor = policy.actor

        def tagged_actor(theta, rng, *rest):
            version = len(built)
            built.append(theta.detach().clone())
            act = actor(theta, rng, *rest)

            def tagged(obs):
                used.append(version)
                return act(obs)

            return tagged

        policy.actor = tagged_actor
        return policy

    monkeypatch.setattr(learner_base, "make_policy", spy)
    return built, used


def recorded_memories(monkeypatch) -> list[GradientMemory]:
    """The gradient memories the learner creates, in creation order (sub0, ..., gate)."""
    memories: list[GradientMemory] = []
    memory = alg4.StackedGradientMemory

    def make(capacity: int) -> GradientMemory:
        memories.append(memory(capacity))
        return memories[-1]

    monkeypatch.setattr(alg4, "StackedGradientMemory", make)
    return memories


def gate_windows(updates) -> list[tuple[int, int]]:
    """Alg. 4's gating buffer takes every step: update k holds the global steps since update k-1."""
    ends = updates.query("policy == 'gate'")["env_steps"].tolist()
    return list(zip([0, *ends[:-1]], ends, strict=True))


def test_sub_policies_start_from_successive_draws_of_the_generator() -> None:
    """Sub-policy 0 starts where a flat policy of the same seed would, the others from the next
    draws (distinct Gaussian MLPs); the gating network starts uniform."""
    cfg = make_cfg("algo=hier", "env=swimmer", "algo.options=3")
    env = make_env(cfg.env)
    h = LEARNERS["hier"](cfg, env, np.random.default_rng(0), torch.Generator().manual_seed(5)).h
    env.close()
    flat = torch.Generator().manual_seed(5)
    expected = [h.sub.init_params(flat) for _ in range(3)]
    assert all(a.equal(b) for a, b in zip(h.thetas, expected, strict=True))
    assert not h.thetas[0].equal(h.thetas[1]) and not h.thetas[1].equal(h.thetas[2])
    assert h.phi.equal(torch.zeros(h.gating.num_params, dtype=torch.float64)) and h.n_options == 3


# -- Alg. 3 -------------------------------------------------------------------------------------


def test_hier_updates_move_only_the_named_policy_within_its_trust_region(tmp_path) -> None:
    """Runs of n and n + 1 outer steps from the same seed differ only by outer step n's updates."""
    args = ("algo.outer_steps=2", "algo.delta_sub=0.002", "algo.delta_option=0.003")
    runs = [train(tmp_path / f"{n}.mcap", "hier", n, *args) for n in range(1, 6)]
    h, batches, data = runs[-1]
    updates = data.tables[UPDATE]
    moved = set()
    for n in range(4):
        before, after = runs[n][0], runs[n + 1][0]
        mine = updates[updates["iteration"] == n + 1]
        pairs = enumerate(zip(blocks(before), blocks(after), strict=True))
        changed = [i for i, (a, b) in pairs if not a.equal(b)]
        assert changed == sorted(mine.loc[mine["accepted"], "policy_index"])
        moved.update(changed)
        for _, u in mine.iterrows():
            i = int(u["policy_index"])
            if i < h.n_options:
                kl = mean_kl(h.sub, before.thetas[i], after.thetas[i], batches[n + 1].obs)
                assert u["samples"] == batches[n + 1].steps and kl <= 0.002
            else:
                states = np.stack([b.obs[0] for b in batches[n : n + 2]])
                kl = mean_kl(h.gating, before.phi, after.phi, states)
                assert u["samples"] == 2 and kl <= 0.003
            assert kl == pytest.approx(u["kl"], rel=1e-9)
    assert moved == {0, 1, 2}
    # each policy's own region is the binding one: a swap would show on either side
    assert (updates.loc[updates["policy"] == "gate", "kl"] > 0.002).any()


def test_option_choices_carry_the_discounted_return_from_the_choice() -> None:
    rewards = np.arange(1.0, 8.0)
    batch = Episodes(
        obs=np.arange(14.0).reshape(7, 2),
        actions=np.zeros(7, dtype=np.int64),
        rewards=rewards,
        lengths=np.array([3, 4]),
        terminated=np.array([True, False]),
    )
    q = discounted_returns(batch.rewards, batch.lengths, 0.5)
    obs, opts, ret = option_choices(batch, 1, q, "first_episode")
    np.testing.assert_array_equal(obs, [[0.0, 1.0]])
    np.testing.assert_array_equal(opts, [1])
    np.testing.assert_allclose(ret, [1 + 0.5 * 2 + 0.25 * 3])
    obs, opts, ret = option_choices(batch, 1, q, "every_episode")
    np.testing.assert_array_equal(obs, [[0.0, 1.0], [6.0, 7.0]])
    np.testing.assert_array_equal(opts, [1, 1])
    np.testing.assert_allclose(ret, [2.75, 4 + 0.5 * 5 + 0.25 * 6 + 0.125 * 7])


def test_hier_gating_batch_is_the_outer_steps_choices(tmp_path) -> None:
    for how, per_step in (("first_episode", False), ("every_episode", True)):
        _, batches, data = train(
            tmp_path / f"{how}.mcap", "hier", 6, "algo.outer_steps=3", f"algo.option_choice={how}"
        )
        gate = data.tables[UPDATE].query("policy == 'gate'")
        assert list(gate["iteration"]) == [2, 5]
        expected = [
            sum(len(b.lengths) if per_step else 1 for b in batches[i : i + 3]) for i in (0, 3)
        ]
        assert list(gate["samples"]) == expected


def test_hier_with_one_option_is_vanilla_trpo(tmp_path) -> None:
    """With M counted in steps, as vanilla TRPO's batches are."""
    common = ("seed=4", "iterations=8", "algo.batch_steps=300")
    hier_args = ("algo=hier", "algo.options=1", "algo.delta_sub=0.01", "algo.outer_steps=3",
                 "algo.m_counts=steps")  # fmt: skip
    run(make_cfg(*hier_args, *common), tmp_path / "h", progress=False)
    run(make_cfg("algo=vanilla", "algo.delta=0.01", *common), tmp_path / "v", progress=False)
    h = read_run(tmp_path / "h" / METRICS_FILE).iterations
    v = read_run(tmp_path / "v" / METRICS_FILE).iterations
    for col in (*CORE, "batch_steps", "accepted", "grad_norm", "backtracks"):
        np.testing.assert_array_equal(h[col].to_numpy(), v[col].to_numpy(), err_msg=col)
    assert (h["updated_policy"] == "sub0").all() and h["accepted"].any()
    assert h["update_counts"].iloc[-1] == [8, 0]


@pytest.mark.parametrize("how", ["none", "standardize"])
def test_hier_updates_use_the_discounted_returns_of_their_samples(tmp_path, how: str) -> None:
    """At ``pi_old`` the surrogate is the mean advantage: a sub-policy update's is that of its
    outer step's batch, a gating update's that of the option choices' returns (``algo.gamma``,
    ``algo.advantage_norm``). Each update is logged at the env steps after its outer step."""
    args = ("algo.outer_steps=2", "algo.gamma=0.9", f"algo.advantage_norm={how}")
    _, batches, data = train(tmp_path / "q.mcap", "hier", 4, *args)
    updates = data.tables[UPDATE]
    q = [discounted_returns(b.rewards, b.lengths, 0.9) for b in batches]
    env_steps = np.cumsum([b.steps for b in batches])
    assert list(updates["policy"] == "gate") == [False, False, True, False, False, True]
    for _, u in updates.iterrows():
        n = int(u["iteration"])
        adv = normalize(np.array([q[n - 1][0], q[n][0]]) if u["policy"] == "gate" else q[n], how)
        assert u["surrogate_before"] == pytest.approx(adv.mean(), rel=1e-12, abs=1e-12)
        assert u["env_steps"] == env_steps[n]
    if how == "none":
        assert (updates["surrogate_before"] > 1).all()


# -- Alg. 4 buffers -----------------------------------------------------------------------------


def test_buffers_fire_exactly_at_their_thresholds_and_are_emptied() -> None:
    buffers = [SampleBuffer(4), SampleBuffer(4), SampleBuffer(5)]

    def episode(options: list[int], start: float):
        n = len(options)
        obs = start + np.arange(2.0 * n).reshape(n, 2)
        return obs, 10 + np.arange(n), np.asarray(options), start + np.arange(n) / 10

    obs, act, opts, q = episode([0, 1, 0], 0.0)
    assert fill_buffers(buffers, obs, act, opts, q) == []
    assert [b.size for b in buffers] == [2, 1, 3]
    obs2, act2, opts2, q2 = episode([1, 0], 100.0)
    assert fill_buffers(buffers, obs2, act2, opts2, q2) == [2]  # gate: 5 >= 5
    g_obs, g_opts, g_q = buffers[2].take()
    np.testing.assert_array_equal(g_obs, np.concatenate([obs, obs2]))
    np.testing.assert_array_equal(g_opts, [0, 1, 0, 1, 0])
    np.testing.assert_array_equal(g_q, np.concatenate([q, q2]))
    assert buffers[2].size == 0 and not buffers[2].due
    obs3, act3, opts3, q3 = episode([0], 200.0)
    assert fill_buffers(buffers, obs3, act3, opts3, q3) == [0]  # sub0: 4 >= 4; sub1 holds 2
    s_obs, s_act, s_q = buffers[0].take()
    np.testing.assert_array_equal(s_obs, np.concatenate([obs[[0, 2]], obs2[[1]], obs3]))
    np.testing.assert_array_equal(s_act, [10, 12, 11, 10])
    np.testing.assert_array_equal(s_q, [0.0, 0.2, 100.1, 200.0])
    assert [b.size for b in buffers] == [0, 2, 1]
    obs4, act4, opts4, q4 = episode([0, 0, 0, 0, 1, 1], 300.0)
    assert fill_buffers(buffers, obs4, act4, opts4, q4) == [0, 1, 2]  # sub-policies first


def test_hier_wgppi_updates_move_only_the_updated_policies(tmp_path) -> None:
    args = ("algo.sub_buffer=40", "algo.gate_buffer=30", "algo.record_steps=60")
    runs = [train(tmp_path / f"{n}.mcap", "hier_wgppi", n, *args) for n in range(1, 5)]
    updates = runs[-1][2].tables[UPDATE]
    moved = set()
    for n in range(3):
        before, after = runs[n][0], runs[n + 1][0]
        mine = updates[updates["iteration"] == n + 1]
        pairs = enumerate(zip(blocks(before), blocks(after), strict=True))
        changed = {i for i, (a, b) in pairs if not a.equal(b)}
        assert changed == set(mine.loc[mine["accepted"], "policy_index"])
        moved |= changed
    assert moved == {0, 1, 2}
    assert (updates.loc[updates["accepted"], "kl"] <= 0.001).all()


def test_hier_wgppi_iterations_without_an_update_log_no_update(tmp_path) -> None:
    """An iteration in which no buffer filled logs ``NO_WGPPI_UPDATE`` and unchanged counts, even
    right after one with updates; one with updates logs its last update's metrics."""
    args = ("algo.record_steps=50", "algo.sub_buffer=150", "algo.gate_buffer=120")
    _, _, data = train(tmp_path / "n.mcap", "hier_wgppi", 6, *args)
    it, updates = data.iterations, data.tables[UPDATE]
    none = (it["updated_policy"] == "none").to_numpy()
    assert none.sum() >= 2 and (~none).sum() >= 2 and none[-1] and not none[-2]
    nothing = {name: np.nan for name in NO_WGPPI_UPDATE}
    nothing.update(accepted=False, step_status="none")
    assert len(nothing) == 15 and set(updates.columns) >= set(nothing)
    for _, row in it.iterrows():
        mine = updates[updates["iteration"] == row["iteration"]]
        expected = nothing if mine.empty else mine.iloc[-1]
        for name in nothing:
            got, want = row[name], expected[name]
            assert got == want or (got != got and want != want), name  # NaN == NaN
    counts = it["update_counts"].tolist()
    assert all(a == b for a, b, idle in zip(counts[:-1], counts[1:], none[1:], strict=True) if idle)


def test_hier_wgppi_buffers_hold_every_sample_once(tmp_path) -> None:
    """Each update takes >= threshold samples; what is left at the end is below the threshold,
    so every buffer fired at the first episode end at which it was full."""
    args = ("algo.sub_buffer=40", "algo.gate_buffer=70", "algo.record_steps=50", "algo.memory=3")
    _, batches, data = train(tmp_path / "b.mcap", "hier_wgppi", 8, *args)
    it, updates = data.iterations, data.tables[UPDATE]
    steps = np.array([b.steps for b in batches])
    # an iteration is whole episodes until at least record_steps steps, and no more
    assert ((steps >= 50) & (steps - [b.lengths[-1] for b in batches] < 50)).all()
    per_option = (np.array(it["option_usage"].tolist()) * steps[:, None]).round().sum(0)
    taken = updates.groupby("policy_index")["samples"].sum().reindex(range(3), fill_value=0)
    left = np.append(per_option, steps.sum()) - taken.to_numpy()
    assert ((left >= 0) & (left < [40, 40, 70])).all()
    thresholds = updates["policy_index"].map({0: 40, 1: 40, 2: 70})
    assert (updates["samples"] >= thresholds).all()
    for _, mine in updates.groupby("policy_index"):
        assert list(mine["wgppi_memory"]) == [min(i + 1, 3) for i in range(len(mine))]
    alone = updates["wgppi_memory"] == 1
    assert (updates.loc[alone, ["wgppi_current_weight", "wgppi_ess"]] == 1.0).all().all()
    more = updates[~alone & (updates["wgppi_min_distance"] > 0)]
    assert len(more) >= 5  # beta = 50 > 0 and earlier entries elsewhere: ESS below the memory
    assert (more["wgppi_ess"] < more["wgppi_memory"]).all()
    assert (more["wgppi_current_weight"] > 1 / more["wgppi_memory"]).all()
    assert it["wgppi_ess"].notna().any()


@pytest.mark.parametrize("distance", ["symmetric_kl", "total_variation"])
def test_hier_wgppi_statistics_follow_the_configured_distance_and_beta(
    tmp_path, monkeypatch, distance: str
) -> None:
    """Every /update's WGPPI statistics, recomputed from its policy's memory with
    ``algo.distance`` and ``algo.beta``: ``d`` (eq. 3.7) to each earlier entry, the current one at
    0, ``w = softmax(-beta d)``, ESS = ``1 / sum w^2`` (eq. 3.9's weights)."""
    memories = recorded_memories(monkeypatch)
    beta = 300.0
    args = (
        f"algo.distance={distance}",
        f"algo.beta={beta}",
        "algo.memory=20",
        "algo.sub_buffer=60",
        "algo.gate_buffer=80",
    )
    h, _, data = train(tmp_path / "w.mcap", "hier_wgppi", 4, *args)
    updates = data.tables[UPDATE]
    assert len(memories) == h.n_options + 1
    ess_below_memory = 0
    for i, memory in enumerate(memories):
        policy = h.gating if i == h.n_options else h.sub
        divergence = get_divergence(distance, policy)
        mine = updates[updates["policy_index"] == i]
        entries = memory.entries
        assert 3 <= len(entries) == len(mine) < memory.capacity
        for n, (_, u) in enumerate(mine.iterrows()):
            now = entries[n]
            theta_n, obs_n = torch.from_numpy(now.theta), torch.from_numpy(now.obs)
            d = [
                policy_distance(
                    policy, divergence, theta_n, obs_n, *map(torch.from_numpy, (e.theta, e.obs))
                )
                for e in entries[:n]
            ]
            d = torch.stack([*d, torch.zeros((), dtype=torch.float64)]).clamp(min=0)
            w = torch.softmax(-beta * d, 0)
            assert u["wgppi_memory"] == n + 1 and u["samples"] == len(now.obs)
            assert u["wgppi_current_weight"] == pytest.approx(float(w[-1]), rel=1e-9)
            assert u["wgppi_ess"] == pytest.approx(float(1 / (w**2).sum()), rel=1e-9)
            if n:
                assert u["wgppi_min_distance"] == pytest.approx(float(d[:-1].min()), rel=1e-9)
                assert u["wgppi_mean_distance"] == pytest.approx(float(d[:-1].mean()), rel=1e-9)
                ess_below_memory += u["wgppi_ess"] < n + 1 - 0.1
    assert ess_below_memory >= 3  # beta * d is not negligible: the weights are far from uniform


@pytest.mark.parametrize("how", ["none", "center"])
def test_hier_wgppi_updates_use_the_discounted_returns_of_their_samples(tmp_path, how) -> None:
    """The gating buffer takes every step, so its update k holds the steps since update k-1 with
    ``Q`` their discounted returns (``algo.gamma``) and the surrogate at ``pi_old`` is their mean
    advantage (``algo.advantage_norm``); the sub-policies' advantages are normalised too."""
    args = ("algo.gamma=0.9", f"algo.advantage_norm={how}", "algo.gate_buffer=60")
    _, batches, data = train(tmp_path / "q.mcap", "hier_wgppi", 3, *args)
    updates = data.tables[UPDATE]
    played = concat_episodes(batches)
    q = discounted_returns(played.rewards, played.lengths, 0.9)
    gate, subs = updates.query("policy == 'gate'"), updates.query("policy != 'gate'")
    windows = gate_windows(updates)
    assert len(windows) >= 3 and len(subs) >= 2
    assert list(gate["samples"]) == [end - start for start, end in windows]
    assert {end for _, end in windows} <= set(np.cumsum(played.lengths))  # at episode ends
    for (start, end), surrogate in zip(windows, gate["surrogate_before"], strict=True):
        expected = normalize(q[start:end], how).mean()
        assert surrogate == pytest.approx(expected, rel=1e-12, abs=1e-12)
    if how == "center":
        np.testing.assert_allclose(subs["surrogate_before"], 0.0, atol=1e-12)
    else:
        assert (subs["surrogate_before"] >= 1).all()  # every Q_t >= r_t = 1


def test_hier_wgppi_each_policy_steps_within_its_own_trust_region(tmp_path) -> None:
    """``delta_sub`` bounds the sub-policies' steps, ``delta_option`` the gating network's: with
    0.001 and 0.02 the gating steps, landing near their bound, exceed the sub-policies'. Neither
    is ``algo.delta`` (0.05 here)."""
    args = ("algo.delta=0.05", "algo.delta_sub=0.001", "algo.delta_option=0.02")
    args += ("algo.gate_buffer=60",)
    _, _, data = train(tmp_path / "d.mcap", "hier_wgppi", 3, *args)
    accepted = data.tables[UPDATE].query("accepted")
    gate = (accepted["policy"] == "gate").to_numpy()
    sub_kl, gate_kl = accepted["kl"][~gate], accepted["kl"][gate]
    assert len(sub_kl) >= 2 and len(gate_kl) >= 2
    assert (sub_kl <= 0.001).all() and sub_kl.max() > 0.0005
    assert (gate_kl <= 0.02).all() and gate_kl.max() > 0.01


def test_hier_wgppi_checks_the_distance_against_each_policy() -> None:
    """Built directly (no config validation), ``wasserstein2`` on Swimmer suits the Gaussian
    sub-policies but not the gating softmax: the gating network's check names it."""
    cfg = make_cfg("algo=hier_wgppi", "env=swimmer", "algo.distance=wasserstein2")
    env = make_env(cfg.env)
    rng, generator = np.random.default_rng(0), torch.Generator().manual_seed(0)
    with pytest.raises(ValueError, match=r"needs a Gaussian .* got GatingSoftmax"):
        LEARNERS["hier_wgppi"](cfg, env, rng, generator)
    env.close()


@pytest.mark.parametrize(
    "args",
    [
        ("env=cartpole", "algo.sub_buffer=60"),
        ("env=swimmer", "env.max_episode_steps=30", "algo.record_steps=60", "algo.sub_buffer=40"),
    ],
    ids=["cartpole", "swimmer"],
)
def test_hier_wgppi_samples_every_step_with_the_current_sub_policy(
    tmp_path, monkeypatch, args: tuple[str, ...]
) -> None:
    """Each action comes from the actor of its option built after the last update of that option
    that fired before the step: the samples that follow an update are drawn from the updated
    policy (its new ``pi_old``), and every actor holds its option's parameters of the time (the
    initial ones first: distinct Gaussian MLPs on Swimmer)."""
    cfg = make_cfg("algo=hier_wgppi", *args)
    env = make_env(cfg.env)
    initial = LEARNERS["hier_wgppi"](
        cfg, env, np.random.default_rng(0), torch.Generator().manual_seed(0)
    ).h.thetas
    env.close()
    built, used = spy_sub_actors(monkeypatch)
    h, batches, data = train(tmp_path / "a.mcap", "hier_wgppi", 4, "algo.delta_sub=0.01", *args)
    updates = data.tables[UPDATE]
    k = h.n_options
    subs = updates[updates["policy_index"] < k]
    owner = np.array([*range(k), *subs["policy_index"]])  # actor v plays option owner[v]
    since = np.array([0] * k + list(subs["env_steps"]))  # ... from global step since[v] on
    used_ = np.array(used)
    assert len(used_) == sum(b.steps for b in batches) and len(built) == len(owner)
    current = [np.flatnonzero((owner == owner[v]) & (since <= t)).max() for t, v in enumerate(used)]
    np.testing.assert_array_equal(used_, current)
    assert all(built[o].equal(initial[o]) for o in range(k))
    for option in range(k):
        assert built[np.flatnonzero(owner == option).max()].equal(h.thetas[option])
    assert subs["accepted"].sum() >= 3 and (used_ >= k).mean() > 0.5


def test_hier_wgppi_record_steps_only_groups_the_episode_stream(tmp_path) -> None:
    """An iteration ends at the first episode end with at least ``record_steps`` steps (here
    exactly at it); the episodes played and the updates are the same for any ``record_steps``."""
    _, batches, data = train(tmp_path / "a.mcap", "hier_wgppi", 2, "algo.record_steps=100")
    lengths = np.concatenate([b.lengths for b in batches])
    exact = int(lengths[:3].sum())
    _, batches2, data2 = train(tmp_path / "b.mcap", "hier_wgppi", 2, f"algo.record_steps={exact}")
    assert [len(b.lengths) for b in batches2][:1] == [3] and batches2[0].steps == exact
    lengths2 = np.concatenate([b.lengths for b in batches2])
    assert len(lengths2) < len(lengths)
    np.testing.assert_array_equal(lengths2, lengths[: len(lengths2)])
    cols = ["env_steps", "policy", "kl", "grad_norm"]
    updates, updates2 = data.tables[UPDATE][cols], data2.tables[UPDATE][cols]
    assert len(updates2) >= 2
    np.testing.assert_array_equal(updates2.to_numpy(), updates.iloc[: len(updates2)].to_numpy())


@pytest.mark.parametrize("distance", ["symmetric_kl", "total_variation"])
def test_wgppi_policy_update_steps_along_the_weighted_memory_gradient(distance: str) -> None:
    """Two updates of one policy: the first, alone in memory, is the plain TRPO step; the second
    is the step with ``g = w_0 g_0 + w_1 g_1``, ``w = softmax(-beta [d(1, 0), 0])`` (eq. 3.9),
    each ``g_j`` the raw gradient at the parameters batch j was sampled with."""
    g = torch.Generator().manual_seed(3)
    policy, beta, tr = LinearSoftmax(4, 2), 20.0, region(0.01)
    divergence = get_divergence(distance, policy)
    settings = WGPPISettings(GradientMemory(5), beta, divergence)

    def samples(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        obs = torch.randn(n, 4, generator=g, dtype=torch.float64).numpy()
        return obs, (obs[:, 0] + obs[:, 1] > 0).astype(np.int64), 1 + obs[:, 2] ** 2

    def closed_form_step(theta, obs, actions, adv, grad=None):
        thetas = theta.numpy()[None]
        b = softmax_trpo.SoftmaxBatches.of(thetas, [obs], [actions], [adv])
        grads = None if grad is None else grad.numpy()[None]
        step = softmax_trpo.trpo_steps(thetas, b, tr, grads)[0]
        return dataclasses.replace(step, theta=torch.from_numpy(step.theta))  # as theta came

    theta0 = torch.zeros(policy.num_params, dtype=torch.float64)
    data0, data1 = samples(50), samples(60)
    batch0 = policy_batch(policy, theta0, *data0)
    step0, _, stats0 = update(policy, theta0, *data0, tr, settings)
    assert stats0["wgppi_memory"] == 1 and step0.accepted
    plain0 = closed_form_step(theta0, *data0).theta  # the autograd gradient, to rounding
    torch.testing.assert_close(step0.theta, plain0, rtol=0, atol=1e-12)
    theta1 = step0.theta
    batch1 = policy_batch(policy, theta1, *data1)
    step1, entropy, stats = update(policy, theta1, *data1, tr, settings)
    d = policy_distance(policy, divergence, theta1, batch1.obs, theta0, batch0.obs)
    w = torch.softmax(torch.stack([-beta * d, torch.zeros((), dtype=torch.float64)]), 0)
    weighted = w[0] * surrogate_grad(policy, theta0, batch0) + w[1] * surrogate_grad(
        policy, theta1, batch1
    )
    expected, plain = (closed_form_step(theta1, *data1, grad=x) for x in (weighted, None))
    assert 0.2 < float(w[0]) < 0.5 and expected.accepted and step1.accepted
    torch.testing.assert_close(step1.theta, expected.theta, rtol=0, atol=1e-12)
    assert step1.grad_norm == pytest.approx(float(weighted.norm()), rel=1e-12)
    assert step1.grad_norm != pytest.approx(plain.grad_norm, rel=1e-2)
    assert float((step1.theta - plain.theta).norm()) > 0.05 * float((plain.theta - theta1).norm())
    assert stats["wgppi_memory"] == 2
    assert stats["wgppi_current_weight"] == pytest.approx(float(w[1]), rel=1e-12)
    assert stats["wgppi_ess"] == pytest.approx(float(1 / (w**2).sum()), rel=1e-12)
    assert stats["wgppi_min_distance"] == pytest.approx(float(d), rel=1e-12)
    assert entropy == pytest.approx(float(policy.entropy(batch1.dist_old).mean()), rel=1e-12)


def test_stacked_memory_stacks_as_the_memory_does_at_every_append() -> None:
    """Appends of batches of random sizes (the longest evicted, a longer one arriving, one state,
    equal sizes): after each, the kept stack is the memory's own stack of its entries, the same
    values, dtypes and strides, padding included."""
    rng = np.random.default_rng(0)
    sizes = [5, 9, 1, 3, 3, 12, 2, 2, 7, 1, 1, 4, 30, 6, 6]
    for capacity in (1, 3, 5):
        plain, stacked = GradientMemory(capacity), StackedGradientMemory(capacity)
        for n in sizes:
            theta, grad, obs = rng.normal(size=7), rng.normal(size=7), rng.normal(size=(n, 4))
            plain.append(theta, grad, obs)
            stacked.append(torch.from_numpy(theta), grad, torch.from_numpy(obs))
            want, got = plain.stacked(), stacked.stacked()
            for name in ("thetas", "grads", "obs", "lengths"):
                a, b = getattr(want, name), getattr(got, name)
                assert torch.equal(a, b) and a.dtype == b.dtype and a.stride() == b.stride(), name
    with pytest.raises(ValueError, match="empty"):
        StackedGradientMemory(2).stacked()


@pytest.mark.parametrize("distance", ["symmetric_kl", "jensen_shannon"])
def test_stacked_memory_weighs_as_the_memory_does(distance: str) -> None:
    """Twelve WGPPI updates of one policy through a memory of 4 (entries evicted, batches of
    changing sizes): with the kept stack, every step and statistic has the bits it has with
    the memory stacking its entries anew."""
    policy, tr = LinearSoftmax(4, 2), region(0.01)
    divergence = get_divergence(distance, policy)
    runs = []
    for memory in (GradientMemory(4), StackedGradientMemory(4)):
        rng, theta, seen = np.random.default_rng(1), torch.zeros(10, dtype=torch.float64), []
        for n in rng.integers(1, 40, size=12):
            obs = rng.normal(size=(n, 4))
            actions, adv = rng.integers(0, 2, size=n), rng.normal(size=n)
            done = policy_update(
                policy, theta, obs, actions, adv, tr, WGPPISettings(memory, 30.0, divergence)
            )
            theta = done.step.theta
            seen.append((theta.numpy().copy(), done.metrics()))
        runs.append(seen)
    for (a, ma), (b, mb) in zip(*runs, strict=True):
        np.testing.assert_array_equal(a, b)
        assert ma.keys() == mb.keys()
        for key in ma:
            assert ma[key] == mb[key] or (ma[key] != ma[key] and mb[key] != mb[key]), key
    assert sum(m["accepted"] for _, m in runs[1]) >= 6


# -- pruning ------------------------------------------------------------------------------------


def test_options_to_prune_never_takes_the_last_option() -> None:
    alive = np.array([True, True, False, True])
    assert options_to_prune(np.array([0.05, 0.9, 0.0, 0.05]), alive, 0.1) == [0, 3]
    assert options_to_prune(np.array([0.3, 0.4, 0.0, 0.3]), alive, 0.5) == [0, 3]
    assert options_to_prune(np.array([0.5, 0.5, 0.0, 0.0]), alive, 0.1) == [3]
    assert options_to_prune(np.array([0.0, 1.0, 0.0, 0.0]), np.array([0, 1, 0, 0], bool), 1) == []
    assert options_to_prune(np.array([0.25, 0.5, 0.0, 0.25]), alive, 0.25) == []  # not below


def test_prune_waits_for_the_minimum_number_of_gating_updates() -> None:
    gating = GatingSoftmax(2, 3)
    phi = torch.zeros(gating.num_params, dtype=torch.float64)
    phi[-3:] = torch.tensor([3.0, 0.0, -3.0], dtype=torch.float64)  # biases: option 2 starves
    h = Hierarchy(gating, LinearSoftmax(2, 2), phi, [torch.zeros(6, dtype=torch.float64)] * 3)
    states = np.random.default_rng(0).normal(size=(20, 2))
    assert prune(h, states, 0.0, 0, 99) == {}  # threshold 0: off
    assert prune(h, states, 0.01, 5, 4) == {}
    out = prune(h, states, 0.01, 5, 5)
    assert list(out) == [2] and out[2] == pytest.approx(np.exp(-3) / (np.exp(3) + 1 + np.exp(-3)))
    assert h.gating.n_alive == 2 and list(h.gating.alive) == [True, True, False]
    assert list(prune(h, states, 0.9, 5, 6)) == [1] and h.gating.n_alive == 1
    assert prune(h, states, 0.9, 5, 7) == {}


@pytest.mark.parametrize("algo", ["hier", "hier_wgppi"])
def test_a_starved_option_is_pruned_after_the_minimum_gating_updates(tmp_path, algo) -> None:
    """Threshold 0.5 with two options: exactly one goes, at the second gating update, and the
    gating network is not updated again."""
    args = ("algo.prune_threshold=0.5", "algo.prune_min_updates=2")
    args += ("algo.outer_steps=2",) if algo == "hier" else ()  # Alg. 4 has no outer steps
    h, batches, data = train(tmp_path / "p.mcap", algo, 10, *args)
    events, it, updates = data.tables[EVENT], data.iterations, data.tables[UPDATE]
    gate = updates.query("policy == 'gate'")
    assert len(events) == 1 and len(gate) == 2
    assert events["iteration"].iloc[0] == gate["iteration"].iloc[1]
    assert events["gating_updates"].iloc[0] == 2 and events["mean_probability"].iloc[0] < 0.5
    dead, when = int(events["option"].iloc[0]), int(events["iteration"].iloc[0])
    assert list(it["options_alive"]) == [2] * when + [1] * (10 - when)
    assert all(u[dead] == 0 for u in it["option_usage"].iloc[when + 1 :])
    # the mean probability is over the states of the gating batch just updated on, under the
    # updated phi (never changed again): Alg. 3's option-choice states, Alg. 4's buffered steps
    if algo == "hier":
        states = np.stack([b.obs[0] for b in batches[when - 1 : when + 1]])
    else:
        start, end = gate_windows(updates)[1]
        states = concat_episodes(batches).obs[start:end]
    probs = GatingSoftmax(h.sub.obs_dim, 2).dist(h.phi, torch.as_tensor(states)).exp().mean(0)
    assert events["mean_probability"].iloc[0] == pytest.approx(float(probs[dead]), rel=1e-12)
    # the surviving sub-policy keeps learning
    later = updates[updates["iteration"] > when]
    assert set(later["policy"]) == {f"sub{1 - dead}"} and len(later) >= 10 - when - 1


def test_prune_takes_raw_float32_states() -> None:
    """Env observations are float32: ``prune`` casts them to the parameters' float64."""
    gating = GatingSoftmax(2, 3)
    phi = torch.zeros(gating.num_params, dtype=torch.float64)
    phi[-3:] = torch.tensor([3.0, 0.0, -3.0], dtype=torch.float64)
    states = np.random.default_rng(1).normal(size=(10, 2))
    got = prune(
        Hierarchy(gating, LinearSoftmax(2, 2), phi, []), states.astype(np.float32), 0.01, 1, 1
    )
    assert list(got) == [2] and got[2] == pytest.approx(np.exp(-3) / (np.exp(3) + 1 + np.exp(-3)))


def test_hier_metrics_of_a_one_step_batch_of_float32_states() -> None:
    """Usage is the fraction of the batch's steps per option (here 1 of 1); the gating entropy
    is that of ``softmax(phi^T s + b)`` at the (float32) state."""
    gating = GatingSoftmax(2, 3)
    phi = torch.tensor([0.5, -1.0, 0.0, 0.2, 0.3, -0.4, 1.0, 0.0, -1.0], dtype=torch.float64)
    h = Hierarchy(gating, LinearSoftmax(2, 2), phi, [])
    state = np.array([[0.7, -1.3]], dtype=np.float32)
    batch = Episodes(state, np.zeros(1, np.int64), np.ones(1), np.array([1]), np.array([True]))
    metrics = hier_metrics(h, batch, np.array([2]))
    logits = state[0].astype(np.float64) @ phi[:6].numpy().reshape(2, 3) + phi[6:].numpy()
    p = np.exp(logits - logits.max()) / np.exp(logits - logits.max()).sum()
    assert metrics["option_usage"] == [0.0, 0.0, 1.0] and metrics["options_alive"] == 3
    assert metrics["gating_entropy"] == pytest.approx(float(-(p * np.log(p)).sum()), rel=1e-12)


def test_update_log_makes_one_prune_event_per_option() -> None:
    gating = GatingSoftmax(2, 3)
    phi = torch.zeros(gating.num_params, dtype=torch.float64)
    obs = np.random.default_rng(0).normal(size=(12, 2))
    done = policy_update(gating, phi, obs, np.arange(12) % 3, 1.0 + obs[:, 0], region(0.01))
    log = UpdateLog(3)
    log.add(3, 90, 3, done, 12)
    log.add(4, 120, 3, done, 12)
    assert [r[0] for r in log.records()] == [UPDATE, UPDATE]
    log.pruned(4, 120, {2: 0.01, 0: 0.03}, 1)
    common = {"iteration": 4, "env_steps": 120, "event": "prune", "gating_updates": 2}
    assert log.records() == [
        (EVENT, {**common, "option": 2, "mean_probability": 0.01, "options_alive": 1}),
        (EVENT, {**common, "option": 0, "mean_probability": 0.03, "options_alive": 1}),
    ]
    log.pruned(5, 150, {}, 1)
    assert log.records() == []


def test_gating_wgppi_step_after_pruning_leaves_the_dead_option_alone() -> None:
    """Memory entries from before the pruning carry gradient on the dead option's parameters;
    the masked step must not move them (the masked Fisher has no curvature there)."""
    g = torch.Generator().manual_seed(0)
    gating = GatingSoftmax(3, 3)
    memory = GradientMemory(5)
    settings = WGPPISettings(memory, 50.0, get_divergence("symmetric_kl", gating))
    tr = region(0.01)
    phi = torch.zeros(gating.num_params, dtype=torch.float64)
    obs = torch.randn(40, 3, generator=g, dtype=torch.float64).numpy()
    q = torch.rand(40, generator=g, dtype=torch.float64).numpy()
    opts = np.arange(40) % 3
    step, _, _ = update(gating, phi, obs, opts, q, tr, settings)
    pruned = gating.without([1])
    live, mask = opts != 1, pruned.param_mask()
    dead = mask == 0
    assert step.accepted and (memory.entries[0].grad[dead] != 0).all()
    step2, _, stats = update(
        pruned, step.theta, obs[live], opts[live], q[live], tr, settings, grad_mask=mask
    )
    assert step2.accepted and stats["wgppi_memory"] == 2
    assert step2.theta[dead].equal(step.theta[dead]) and not step2.theta.equal(step.theta)


def test_hier_wgppi_gating_steps_after_a_pruning_leave_the_dead_option_alone(tmp_path) -> None:
    """K = 3 with one option pruned at the first gating update: the later gating WGPPI steps,
    whose memory holds gradient on the dead option's parameters, move only the alive ones."""
    args = ("algo.options=3", "algo.prune_threshold=0.33", "algo.prune_min_updates=1")
    first, _, _ = train(tmp_path / "1.mcap", "hier_wgppi", 1, *args)
    h, _, data = train(tmp_path / "6.mcap", "hier_wgppi", 6, *args)
    events = data.tables[EVENT]
    gate = data.tables[UPDATE].query("policy == 'gate'")
    assert list(events["iteration"]) == [0] and list(h.gating.alive) == list(first.gating.alive)
    assert h.gating.n_alive == 2 and (gate["iteration"] > 0).sum() >= 5
    assert gate.loc[gate["iteration"] > 0, "accepted"].sum() >= 4
    dead = first.gating.param_mask() == 0
    assert h.phi[dead].equal(first.phi[dead]) and not h.phi[~dead].equal(first.phi[~dead])


# -- config and end-to-end runs -----------------------------------------------------------------


BAD_VALUES = (
    ("hier", "algo.options=0"),
    ("hier", "algo.delta_sub=0"),
    ("hier", "algo.outer_steps=0"),
    ("hier", "algo.option_choice=all"),
    ("hier", "algo.prune_threshold=1"),
    ("hier_wgppi", "algo.gate_buffer=0"),
    ("hier_wgppi", "algo.record_steps=0"),
    ("hier_wgppi", "algo.distance=wasserstein2"),
)


@pytest.mark.parametrize(("algo", "override"), BAD_VALUES)
def test_bad_hier_values_are_rejected(tmp_path, algo: str, override: str) -> None:
    with pytest.raises(ConfigError, match=override.split("=")[0]):
        run(make_cfg(f"algo={algo}", override), tmp_path, progress=False)
    assert not (tmp_path / METRICS_FILE).exists()


ITERATION_FIELDS = {
    "option_usage",
    "update_counts",
    "gating_entropy",
    "updated_policy",
    "options_alive",
    "kl",
    "accepted",
    "surrogate_before",
    "surrogate_after",
    "step_size",
    "backtracks",
    "grad_norm",
    "entropy",
}


@pytest.mark.parametrize(
    ("algo", "env"), [("hier", "cartpole"), ("hier_wgppi", "cartpole"), ("hier_wgppi", "swimmer")]
)
def test_tiny_run_logs_the_hierarchical_metrics(tmp_path, algo: str, env: str) -> None:
    args = ("iterations=6", "env.max_episode_steps=30")
    args += (
        ("algo.batch_steps=60", "algo.outer_steps=2")
        if algo == "hier"
        else ("algo.record_steps=60",)
    )
    run(make_cfg(f"algo={algo}", f"env={env}", "algo.options=3", *args), tmp_path, progress=False)
    data = read_run(tmp_path / METRICS_FILE)
    it, updates = data.iterations, data.tables[UPDATE]
    assert set(it.columns) >= ITERATION_FIELDS
    assert all(len(u) == 3 and sum(u) == pytest.approx(1) for u in it["option_usage"])
    counts = updates.groupby("policy_index").size().reindex(range(4), fill_value=0).tolist()
    assert it["update_counts"].iloc[-1] == counts
    per_policy = updates.groupby("policy_index")["policy_updates"]
    assert (per_policy.max() == per_policy.size()).all()
    assert set(updates["iteration"]) <= set(it["iteration"])
    for _, row in it.iterrows():
        mine = updates[updates["iteration"] == row["iteration"]]
        named = ",".join(dict.fromkeys(mine["policy"])) or "none"
        assert row["updated_policy"] == named
        if len(mine):
            assert row["kl"] == mine["kl"].iloc[-1]
        else:
            assert np.isnan(row["kl"]) and np.isnan(row["grad_norm"])
    assert ((it["gating_entropy"] > 0) & (it["gating_entropy"] <= np.log(3) + 1e-12)).all()
    assert (updates.loc[updates["accepted"], "kl"] <= 0.001 + 1e-12).all()


def test_alg3s_m_counts_whole_episodes_by_default(tmp_path) -> None:
    """Each outer step is exactly ``batch_episodes`` episodes, whatever their lengths (Alg. 3
    line 6: "If done: reset environment, j++"); a seed group plays what each seed plays alone."""
    args = ("algo=hier", "iterations=6", "algo.batch_episodes=3")
    run(make_cfg(*args, "seed=1"), tmp_path / "h", progress=False)
    it = read_run(tmp_path / "h" / METRICS_FILE).iterations
    assert (it["batch_episodes"] == 3).all() and it["batch_steps"].nunique() > 1
    from hrl_trpo.app.run import run_group

    run_group([make_cfg(*args, f"seed={s}") for s in (0, 1)], [tmp_path / "g0", tmp_path / "g1"])
    grouped = read_run(tmp_path / "g1" / METRICS_FILE).iterations
    for col in ("batch_steps", "return_mean", "kl"):
        np.testing.assert_array_equal(grouped[col].to_numpy(), it[col].to_numpy(), err_msg=col)
