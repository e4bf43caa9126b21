"""The thesis figures the report regenerates: title, caption, caption parameters, and the claim.

Each entry says which method is the variant and which the reference of its paired comparison,
which criteria its claim needs, each criterion's primary metric and each env's return range, the
scale of a claim's smallest effect of interest (docs/statistics.md says how they are decided).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

FASTER = "converges faster"
ENDS_BETTER = "ends better"
PERFORMS_BETTER = "performs better"

CRITERIA: dict[str, tuple[str, ...]] = {
    FASTER: ("auc", "iters_to_threshold"),
    ENDS_BETTER: ("final",),
    PERFORMS_BETTER: ("final", "auc"),
}
"""The metrics the report gives for each criterion, its primary metric first."""

PRIMARY: dict[str, str] = {name: metrics[0] for name, metrics in CRITERIA.items()}
"""The one metric that decides each criterion, read from its words: "converges faster" is the
area under the learning curve (AUC, mean return over all iterations); "ends better" and
"performs better" the final return. The others are reported, not tested for the verdict."""

RETURN_RANGES: dict[str, tuple[float, float]] = {
    "CartPole-v0": (0.0, 200.0),  # +1 a step, 200-step limit
    "CartPole-v1": (0.0, 500.0),  # 500-step limit
    "Acrobot-v1": (-500.0, 0.0),  # -1 a step until the goal, 500-step limit
    "Swimmer-v5": (0.0, 360.0),  # [reading] from standing still to gym's "solved" 360
    "PuddleWorld-v0": (-200.0, 0.0),  # [reading] -1 a step, 200-step limit; puddles aside
}
"""Each env's return range, the scale of its smallest effect of interest. The AUC is a mean
return too, so the same range serves both primary metrics. Swimmer and the puddle world are
readings (docs/statistics.md): Swimmer's return is unbounded, and a puddle world episode can in
principle fall far below -200 (puddle penalties), which no policy worth comparing does."""

SESOI_FRACTION = 0.05
"""A claim's smallest effect of interest, by default: 5% of its env's return range."""


@dataclass(frozen=True)
class Parameter:
    """One caption parameter: its label, the config key it is read from, the thesis value."""

    label: str
    key: str
    thesis: float | int | None = None


@dataclass(frozen=True)
class Claim:
    """A thesis claim, its criteria (each decided on its :data:`PRIMARY` metric) and its
    smallest effect of interest as a fraction of each env's return range."""

    text: str
    criteria: tuple[str, ...]
    sesoi_fraction: float = SESOI_FRACTION

    def margin(self, env: str, bounds: tuple[float, float] | None = None) -> float:
        """The smallest effect of interest on ``env``: ``sesoi_fraction`` of its
        :data:`RETURN_RANGES` entry (else of ``bounds``); NaN when neither is known."""
        low, high = RETURN_RANGES.get(env) or bounds or (math.nan, math.nan)
        return self.sesoi_fraction * (high - low)


@dataclass(frozen=True)
class SplitClaim:
    """A claim between two arms of one method that differ in one key (one of our readings
    against its alternative, docs/readings.md): ``method [key=variant]`` against
    ``method [key=reference]``, paired by seed, decided at the report's ``alpha`` in one look."""

    method: str
    key: str
    variant: str
    reference: str
    claim: Claim

    def labels(self) -> tuple[str, str]:
        """The two arms' method labels, as the report names runs split by a key."""
        arm = f"{self.method} [{self.key}={{}}]"
        return arm.format(self.variant), arm.format(self.reference)


@dataclass(frozen=True)
class FigureSpec:
    key: str
    title: str
    caption: str = ""
    parameters: tuple[Parameter, ...] = ()
    envs: tuple[str, ...] = ()
    methods: tuple[str, ...] = ()
    reference: str | None = None
    variants: tuple[str, ...] = ()
    thesis_seeds: int | None = None
    claim: Claim | None = None
    thesis_best_100_episode: float | None = None
    notes: tuple[str, ...] = field(default=())
    control: str | None = None  # a variant's control arm: the other variants are also
    # compared with it, on ``control_claim``
    control_claim: Claim | None = None
    split_claims: tuple[SplitClaim, ...] = ()


_WGPPI_PARAMETERS = (
    Parameter("δ", "algo.delta", 0.001),
    Parameter("β", "algo.beta", 500),
    Parameter("memory", "algo.memory", 50),
)
_WGPPI_CLAIM = Claim("WGPPI converges faster than vanilla TRPO", (FASTER,))


