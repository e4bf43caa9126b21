"""Updates taken together: several policies' TRPO updates in one call (Alg. 4's sub-policies
and gating network, the seeds of a group), each with the bits it has alone; the sampler's
episodes handed over a stretch of steps at a time; a memory whose every entry is at the
current parameters weighed without distances."""

from __future__ import annotations

import copy

import numpy as np
import pandas as pd
import pytest
import torch
from hydra import compose, initialize_config_dir

from hrl_trpo.app.cli import CONF_DIR
from hrl_trpo.app.run import METRICS_FILE, run, run_group
from hrl_trpo.core import update as update_module
from hrl_trpo.core.distances import get_divergence, policy_distances
from hrl_trpo.core.hier_policy import GatingSoftmax
from hrl_trpo.core.hierarchy import StackedGradientMemory
from hrl_trpo.core.policies import LinearSoftmax
from hrl_trpo.core.update import UpdateRequest, WGPPISettings, policy_update, take_updates
from hrl_trpo.core.wgppi import proximity, proximity_weights, weighted_gradient, wgppi_gradient
from hrl_trpo.envs.sampler import Sampler, fault
from hrl_trpo.envs.vector import GymVector
from hrl_trpo.learners import hier_wgppi
from hrl_trpo.learners.base import default_trust_region as region
from hrl_trpo.logs.mcaplog import read_run

TIMING = ("wall_time", "sample_seconds", "update_seconds")


def _requests(seed: int) -> list[UpdateRequest]:
    """A mix as Alg. 4's seeds make them: sub-policies and gating networks with WGPPI memories
    holding earlier batches, a pruned gate with its mask, a plain step, another delta."""
    rng = np.random.default_rng(seed)
    sub, gate, pruned = LinearSoftmax(4, 2), GatingSoftmax(4, 2), GatingSoftmax(4, 3, [1, 0, 1])
    kl = get_divergence("symmetric_kl", sub)
    out = []
    for k, (policy, delta, memory) in enumerate(
        [
            (sub, 1e-3, 5),
            (gate, 1e-3, 5),
            (sub, 1e-3, 1),
            (pruned, 1e-3, 3),
            (sub, 1e-3, 0),
            (sub, 1e-2, 4),
            (gate, 1e-3, 5),
        ]
    ):
        n = int(rng.integers(30, 120))
        obs = rng.normal(size=(n, 4))
        actions = rng.integers(0, policy.n_actions, n)
        if policy is pruned:
            actions = np.where(actions == 1, 0, actions)
        theta = torch.as_tensor(rng.normal(size=policy.num_params) * 0.2)
        mask = policy.param_mask() if policy is pruned else None
        wgppi = None
        if memory:
            wgppi = WGPPISettings(StackedGradientMemory(memory), 50.0, kl)
            for _ in range(k % 3 + 1):  # earlier batches, some at other parameters
                m = int(rng.integers(20, 90))
                other = theta + torch.as_tensor(rng.normal(size=policy.num_params) * 0.05)
                wgppi.memory.append(other, rng.normal(size=policy.num_params),
                                    rng.normal(size=(m, 4)))  # fmt: skip
        adv = rng.normal(size=n) + 1.0
        out.append(UpdateRequest(policy, theta, obs, actions, adv, region(delta), wgppi, mask))
    return out


def _alone(request: UpdateRequest):
    r = request
    return policy_update(r.policy, r.theta, r.obs, r.actions, r.advantages, r.tr, r.wgppi,
                         r.grad_mask)  # fmt: skip


def _same_memory(a: StackedGradientMemory, b: StackedGradientMemory) -> None:
    assert len(a) == len(b)
    for x, y in zip(a.entries, b.entries, strict=True):
        for field in ("theta", "grad", "obs"):
            np.testing.assert_array_equal(getattr(x, field), getattr(y, field))


def test_updates_taken_together_are_the_updates_taken_alone(monkeypatch) -> None:
    """Seven requests of three seeds' worth, in one list: every step's parameters, metrics,
    entropy and WGPPI statistics, and every memory after, are those of the request alone,
    bit for bit, while the compatible ones step in fewer backend calls than requests."""
    requests = [r for seed in range(3) for r in _requests(seed)]
    alone = copy.deepcopy(requests)
    calls = []
    real = update_module.step_maths
    monkeypatch.setattr(update_module, "step_maths",
                        lambda *a: calls.append(len(a[1])) or real(*a))  # fmt: skip
    together = take_updates(requests)
    assert len(calls) < len(requests) and max(calls) >= 6
    monkeypatch.setattr(update_module, "step_maths", real)
    for got, request in zip(together, alone, strict=True):
        want = _alone(request)
        assert torch.equal(got.step.theta, want.step.theta)
        assert got.metrics() == want.metrics()
        assert got.step.accepted == want.step.accepted
    for a, b in zip(requests, alone, strict=True):
        if a.wgppi is not None:
            _same_memory(a.wgppi.memory, b.wgppi.memory)
    assert any(u.step.accepted for u in together)


