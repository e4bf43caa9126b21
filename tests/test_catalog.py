"""The report's figure catalog against the thesis: each figure's envs, methods, which method is
the variant (the thesis's new method) and which the reference (its baseline), the caption and its
parameters, the number of runs, and the claim; and the experiment presets against both. The
figures beyond the thesis (chapter 3's methods with PPO and REINFORCE) against the thesis's
settings and criteria for the same methods.

The thesis's words and numbers are written here as constants, not read from the catalog."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from hrl_trpo.app.cli import CONF_DIR
from hrl_trpo.envs import puddle
from hrl_trpo.report import stats
from hrl_trpo.report.build import _pairs
from hrl_trpo.report.catalog import (
    CRITERIA,
    ENDS_BETTER,
    FASTER,
    FIGURES,
    PERFORMS_BETTER,
    PRIMARY,
    RETURN_RANGES,
    SESOI_FRACTION,
    figure_spec,
)
from hrl_trpo.report.load import method_label


@dataclass(frozen=True)
class Thesis:
    """One thesis figure as the thesis gives it."""

    envs: tuple[str, ...]
    methods: frozenset[str]
    reference: str | None
    variants: tuple[str, ...]
    runs: int
    parameters: dict[str, float | int]  # config key -> thesis value
    caption_numbers: tuple[str, ...]  # how the caption writes them
    claim: tuple[str, ...] = ()  # the criteria the claim's words need
    claim_words: tuple[str, ...] = ()
    caption: str | None = None  # verbatim, where the thesis caption is quoted
    control: str | None = None  # our control arm, beyond the thesis (Fig. 4.2)
    control_differs: tuple[str, ...] = ()  # the thesis parameters the control arm changes


WGPPI = {"algo.delta": 0.001, "algo.beta": 500, "algo.memory": 50}


def _wgppi(env: str, batch: int) -> Thesis:
    """Figs. 3.2-3.4: WGPPI (the thesis's method) against vanilla TRPO, 50 paired runs each."""
    return Thesis(
        envs=(env,),
        methods=frozenset({"wgppi", "vanilla"}),
        reference="vanilla",
        variants=("wgppi",),
        runs=50,
        parameters={"algo.batch_steps": batch, **WGPPI},
        caption_numbers=(str(batch), "β = 500", "δ = 0.001"),
        claim=(FASTER,),
        claim_words=("WGPPI", "converges faster", "vanilla TRPO"),
    )


THESIS: dict[str, Thesis] = {
    "fig2_3": Thesis(
        envs=("Swimmer",),  # Swimmer-v1 in the thesis (gym); the gymnasium version differs
        methods=frozenset({"vanilla"}),
        reference=None,
        variants=(),
        runs=10,
        parameters={"algo.batch_steps": 10000, "algo.delta": 0.01, "policy.hidden_units": 10},
        caption_numbers=("δ = 0.01", "10000 time steps", "hidden nodes is set to be 10"),
        caption=(
            "The above learning is obtained with δ = 0.01 and the parameters are updated after "
            "every 10000 time steps, the hidden nodes is set to be 10."
        ),
    ),
    "fig3_1": Thesis(
        envs=("CartPole-v0", "CartPole-v1", "Acrobot-v1"),
        methods=frozenset({"knn", "vanilla"}),
        reference="vanilla",
        variants=("knn",),
        runs=50,
        parameters={"algo.batch_steps": 5000, "algo.k": 50, "algo.alpha": 10, "algo.delta": 0.01},
        caption_numbers=(
            "5000 time steps",
            "nearest neighbor is chosen to be 50",
            "α = 10",
            "δ = 0.01",
        ),
        # the KNN baseline improves over vanilla TRPO: it converges faster and ends better
        claim=(FASTER, ENDS_BETTER),
        claim_words=("KNN", "converges faster", "vanilla TRPO"),
        caption=(
            "The policy update is performed after every 5000 time steps, the number of nearest "
            "neighbor is chosen to be 50, α = 10, δ = 0.01."
        ),
    ),
    "fig3_2": _wgppi("CartPole-v0", 100),
    "fig3_3": _wgppi("CartPole-v1", 250),
    "fig3_4": _wgppi("Acrobot-v1", 200),
    "fig4_2": Thesis(
        envs=("CartPole-v0",),
        methods=frozenset({"hier_wgppi", "hier_wgppi_control", "hier"}),
        reference="hier",
        variants=("hier_wgppi", "hier_wgppi_control"),
        runs=25,
        control="hier_wgppi_control",
        control_differs=("algo.memory",),
        parameters={
            "algo.options": 2,
            "algo.sub_buffer": 100,
            "algo.gate_buffer": 50,
            "algo.delta_sub": 0.001,
            "algo.delta_option": 0.001,
            "algo.memory": 50,
            "algo.beta": 50,
        },
        caption_numbers=(
            "options is initialized to be 2",
            "hits 100",
            "hits 50",
            "10^-3",
            "fixed to be 50",
            "alpha size of 50",
        ),
        claim=(PERFORMS_BETTER,),
        claim_words=("WGPPI", "hierarchical TRPO"),
    ),
}
KEYS = sorted(THESIS)


def test_the_catalog_has_every_thesis_figure() -> None:
    assert set(THESIS) <= set(FIGURES)
    for key in THESIS:
        assert figure_spec(key) is FIGURES[key]


@pytest.mark.parametrize("key", KEYS)
def test_the_thesis_method_is_the_variant_and_its_baseline_the_reference(key: str) -> None:
    spec, thesis = FIGURES[key], THESIS[key]
    assert tuple(e.split("-")[0] if key == "fig2_3" else e for e in spec.envs) == thesis.envs
    assert len(spec.methods) == len(thesis.methods) and set(spec.methods) == thesis.methods
    assert spec.reference == thesis.reference
    assert spec.variants == thesis.variants
    assert spec.thesis_seeds == thesis.runs
    # the pairs the report tests: every variant against the reference, never the other way,
    # and the thesis's variant against our control arm, where there is one
    expected = [(v, thesis.reference) for v in thesis.variants]
    expected += [(v, thesis.control) for v in thesis.variants if thesis.control not in (None, v)]
    assert spec.control == thesis.control
    assert _pairs(spec, sorted(thesis.methods)) == expected


@pytest.mark.parametrize("key", KEYS)
def test_caption_parameters_carry_the_thesis_values(key: str) -> None:
    spec, thesis = FIGURES[key], THESIS[key]
    assert {p.key: p.thesis for p in spec.parameters} == thesis.parameters
    assert len({p.label for p in spec.parameters}) == len(spec.parameters)
    for p in spec.parameters:
        assert type(p.thesis) is type(thesis.parameters[p.key]), p


@pytest.mark.parametrize("key", KEYS)
def test_captions_give_the_thesis_numbers(key: str) -> None:
    spec, thesis = FIGURES[key], THESIS[key]
    if thesis.caption is not None:
        assert spec.caption == thesis.caption
    for words in thesis.caption_numbers:
        assert words in spec.caption, words
    if len(spec.envs) == 1:
        assert spec.envs[0].split("-")[0] in spec.title


@pytest.mark.parametrize("key", KEYS)
def test_claims_and_their_criteria(key: str) -> None:
    spec, thesis = FIGURES[key], THESIS[key]
    if not thesis.claim:
        assert spec.claim is None
        return
    assert spec.claim is not None and spec.claim.criteria == thesis.claim
    for words in thesis.claim_words:
        assert words in spec.claim.text, words


def test_criteria_read_the_metrics_the_report_defines() -> None:
    assert CRITERIA == {
        FASTER: ("auc", "iters_to_threshold"),
        ENDS_BETTER: ("final",),
        PERFORMS_BETTER: ("final", "auc"),
    }
    assert set(PRIMARY) == set(CRITERIA)
    for name, metrics in CRITERIA.items():
        assert PRIMARY[name] == metrics[0] and PRIMARY[name] in stats.METRICS


def test_each_criterion_is_decided_by_the_metric_its_words_name() -> None:
    """ "Converges faster": the area under the learning curve (how soon the return rises, over
    the whole run); "ends better" and "performs better": the final return."""
    assert PRIMARY == {FASTER: "auc", ENDS_BETTER: "final", PERFORMS_BETTER: "final"}


# Each env's return range: what an episode can return (CartPole +1 a step to its limit,
# Acrobot -1 a step to its limit) or, for Swimmer and the puddle world, a reading.
RANGES = {
    "CartPole-v0": (0.0, 200.0),
    "CartPole-v1": (0.0, 500.0),
    "Acrobot-v1": (-500.0, 0.0),
    "Swimmer-v5": (0.0, 360.0),
    "PuddleWorld-v0": (-200.0, 0.0),
}


def test_every_env_of_a_figure_has_a_return_range_and_each_claim_a_margin() -> None:
    assert RETURN_RANGES == RANGES
    assert {e for spec in FIGURES.values() for e in spec.envs} | {puddle.ENV_ID} == set(RANGES)
    assert SESOI_FRACTION == 0.05
    claims = [c for spec in FIGURES.values() for c in (spec.claim, spec.control_claim) if c]
    assert len(claims) == 10 and all(c.sesoi_fraction == SESOI_FRACTION for c in claims)
    claim = FIGURES["fig3_1"].claim
    margins = {env: claim.margin(env) for env in FIGURES["fig3_1"].envs}
    assert margins == {"CartPole-v0": 10.0, "CartPole-v1": 25.0, "Acrobot-v1": 25.0}
    assert FIGURES["fig4_2"].control_claim.margin("CartPole-v0") == 10.0
    assert claim.margin("Other-v0", (-1.0, 3.0)) == pytest.approx(0.2)  # the report's bounds
    assert math.isnan(claim.margin("Other-v0"))
    assert claim.margin("CartPole-v0", (0.0, 1.0)) == 10.0  # the catalog's range wins


def test_the_puddle_worlds_range_is_its_time_limit_at_one_per_step() -> None:
    assert RETURN_RANGES[puddle.ENV_ID] == (-puddle.MAX_EPISODE_STEPS, 0.0)
    assert puddle.reward(np.array([0.9, 0.1])) == -1.0  # a step outside the puddles


def test_swimmers_range_ends_at_the_reports_threshold() -> None:
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        report = compose("report", ["sweep_dirs=."])
    assert RETURN_RANGES["Swimmer-v5"] == (0.0, report.thresholds["Swimmer-v5"])
    for env, bounds in report.return_bounds.items():
        assert RETURN_RANGES[env] == tuple(bounds), env


def test_swimmer_figure_keeps_the_thesis_best_100_episode_average() -> None:
    assert FIGURES["fig2_3"].thesis_best_100_episode == 211.06
    assert all(FIGURES[k].thesis_best_100_episode is None for k in KEYS if k != "fig2_3")


def _sweep(value: str) -> list[str]:
    """``a,b`` -> ``[a, b]``; ``range(n)`` -> ``[0, ..., n-1]``."""
    if value.startswith("range("):
        return [str(i) for i in range(int(value.removeprefix("range(").removesuffix(")")))]
    return value.split(",")


@pytest.mark.parametrize("key", KEYS)
def test_experiment_presets_run_the_thesis_settings(key: str) -> None:
    """``experiment=<key>`` sweeps the thesis's methods, envs and runs with its parameters."""
    thesis = THESIS[key]
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        base = compose("config", [f"experiment={key}"], return_hydra_config=True)
        params = {k: _sweep(str(v)) for k, v in base.hydra.sweeper.params.items()}
        assert params["seed"] == [str(s) for s in range(thesis.runs)]
        assert set(params.get("algo", [base.algo.name])) == thesis.methods
        envs = set()
        for algo in params.get("algo", [base.algo.name]):
            for env in params.get("env", [None]):
                extra = [f"algo={algo}"] + ([f"env={env}"] if env else [])
                cfg = compose("config", [f"experiment={key}", *extra])
                envs.add(cfg.env.id)
                for name, value in thesis.parameters.items():
                    node = cfg
                    for part in name.split("."):
                        node = node.get(part) if node is not None else None
                    if algo == thesis.control and name in thesis.control_differs:
                        continue  # what makes it the control
                    if node is None:  # a setting the reference method does not have
                        assert algo == thesis.reference, (algo, name)
                        continue
                    assert node == value, (algo, env, name, node)
    got = {e.split("-")[0] for e in envs} if key == "fig2_3" else envs
    assert got == set(thesis.envs)


# Beyond the thesis: each arm on the setting of the thesis figure that tested it with TRPO.
FIG3_2_TO_4_BATCH = {"CartPole-v0": 100, "CartPole-v1": 250, "Acrobot-v1": 200}
BEYOND = {
    f"beyond_{algo}_{arm}": (algo, arm) for algo in ("ppo", "reinforce") for arm in ("knn", "wgppi")
}


@pytest.mark.parametrize("key", sorted(BEYOND))
def test_beyond_presets_pair_each_arm_with_its_plain_method_on_the_thesis_setting(
    key: str,
) -> None:
    """50 paired seeds on the three envs; the KNN arm at Fig. 3.1's batch, iterations, k and
    alpha, WGPPI at each env's Fig. 3.2-3.4 batch, beta and memory; the claim on the criteria
    of the thesis's own claim for that method with TRPO."""
    algo, arm = BEYOND[key]
    spec, thesis = FIGURES[key], FIGURES["fig3_1" if arm == "knn" else "fig3_2"]
    arm_method = f"{algo}+knn" if arm == "knn" else f"wgppi_{algo}"
    assert (spec.reference, spec.variants, spec.thesis_seeds) == (algo, (arm_method,), 50)
    assert spec.claim.criteria == thesis.claim.criteria and algo.upper() in spec.claim.text.upper()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        base = compose("config", [f"experiment={key}"], return_hydra_config=True)
        params = {k: _sweep(str(v)) for k, v in base.hydra.sweeper.params.items()}
        assert params["seed"] == [str(s) for s in range(50)]
        arms = [f"{k}={v}" for k, values in params.items() if k != "seed" for v in values]
        methods, envs = set(), set()
        for env in params["env"]:
            for choice in [a for a in arms if not a.startswith("env=")]:
                cfg = compose("config", [f"experiment={key}", f"env={env}", choice])
                method, env_id = method_label(OmegaConf.to_container(cfg)), cfg.env.id
                methods.add(method)
                envs.add(env_id)
                if arm == "knn":
                    assert (cfg.algo.batch_steps, cfg.iterations) == (5000, 100)
                    assert (cfg.algo.k, cfg.algo.alpha) == (50, 10)
                else:
                    assert (cfg.algo.batch_steps, cfg.iterations) == (
                        FIG3_2_TO_4_BATCH[env_id],
                        500,
                    )
                    if method == arm_method:
                        assert (cfg.algo.beta, cfg.algo.memory) == (500, 50)
    assert methods == set(spec.methods) and envs == set(spec.envs) == set(FIG3_2_TO_4_BATCH)