def _wgppi(key: str, number: str, env: str, batch: int) -> FigureSpec:
    return FigureSpec(
        key=key,
        title=f"Fig. {number}: WGPPI vs vanilla TRPO on {env}",
        caption=(
            f"{env}, the policy parameters are updated once the collected trajectory has more "
            f"than {batch} time steps (β = 500, δ = 0.001)."
        ),
        parameters=(Parameter("batch", "algo.batch_steps", batch), *_WGPPI_PARAMETERS),
        envs=(env,),
        methods=("wgppi", "vanilla"),
        reference="vanilla",
        variants=("wgppi",),
        thesis_seeds=50,
        claim=_WGPPI_CLAIM,
    )


_BEYOND_ENVS = ("CartPole-v0", "CartPole-v1", "Acrobot-v1")
_BEYOND = {"ppo": "PPO", "reinforce": "REINFORCE"}
"""The first-order methods chapter 3 says its variance reduction applies to "equally"."""
_STEP_PARAMETERS = (
    Parameter("lr", "algo.lr"),
    Parameter("epochs", "algo.epochs"),
    Parameter("minibatch", "algo.minibatch_size"),
)


def _beyond_knn(algo: str) -> FigureSpec:
    """The KNN baseline against plain ``algo`` on Fig. 3.1's setting, on its claim's criteria."""
    name = _BEYOND[algo]
    return FigureSpec(
        key=f"beyond_{algo}_knn",
        title=f"Beyond the thesis: KNN baseline vs plain {name} (Fig. 3.1's setting)",
        caption=(
            f"{name} updated after every 5000 time steps, with the KNN baseline (k = 50, α = 10) "
            "or none, as Fig. 3.1 compares TRPO's."
        ),
        parameters=(
            Parameter("batch", "algo.batch_steps", 5000),
            Parameter("k", "algo.k", 50),
            Parameter("α", "algo.alpha", 10),
            *_STEP_PARAMETERS,
        ),
        envs=_BEYOND_ENVS,
        methods=(f"{algo}+knn", algo),
        reference=algo,
        variants=(f"{algo}+knn",),
        thesis_seeds=50,
        claim=Claim(f"The KNN baseline helps {name}", (FASTER, ENDS_BETTER)),
    )


def _beyond_wgppi(algo: str) -> FigureSpec:
    """WGPPI against plain ``algo`` on Figs. 3.2-3.4's settings, on their claim's criterion."""
    name = _BEYOND[algo]
    return FigureSpec(
        key=f"beyond_{algo}_wgppi",
        title=f"Beyond the thesis: WGPPI-{name} vs plain {name} (Figs. 3.2-3.4's settings)",
        caption=(
            f"{name} updated once the collected trajectory has more than 100 (CartPole-v0), 250 "
            "(CartPole-v1) or 200 (Acrobot-v1) time steps, with WGPPI (β = 500, memory 50) or "
            "without, as Figs. 3.2-3.4 compare TRPO's."
        ),
        parameters=(
            Parameter("batch", "algo.batch_steps"),
            Parameter("β", "algo.beta", 500),
            Parameter("memory", "algo.memory", 50),
            Parameter("reading", "algo.wgppi_reading"),
            *_STEP_PARAMETERS,
        ),
        envs=_BEYOND_ENVS,
        methods=(f"wgppi_{algo}", algo),
        reference=algo,
        variants=(f"wgppi_{algo}",),
        thesis_seeds=50,
        claim=Claim(f"WGPPI helps {name}", (FASTER,)),
    )


