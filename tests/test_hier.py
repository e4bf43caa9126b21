"""Hierarchical TRPO (Alg. 3 and 4): which parameters each update moves and by how much, buffers,
option-choice records, the K = 1 reduction to vanilla TRPO, pruning, and end-to-end logs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

from hrl_trpo import hier
from hrl_trpo.cli import CONF_DIR
from hrl_trpo.config import ConfigError
from hrl_trpo.envs.make import make_env
from hrl_trpo.hier import (
    Hierarchy,
    SampleBuffer,
    fill_buffers,
    option_choices,
    options_to_prune,
    prune,
)
from hrl_trpo.core.hier_policy import GatingSoftmax
from hrl_trpo.logs.mcaplog import RunData, RunLog, read_run
from hrl_trpo.core.policies import DTYPE, LinearSoftmax
from hrl_trpo.logs.recorder import Recorder
from hrl_trpo.run import METRICS_FILE, run
from hrl_trpo.envs.sampler import Episodes, discounted_returns

TRAIN = {"hier": hier.train_hier, "hier_wgppi": hier.train_hier_wgppi}
CORE = ("return_mean", "kl", "surrogate_before", "surrogate_after", "step_size", "entropy")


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
    env = make_env(cfg.env)
    env.reset(seed=0)
    with RunLog(path, {}, "") as runlog:
        rec = Capture(runlog, iterations)
        h = TRAIN[algo](cfg, env, np.random.default_rng(0), torch.Generator().manual_seed(0), rec)
    env.close()
    return h, rec.batches, read_run(path)


def blocks(h: Hierarchy) -> list[torch.Tensor]:
    return [*h.thetas, h.phi]


def mean_kl(policy, old: torch.Tensor, new: torch.Tensor, obs: np.ndarray) -> float:
    x = torch.as_tensor(obs, dtype=DTYPE)
    return float(policy.kl(policy.dist(old, x), policy.dist(new, x)).mean())


# -- Alg. 3 -------------------------------------------------------------------------------------


def test_hier_updates_move_only_the_named_policy_within_its_trust_region(tmp_path) -> None:
    """Runs of n and n + 1 outer steps from the same seed differ only by outer step n's updates."""
    args = ("algo.outer_steps=2", "algo.delta_sub=0.002", "algo.delta_option=0.003")
    runs = [train(tmp_path / f"{n}.mcap", "hier", n, *args) for n in range(1, 6)]
    h, batches, data = runs[-1]
    updates = data.tables[hier.UPDATE]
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
        gate = data.tables[hier.UPDATE].query("policy == 'gate'")
        assert list(gate["iteration"]) == [2, 5]
        expected = [
            sum(len(b.lengths) if per_step else 1 for b in batches[i : i + 3]) for i in (0, 3)
        ]
        assert list(gate["samples"]) == expected


def test_hier_with_one_option_is_vanilla_trpo(tmp_path) -> None:
    common = ("seed=4", "iterations=8", "algo.batch_steps=300")
    hier_args = ("algo=hier", "algo.options=1", "algo.delta_sub=0.01", "algo.outer_steps=3")
    run(make_cfg(*hier_args, *common), tmp_path / "h", progress=False)
    run(make_cfg("algo=vanilla", "algo.delta=0.01", *common), tmp_path / "v", progress=False)
    h = read_run(tmp_path / "h" / METRICS_FILE).iterations
    v = read_run(tmp_path / "v" / METRICS_FILE).iterations
    for col in (*CORE, "batch_steps", "accepted", "grad_norm", "backtracks"):
        np.testing.assert_array_equal(h[col].to_numpy(), v[col].to_numpy(), err_msg=col)
    assert (h["updated_policy"] == "sub0").all() and h["accepted"].any()
    assert h["update_counts"].iloc[-1] == [8, 0]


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


def test_hier_wgppi_updates_move_only_the_updated_policies(tmp_path) -> None:
    args = ("algo.sub_buffer=40", "algo.gate_buffer=30", "algo.batch_steps=60")
    runs = [train(tmp_path / f"{n}.mcap", "hier_wgppi", n, *args) for n in range(1, 5)]
    updates = runs[-1][2].tables[hier.UPDATE]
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


def test_hier_wgppi_buffers_hold_every_sample_once(tmp_path) -> None:
    """Each update takes >= threshold samples; what is left at the end is below the threshold,
    so every buffer fired at the first episode end at which it was full."""
    args = ("algo.sub_buffer=40", "algo.gate_buffer=70", "algo.batch_steps=50", "algo.memory=3")
    _, batches, data = train(tmp_path / "b.mcap", "hier_wgppi", 8, *args)
    it, updates = data.iterations, data.tables[hier.UPDATE]
    steps = np.array([b.steps for b in batches])
    per_option = (np.array(it["option_usage"].tolist()) * steps[:, None]).round().sum(0)
    taken = updates.groupby("policy_index")["samples"].sum().reindex(range(3), fill_value=0)
    left = np.append(per_option, steps.sum()) - taken.to_numpy()
    assert ((left >= 0) & (left < [40, 40, 70])).all()
    thresholds = updates["policy_index"].map({0: 40, 1: 40, 2: 70})
    assert (updates["samples"] >= thresholds).all()
    for _, mine in updates.groupby("policy_index"):
        assert list(mine["wgppi_memory"]) == [min(i + 1, 3) for i in range(len(mine))]
    assert updates["wgppi_current_weight"].iloc[0] == 1.0
    assert it["wgppi_ess"].notna().any() and (updates["wgppi_ess"] >= 1).all()


