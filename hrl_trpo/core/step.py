"""The TRPO step (thesis 2.2.2, Alg. 1 steps 4-5, eq. 2.11) of a batch of runs, written once.

Every array here has the runs as its leading axis: parameters and gradients ``(R, P)``, one
value per run ``(R,)``. What a step needs of its policy kind comes from a :class:`StepMaths`
backend: the closed form of :mod:`hrl_trpo.core.softmax_trpo` (linear softmax) or the autograd
reference of :mod:`hrl_trpo.core.trust_region` (any policy). The conjugate gradient, the
line search and its accept rule, and the rejection reasons are this module's; the sums that
decide a step's bits (dot products, norms, the Fisher products, the surrogate and KL) are the
backend's, so a backend keeps its own order of operations.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

RESIDUAL_TOL = 1e-10
"""CG stops for a run once its residual's squared norm is at most this."""


@dataclass(frozen=True)
class TrustRegion:
    """Step hyperparameters (SPEC 1). No defaults here: they live once, in the config schema
    (``hrl_trpo.config.StepConfig``); :func:`hrl_trpo.learners.base.trust_region` builds one."""

    delta: float
    cg_iters: int
    cg_damping: float
    backtrack_ratio: float
    max_backtracks: int


@dataclass(frozen=True)
class StepResult:
    """The new parameters and what the step did; when rejected, ``theta`` is the input's. An
    array here; :func:`hrl_trpo.core.update.policy_updates` hands each run its parameters back
    of the kind it gave, a tensor or an array."""

    theta: np.ndarray
    accepted: bool
    surrogate_before: float
    surrogate_after: float
    kl: float
    step_size: float
    backtracks: int
    grad_norm: float
    expected_improvement: float
    reason: str

    def metrics(self) -> dict[str, float | int | bool | str]:
        """The step's log fields, named by :data:`STEP_METRICS`."""
        values = (
            self.surrogate_before,
            self.surrogate_after,
            self.kl,
            self.step_size,
            self.backtracks,
            self.accepted,
            self.grad_norm,
            self.expected_improvement,
            self.reason,
        )
        return dict(zip(STEP_METRICS, values, strict=True))


STEP_METRICS = (
    "surrogate_before",
    "surrogate_after",
    "kl",
    "step_size",
    "backtracks",
    "accepted",
    "grad_norm",
    "expected_improvement",
    "step_status",
)
"""The log fields of a step (``step_status`` is :attr:`StepResult.reason`)."""


def ordered_sum(x: np.ndarray, axis: int = -1) -> np.ndarray:
    """The sum along ``axis``, added strictly in order (the last entry of a cumsum): the same
    bits for a row whatever rows come with it."""
    return np.take(np.cumsum(x, axis=axis), -1, axis=axis)