FIGURES: dict[str, FigureSpec] = {
    spec.key: spec
    for spec in (
        FigureSpec(
            key="fig2_3",
            title="Fig. 2.3: vanilla TRPO on Swimmer",
            caption=(
                "The above learning is obtained with δ = 0.01 and the parameters are updated "
                "after every 10000 time steps, the hidden nodes is set to be 10."
            ),
            parameters=(
                Parameter("batch", "algo.batch_steps", 10000),
                Parameter("δ", "algo.delta", 0.01),
                Parameter("hidden", "policy.hidden_units", 10),
            ),
            envs=("Swimmer-v5",),
            methods=("vanilla",),
            thesis_seeds=10,
            thesis_best_100_episode=211.06,
            split_claims=(
                SplitClaim(
                    "vanilla",
                    "algo.gamma",
                    "0.9999",
                    "0.99",
                    Claim("γ = 0.9999 ends better than the preset's γ = 0.99", (ENDS_BETTER,)),
                ),
            ),
            notes=(
                "The thesis ran gym's Swimmer-v1; this is gymnasium's Swimmer-v5. The thesis "
                "reports one run's best 100-episode average reward, 211.06 ± 0.62.",
            ),
        ),
        FigureSpec(
            key="fig3_1",
            title="Fig. 3.1: KNN baseline vs vanilla TRPO",
            caption=(
                "The policy update is performed after every 5000 time steps, the number of "
                "nearest neighbor is chosen to be 50, α = 10, δ = 0.01."
            ),
            parameters=(
                Parameter("batch", "algo.batch_steps", 5000),
                Parameter("k", "algo.k", 50),
                Parameter("α", "algo.alpha", 10),
                Parameter("δ", "algo.delta", 0.01),
            ),
            envs=("CartPole-v0", "CartPole-v1", "Acrobot-v1"),
            methods=("knn", "vanilla"),
            reference="vanilla",
            variants=("knn",),
            thesis_seeds=50,
            claim=Claim(
                "KNN converges faster and ends better than vanilla TRPO", (FASTER, ENDS_BETTER)
            ),
        ),
        _wgppi("fig3_2", "3.2", "CartPole-v0", 100),
        _wgppi("fig3_3", "3.3", "CartPole-v1", 250),
        _wgppi("fig3_4", "3.4", "Acrobot-v1", 200),
        FigureSpec(
            key="fig4_2",
            title="Fig. 4.2: WGPPI-hierarchical vs vanilla hierarchical TRPO on CartPole-v0",
            caption=(
                "The number of options is initialized to be 2, the sub-policy updates itself "
                "once the length of the buffer memory hits 100; option selection policy updates "
                "its parameters when the buffer memory hits 50 samples, δ for both sub-policy "
                "and option policy is 10^-3. The memory size for storing previous gradients is "
                "fixed to be 50 as before with the same alpha size of 50."
            ),
            parameters=(
                Parameter("options", "algo.options", 2),
                Parameter("sub buffer", "algo.sub_buffer", 100),
                Parameter("gate buffer", "algo.gate_buffer", 50),
                Parameter("δ sub", "algo.delta_sub", 0.001),
                Parameter("δ option", "algo.delta_option", 0.001),
                Parameter("memory", "algo.memory", 50),
                Parameter("β", "algo.beta", 50),
            ),
            envs=("CartPole-v0",),
            methods=("hier_wgppi", "hier_wgppi_control", "hier"),
            reference="hier",
            variants=("hier_wgppi", "hier_wgppi_control"),
            thesis_seeds=25,
            claim=Claim("WGPPI helps hierarchical TRPO", (PERFORMS_BETTER,)),
            control="hier_wgppi_control",
            control_claim=Claim(
                "WGPPI itself helps Alg. 4 (against Alg. 4 with plain TRPO steps, memory 1)",
                (PERFORMS_BETTER,),
            ),
        ),
        FigureSpec(
            key="puddle",
            title="Puddle world: vanilla, KNN, hierarchical and WGPPI-hierarchical TRPO",
            caption="Not in the thesis: the hierarchical task its chapter 4 motivates.",
            parameters=(
                Parameter("batch", "algo.batch_steps"),
                Parameter("δ", "algo.delta"),
                Parameter("options", "algo.options"),
            ),
            methods=("hier_wgppi", "hier", "knn", "vanilla"),
            reference="vanilla",
            variants=("knn", "hier", "hier_wgppi"),
        ),
        *(make(algo) for algo in _BEYOND for make in (_beyond_knn, _beyond_wgppi)),
        FigureSpec(
            key="demo",
            title="Demo: the small default experiment",
            caption="Not in the thesis: a few seeds of the default config, end to end.",
            parameters=(
                Parameter("batch", "algo.batch_steps"),
                Parameter("δ", "algo.delta"),
            ),
            methods=("vanilla",),
            reference="vanilla",
        ),
    )
}


def descriptive(key: str) -> FigureSpec:
    """A figure for runs of no thesis figure: every method against ``vanilla``, no claim."""
    return FigureSpec(
        key=key,
        title=f"Experiment {key}" if key != "runs" else "Runs without an experiment preset",
        reference="vanilla",
    )


def figure_spec(key: str) -> FigureSpec:
    return FIGURES.get(key) or descriptive(key)