# -- pruning ------------------------------------------------------------------------------------


def test_options_to_prune_never_takes_the_last_option() -> None:
    alive = np.array([True, True, False, True])
    assert options_to_prune(np.array([0.05, 0.9, 0.0, 0.05]), alive, 0.1) == [0, 3]
    assert options_to_prune(np.array([0.3, 0.4, 0.0, 0.3]), alive, 0.5) == [0, 3]
    assert options_to_prune(np.array([0.5, 0.5, 0.0, 0.0]), alive, 0.1) == [3]
    assert options_to_prune(np.array([0.0, 1.0, 0.0, 0.0]), np.array([0, 1, 0, 0], bool), 1) == []


def test_prune_waits_for_the_minimum_number_of_gating_updates() -> None:
    gating = GatingSoftmax(2, 3)
    phi = torch.zeros(gating.num_params, dtype=DTYPE)
    phi[-3:] = torch.tensor([3.0, 0.0, -3.0], dtype=DTYPE)  # biases: option 2 starves
    h = Hierarchy(gating, LinearSoftmax(2, 2), phi, [torch.zeros(6, dtype=DTYPE)] * 3)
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
    args = ("algo.outer_steps=2", "algo.prune_threshold=0.5", "algo.prune_min_updates=2")
    _, _, data = train(tmp_path / "p.mcap", algo, 10, *args)
    events, it = data.tables[hier.EVENT], data.iterations
    gate = data.tables[hier.UPDATE].query("policy == 'gate'")
    assert len(events) == 1 and len(gate) == 2
    assert events["iteration"].iloc[0] == gate["iteration"].iloc[1]
    assert events["gating_updates"].iloc[0] == 2 and events["mean_probability"].iloc[0] < 0.5
    dead, when = int(events["option"].iloc[0]), int(events["iteration"].iloc[0])
    assert list(it["options_alive"]) == [2] * when + [1] * (10 - when)
    assert all(u[dead] == 0 for u in it["option_usage"].iloc[when + 1 :])


def test_gating_wgppi_step_after_pruning_leaves_the_dead_option_alone() -> None:
    """Memory entries from before the pruning carry gradient on the dead option's parameters;
    the masked step must not move them (the masked Fisher has no curvature there)."""
    g = torch.Generator().manual_seed(0)
    gating = GatingSoftmax(3, 3)
    memory = hier.GradientMemory(5)
    settings = hier.WGPPISettings(memory, 50.0, hier.get_divergence("symmetric_kl", gating))
    tr = hier.TrustRegion(0.01)
    phi = torch.zeros(gating.num_params, dtype=DTYPE)
    obs = torch.randn(40, 3, generator=g, dtype=DTYPE).numpy()
    q = torch.rand(40, generator=g, dtype=DTYPE).numpy()
    opts = np.arange(40) % 3
    step, _, _ = hier.policy_update(gating, phi, obs, opts, q, tr, settings)
    pruned = gating.without([1])
    live, mask = opts != 1, pruned.param_mask()
    dead = mask == 0
    assert step.accepted and (memory.entries[0].grad[dead] != 0).all()
    step2, _, stats = hier.policy_update(
        pruned, step.theta, obs[live], opts[live], q[live], tr, settings, grad_mask=mask
    )
    assert step2.accepted and stats["wgppi_memory"] == 2
    assert step2.theta[dead].equal(step.theta[dead]) and not step2.theta.equal(step.theta)


# -- config and end-to-end runs -----------------------------------------------------------------


BAD_VALUES = (
    "algo.options=0",
    "algo.delta_sub=0",
    "algo.outer_steps=0",
    "algo.gate_buffer=0",
    "algo.option_choice=all",
    "algo.prune_threshold=1",
    "algo.distance=wasserstein2",
)


@pytest.mark.parametrize("override", BAD_VALUES)
def test_bad_hier_values_are_rejected(tmp_path, override: str) -> None:
    with pytest.raises(ConfigError, match=override.split("=")[0]):
        run(make_cfg("algo=hier", override), tmp_path, progress=False)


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
    args = ("iterations=6", "algo.batch_steps=60", "env.max_episode_steps=30", "algo.outer_steps=2")
    run(make_cfg(f"algo={algo}", f"env={env}", "algo.options=3", *args), tmp_path, progress=False)
    data = read_run(tmp_path / METRICS_FILE)
    it, updates = data.iterations, data.tables[hier.UPDATE]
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
            assert row["kl"] == mine["kl"].iloc[-1] or np.isnan(row["kl"])
    assert ((it["gating_entropy"] > 0) & (it["gating_entropy"] <= np.log(3) + 1e-12)).all()
    assert (updates.loc[updates["accepted"], "kl"] <= 0.001 + 1e-12).all()