def test_a_memory_at_the_current_parameters_weighs_as_its_distances_say() -> None:
    """Every entry at the current parameters (a memory of one, or rejected steps): the
    weighting skips the distances, and gives the bits of weighing with them."""
    policy = LinearSoftmax(4, 2)
    kl = get_divergence("symmetric_kl", policy)
    rng = np.random.default_rng(4)
    theta = torch.as_tensor(rng.normal(size=10))
    for size in (1, 3):
        memory = StackedGradientMemory(5)
        for _ in range(size):
            memory.append(
                theta, rng.normal(size=10), rng.normal(size=(int(rng.integers(5, 40)), 4))
            )
        got = wgppi_gradient(policy, memory, 50.0, kl)
        mem = memory.stacked()
        obs_n = mem.obs[-1, : mem.lengths[-1]]
        d = policy_distances(policy, kl, theta, obs_n, mem.thetas, mem.obs, mem.lengths)
        d = proximity(d, (mem.thetas == theta).all(-1))
        w = proximity_weights(d, 50.0)
        for a, b in ((got.distances, d), (got.weights, w),
                     (got.grad, weighted_gradient(w, mem.grads))):  # fmt: skip
            assert a.dtype == b.dtype == torch.float64 and torch.equal(a, b)
            assert not torch.signbit(a).any() or torch.equal(torch.signbit(a), torch.signbit(b))
        assert torch.equal(got.weights, torch.full((size,), 1.0 / size, dtype=torch.float64))


def test_stretches_hand_over_the_episodes_iterating_yields(make_cartpole) -> None:
    """Six runs on CartPole: the episodes in stretch lists are, in order, those iterating the
    same sampler yields; some lists hold the episodes of several runs, no list two of one."""

    def episodes(by_stretch: bool):
        venv = GymVector([make_cartpole(s) for s in range(6)])
        policy = LinearSoftmax(4, 2)
        acts = [
            policy.batch_actor(torch.zeros(10, dtype=torch.float64), np.random.default_rng(s))
            for s in range(6)
        ]
        sampler = Sampler(venv, acts, 400, np.arange(6))
        return list(sampler.stretches()) if by_stretch else list(sampler)

    lists, flat = episodes(True), episodes(False)
    assert [(r, e.steps) for ready in lists for r, e, _ in ready] == [(r, e.steps) for r, e in flat]
    for (_, a, why), (_, b) in zip((x for ready in lists for x in ready), flat, strict=True):
        np.testing.assert_array_equal(a.obs, b.obs)
        assert why is None and fault(a) is None  # CartPole's episodes are all good
    assert max(len(ready) for ready in lists) > 1
    assert all(len({r for r, _, _ in ready}) == len(ready) for ready in lists)


def _cfg(*overrides: str):
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose("config", overrides=["experiment=fig4_2", *overrides])


def test_fig4_2_seeds_updating_together_log_what_they_log_alone(tmp_path, monkeypatch) -> None:
    """A group of Fig. 4.2's three arms (Alg. 3 with a gating update every 3 outer steps,
    Alg. 4 and its control): Alg. 4's episode ends of several seeds observed in one call and
    Alg. 3's outer steps updated in one call, and each seed logs exactly, every float to the
    bit, what it logs alone (timings aside)."""
    sizes = []
    real = hier_wgppi.HierWGPPILearner.observe_together

    def counted(learners, *args):
        sizes.append(len(learners))
        return real(learners, *args)

    monkeypatch.setattr(hier_wgppi.HierWGPPILearner, "observe_together", staticmethod(counted))
    arms = {"hier": ["algo.outer_steps=3"], "hier_wgppi": [], "hier_wgppi_control": []}
    runs = [(a, s) for a in arms for s in (0, 1, 2, 3)]
    cfgs = [_cfg(f"algo={a}", f"seed={s}", "iterations=8", *arms[a]) for a, s in runs]
    results = run_group(cfgs, [tmp_path / f"g{k}" for k in range(len(runs))])
    assert not any(isinstance(r, BaseException) for r in results), results
    assert max(sizes) > 1
    for k, cfg in enumerate(cfgs):
        run(cfg, tmp_path / f"a{k}", progress=False)
        alone, grouped = (read_run(tmp_path / f"{x}{k}" / METRICS_FILE) for x in "ag")
        assert alone.tables.keys() == grouped.tables.keys()
        for topic, table in alone.tables.items():
            drop = [c for c in TIMING if c in table]
            got, want = grouped.tables[topic].drop(columns=drop), table.drop(columns=drop)
            pd.testing.assert_frame_equal(got, want, check_exact=True, obj=topic)
        assert len(grouped.tables["/update"]) > 8


@pytest.mark.parametrize("gate_due", [True, False])
def test_alg3_outer_steps_of_several_seeds_update_together(tmp_path, gate_due) -> None:
    """Alg. 3 seeds of a group update in one call: with and without a gating update due."""
    steps = "algo.outer_steps=2" if gate_due else "algo.outer_steps=50"
    cfgs = [_cfg("algo=hier", f"seed={s}", "iterations=2", steps) for s in (5, 6)]
    run_group(cfgs, [tmp_path / f"g{s}" for s in (5, 6)])
    for s, cfg in zip((5, 6), cfgs, strict=True):
        run(cfg, tmp_path / f"a{s}", progress=False)
        a, g = (read_run(tmp_path / f"{x}{s}" / METRICS_FILE).tables["/update"] for x in "ag")
        pd.testing.assert_frame_equal(g, a, check_exact=True)
        assert (a["policy"] == "gate").any() == gate_due