class StepMaths(Protocol):
    """A backend: the maths of one policy kind on R runs' batches, ``pi_old`` frozen."""

    def dot(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Each run's ``a . b`` (R,)."""
        ...

    def norm(self, g: np.ndarray) -> np.ndarray:
        """Each run's ``|g|`` (R,)."""
        ...

    def fvp(self, v: np.ndarray, damping: float, rows: np.ndarray) -> np.ndarray:
        """``(F + damping I) v`` per run, ``F`` the Hessian of the mean KL at ``pi_old`` (R, P);
        only the runs where ``rows`` is True are needed."""
        ...

    def surrogate_before(self) -> np.ndarray:
        """``L(theta_old)`` per run (R,)."""
        ...

    def gradients(self) -> np.ndarray:
        """``g = grad L`` at ``theta_old`` per run (eq. 3.1), (R, P)."""
        ...

    def evaluate(self, rows: np.ndarray, candidates: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Surrogate and mean KL of candidates ``(len(rows), K, P)`` of runs ``rows``."""
        ...

    def theta(self, run: int) -> np.ndarray:
        """Run ``run``'s parameters as given: what a rejected step returns."""
        ...

    phases: tuple[slice, ...]
    """Which backtracks the line search evaluates together, in turn (see :func:`line_search`)."""


def conjugate_gradient(
    avp: Callable[[np.ndarray, np.ndarray], np.ndarray],
    dot: Callable[[np.ndarray, np.ndarray], np.ndarray],
    b: np.ndarray,
    iters: int,
    active: np.ndarray | None = None,
    residual_tol: float = RESIDUAL_TOL,
) -> np.ndarray:
    """``A^-1 b`` per run (rows of ``b``) by CG for symmetric positive-definite ``A`` given
    ``avp(v, rows) -> A v``, each run stopping on its own: residual at most ``residual_tol``,
    or a curvature ``p^T A p`` that is not positive and finite. Runs not ``active`` stay 0."""
    with np.errstate(all="ignore"):  # a stopped run's quotients are computed, then discarded
        x = np.zeros_like(b)
        r, p = b, b
        rdotr = dot(r, r)
        active = np.ones(len(b), dtype=bool) if active is None else active.copy()
        for _ in range(iters):
            active &= ~(rdotr <= residual_tol)
            if not active.any():
                break
            z = avp(p, active)
            pz = dot(p, z)
            active &= np.isfinite(pz) & (pz > 0)
            alpha = (rdotr / pz)[:, None]
            x = np.where(active[:, None], x + alpha * p, x)
            r_next = r - alpha * z
            new_rdotr = dot(r_next, r_next)
            p = np.where(active[:, None], r_next + (new_rdotr / rdotr)[:, None] * p, p)
            r = np.where(active[:, None], r_next, r)
            rdotr = np.where(active, new_rdotr, rdotr)
    return x


def acceptable(after: np.ndarray, kl: np.ndarray, before: np.ndarray, delta: float) -> np.ndarray:
    """The accept rule: candidates ``(R, K)`` that improve the surrogate with mean KL <= delta,
    both finite (NaN: not evaluated)."""
    return np.isfinite(after) & np.isfinite(kl) & (after > before[:, None]) & (kl <= delta)


def line_search(
    maths: StepMaths, candidates: np.ndarray, before: np.ndarray, delta: float, rows: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Surrogates, KLs and acceptability of the candidates ``(R, K, P)`` of the runs ``rows``
    (a mask), each phase of ``maths.phases`` evaluated only for the runs no earlier phase
    satisfied: each (run, candidate) value is computed on its own, so which others are computed
    changes none of them. The first acceptable candidate of a run is its step."""
    after = np.full(candidates.shape[:2], math.nan)
    kl = np.full(candidates.shape[:2], math.nan)
    todo = np.flatnonzero(rows)
    for ks in maths.phases:
        if not len(todo) or not after[:, ks].size:  # a phase past the last backtrack has none
            break
        after[todo, ks], kl[todo, ks] = maths.evaluate(todo, candidates[todo, ks])
        found = acceptable(after[todo, ks], kl[todo, ks], before[todo], delta).any(1)
        todo = todo[~found]
    return after, kl, acceptable(after, kl, before, delta) & rows[:, None]


def trpo_steps(
    maths: StepMaths, thetas: np.ndarray, tr: TrustRegion, grads: np.ndarray | None = None
) -> list[StepResult]:
    """One natural-gradient step per run along ``grads`` (default: each batch's own gradient;
    WGPPI's, eq. 3.9): ``s = (F + damping I)^-1 g`` by CG, ``beta = sqrt(2 delta / s^T F s)``,
    and the first of ``theta + r^k beta s`` with a better surrogate and mean KL <= delta; a run
    with no such point, or any non-finite quantity, keeps its parameters."""
    with np.errstate(all="ignore"):
        g = maths.gradients() if grads is None else grads
        before, grad_norm = maths.surrogate_before(), maths.norm(g)
        reason = np.full(len(g), "", dtype=object)
        reason[grad_norm == 0.0] = "zero_gradient"
        reason[~np.isfinite(g).all(axis=1)] = "nonfinite_gradient"
        reason[~np.isfinite(before)] = "nonfinite_surrogate"

        damping, live = tr.cg_damping, reason == ""

        def avp(v: np.ndarray, rows: np.ndarray) -> np.ndarray:
            return maths.fvp(v, damping, rows)

        solve = getattr(maths, "solve", None)  # a backend's own CG, if it has one
        s = None if solve is None else solve(g, tr.cg_iters, damping, live)
        if s is None:
            s = conjugate_gradient(avp, maths.dot, g, tr.cg_iters, live)
        sfs = maths.dot(s, maths.fvp(s, damping, live))
        curved = np.isfinite(s).all(axis=1) & np.isfinite(sfs) & (sfs > 0)
        reason[live & ~curved] = "nonpositive_curvature"
        beta = np.sqrt(2.0 * tr.delta / sfs)
        full_step = beta[:, None] * s
        expected = maths.dot(g, full_step)

        fracs = np.array([tr.backtrack_ratio**k for k in range(tr.max_backtracks)])
        candidates = thetas[:, None] + fracs[None, :, None] * full_step[:, None]  # (R, K, P)
        after, kl, ok = line_search(maths, candidates, before, tr.delta, reason == "")
        reason[(reason == "") & ~ok.any(axis=1)] = "line_search_failed"
    found = _Search(candidates, fracs, ok, before, after, kl, beta, grad_norm, expected)
    return [found.result(maths, r, why, tr.max_backtracks) for r, why in enumerate(reason)]


@dataclass(frozen=True)
class _Search:
    """What :func:`trpo_steps` found for every run, per run (R,) or per candidate (R, K)."""

    candidates: np.ndarray
    fracs: np.ndarray
    ok: np.ndarray
    before: np.ndarray
    after: np.ndarray
    kl: np.ndarray
    beta: np.ndarray
    grad_norm: np.ndarray
    expected: np.ndarray

    def result(self, maths: StepMaths, r: int, why: str, max_backtracks: int) -> StepResult:
        """Run ``r``'s step: its first acceptable candidate, or its parameters kept with the
        reason why (a failed search counts every backtrack and reports the full step's
        expected improvement; an earlier rejection neither)."""
        l0, norm = float(self.before[r]), float(self.grad_norm[r])
        if why == "":
            k = int(np.argmax(self.ok[r]))
            frac = float(self.fracs[k])
            return StepResult(
                self.candidates[r, k].copy(),
                True,
                l0,
                float(self.after[r, k]),
                float(self.kl[r, k]),
                float(self.beta[r]) * frac,
                k,
                norm,
                float(self.expected[r]) * frac,
                "accepted",
            )
        searched = why == "line_search_failed"
        backtracks = max_backtracks if searched else 0
        gain = float(self.expected[r]) if searched else 0.0
        return StepResult(maths.theta(r), False, l0, l0, 0.0, 0.0, backtracks, norm, gain, why)
