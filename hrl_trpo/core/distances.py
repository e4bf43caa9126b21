"""Divergences between policies: per state, and per pair of policies (thesis 3.3, eq. 3.7/3.8).

A per-state divergence ``D(policy, p, q)`` maps two ``dist`` tensors of the same policy kind (as
produced by ``policy.dist``, broadcastable, distribution along the last axis) to one value per
state. The policy-level distance of eq. 3.7, generalised to any ``D``, averages ``D(pi_n, pi_j)``
over the states of batch n and ``D(pi_j, pi_n)`` over those of batch j. With ``D = KL`` that is the
symmetric KL of eq. 3.8, the WGPPI default; the thesis names Jensen-Shannon, total variation and
Wasserstein as alternatives, offered here under :data:`DIVERGENCES`.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import TYPE_CHECKING

from hrl_trpo.core.policies import GaussianMLP, Policy
from hrl_trpo.lazy import lazy_torch

if TYPE_CHECKING:
    from torch import Tensor

torch = lazy_torch()

Divergence = Callable[[Policy, "Tensor", "Tensor"], "Tensor"]

QMC_POINTS = 1024
"""Default nodes of the Gaussian rule for the Jensen-Shannon and total variation of Gaussians."""

_CHUNK_ELEMENTS = 1 << 22
"""States x nodes evaluated at once by the Gaussian rule (bounds its memory to ~32 MB a tensor)."""

LOG2 = math.log(2.0)


def kl(policy: Policy, p: Tensor, q: Tensor) -> Tensor:
    """Per-state ``KL(p || q)``, the summand of eq. 3.8 (``policy.kl``; exact for both kinds).

    Over two actions, ``policy.kl``'s sum of the two terms is one addition after torch's start
    from 0.0 (which turns a -0.0 total into 0.0): written so, it gives the same bits without
    torch's reduction over a pair, which costs more than the rest of the KL (WGPPI's distances
    take it for every state of every batch in the memory)."""
    if policy.discrete and p.shape[-1] == 2 == q.shape[-1]:
        terms = p.exp() * (p - q)
        return terms[..., 0] + terms[..., 1] + 0.0
    return policy.kl(p, q)


@functools.lru_cache(maxsize=16)
def gaussian_rule(dim: int, n_points: int = QMC_POINTS) -> tuple[Tensor, Tensor]:
    """Nodes ``z`` (n, dim) and weights ``w`` (n,) with ``E f(Z) ~ w @ f(z)``, ``Z ~ N(0, I)``.

    Antithetic pairs ``+-z`` of scrambled Sobol points (seed 0) mapped by the normal quantile: odd
    moments vanish exactly. The tails of such point sets are too thin (the empirical ``E z^2`` is
    off by ~1e-3..1e-2 at 1024 points), so the uniform weights get the minimum-norm correction
    that makes every even moment of degree <= 4 exact (``1, z_i^2, z_i^4, z_i z_j, z_i^2 z_j^2``).
    A divergence of two close Gaussians is then exact to second order in their difference.
    """
    n_moments = 1 + dim * (dim + 1)
    if n_points % 2 or n_points < 4 * n_moments:
        raise ValueError(
            f"n_points={n_points!r} must be even and >= {4 * n_moments} for dimension {dim}"
        )
    u = torch.quasirandom.SobolEngine(dim, scramble=True, seed=0).draw(
        n_points // 2, dtype=torch.float64
    )
    z = torch.special.ndtri(u.clamp(1e-15, 1.0 - 1e-15))
    z = torch.cat([z, -z])
    n = z.shape[0]
    i, j = torch.triu_indices(dim, dim, offset=1)
    cross = z[:, i] * z[:, j]
    features = torch.cat(
        [torch.ones(n, 1, dtype=torch.float64), z**2, z**4, cross, cross**2], dim=1
    )
    n_pairs = cross.shape[1]
    ones = torch.ones(1 + dim, dtype=torch.float64)
    target = torch.cat(
        [
            ones,
            torch.full((dim,), 3.0, dtype=torch.float64),
            torch.zeros(n_pairs, dtype=torch.float64),
        ]
    )
    target = torch.cat([target, torch.ones(n_pairs, dtype=torch.float64)])
    uniform = torch.full((n,), 1.0 / n, dtype=torch.float64)
    w = uniform + torch.linalg.pinv(features.T) @ (target - features.T @ uniform)
    return z, w


def _log_ratio(p: tuple[Tensor, Tensor], q: tuple[Tensor, Tensor], z: Tensor) -> Tensor:
    """``log q(x) - log p(x)`` at ``x = mu_p + sigma_p z`` for all nodes: (S, n).

    Per dimension it is ``log rho - (delta + rho z)^2 / 2 + z^2 / 2`` with ``rho = sigma_p /
    sigma_q`` and ``delta = (mu_p - mu_q) / sigma_q``: a quadratic in ``z``, so three matrix
    products give all states x nodes without an (S, n, dim) tensor. Identically 0 when p == q.
    """
    (mp, lp), (mq, lq) = p, q
    log_rho = lp - lq
    rho = torch.exp(log_rho)
    delta = (mp - mq) * torch.exp(-lq)
    a = (log_rho - 0.5 * delta**2).sum(-1, keepdim=True)
    b = -delta * rho
    c = -0.5 * torch.expm1(2.0 * log_rho)
    return a + b @ z.T + c @ (z * z).T


def _gaussian_two_sided(
    policy: GaussianMLP,
    p: Tensor,
    q: Tensor,
    integrand: Callable[[Tensor], Tensor],
    n_points: int,
) -> Tensor:
    """``(E_p[f(log q/p)] + E_q[f(log p/q)]) / 2`` per state by :func:`gaussian_rule`.

    Symmetric in ``p, q`` to the last bit; computed in chunks of states to bound memory.
    """
    p, q = torch.broadcast_tensors(p, q)
    shape = p.shape[:-1]
    p, q = p.reshape(-1, p.shape[-1]), q.reshape(-1, q.shape[-1])
    z, w = gaussian_rule(policy.act_dim, n_points)
    step = max(1, _CHUNK_ELEMENTS // w.shape[0])
    parts = []
    for start in range(0, max(p.shape[0], 1), step):
        ps = policy.split(p[start : start + step])
        qs = policy.split(q[start : start + step])
        from_p = integrand(_log_ratio(ps, qs, z)) @ w
        from_q = integrand(_log_ratio(qs, ps, z)) @ w
        parts.append(0.5 * (from_p + from_q))
    return torch.cat(parts).reshape(shape)


def _js_integrand(r: Tensor) -> Tensor:
    """``log(2 p / (p + q))`` given ``r = log q - log p``; exactly 0 at ``r = 0``."""
    return LOG2 - torch.logaddexp(r, r.new_zeros(()))


def _tv_integrand(r: Tensor) -> Tensor:
    """``(1 - q / p)_+`` given ``r = log q - log p``: ``E_p`` of it is ``TV(p, q)``."""
    return (-torch.expm1(r)).clamp(min=0.0)


def jensen_shannon(policy: Policy, p: Tensor, q: Tensor, n_points: int = QMC_POINTS) -> Tensor:
    """Per-state ``JS(p, q) = KL(p||m)/2 + KL(q||m)/2``, ``m = (p + q)/2``, in nats, in [0, log 2].

    Categorical: exact. Diagonal Gaussian (no closed form): ``(E_p[log 2p/(p+q)] + E_q[log
    2q/(p+q)]) / 2`` by the deterministic rule of :func:`gaussian_rule` (1024 nodes), exact to
    second order in the difference. Relative error measured against ``scipy.integrate.quad`` on
    1-D pairs, by ``J = KL(p||q) + KL(q||p)``: < 2e-4 for J < 1e-3 (the WGPPI regime), < 1.5e-3
    for J < 1e-2, < 2% beyond (absolute < 3e-3); on 2-D pairs against a fine grid: < 0.5%.
    Cost ~40 ns per state and node on one core; ``n_points=256`` is 4x cheaper (1-D: < 5%).
    """
    if isinstance(policy, GaussianMLP):
        return _gaussian_two_sided(policy, p, q, _js_integrand, n_points).clamp(0.0, LOG2)
    p, q = torch.broadcast_tensors(p, q)
    log_m2 = torch.logaddexp(p, q)  # log(p + q) = log 2m, in log space: no underflow to -inf
    pp, qp = p.exp(), q.exp()
    from_p = torch.where(pp > 0, pp * (LOG2 + p - log_m2), 0.0).sum(-1)
    from_q = torch.where(qp > 0, qp * (LOG2 + q - log_m2), 0.0).sum(-1)
    return (0.5 * (from_p + from_q)).clamp(0.0, LOG2)


def total_variation(policy: Policy, p: Tensor, q: Tensor, n_points: int = QMC_POINTS) -> Tensor:
    """Per-state ``TV(p, q) = sup_A |p(A) - q(A)|``, in [0, 1].

    Categorical: exact, ``sum |p - q| / 2``. Diagonal Gaussian (no closed form):
    ``(E_p[(1 - q/p)_+] + E_q[(1 - p/q)_+]) / 2`` by :func:`gaussian_rule`. The integrand has a
    kink, so the relative error is larger than JS's: < 0.6% on 1-D pairs against
    ``scipy.integrate.quad``, < 0.3% on 2-D pairs against a fine grid, at any separation
    (``n_points=256``: < 2% on 1-D pairs).
    """
    if isinstance(policy, GaussianMLP):
        return _gaussian_two_sided(policy, p, q, _tv_integrand, n_points).clamp(0.0, 1.0)
    return (0.5 * (p.exp() - q.exp()).abs().sum(-1)).clamp(0.0, 1.0)


def wasserstein2(policy: Policy, p: Tensor, q: Tensor) -> Tensor:
    """Per-state squared 2-Wasserstein distance of diagonal Gaussians, exact:
    ``W2^2 = |mu_p - mu_q|^2 + |sigma_p - sigma_q|^2``.

    Squared, like KL it is quadratic in a small parameter change, so ``beta`` keeps its meaning.
    Undefined here for categorical policies (actions have no metric): ``ValueError``.
    """
    if not isinstance(policy, GaussianMLP):
        raise ValueError(
            "distance 'wasserstein2' needs a Gaussian (continuous-action) policy, "
            f"got {type(policy).__name__}"
        )
    mp, lp = policy.split(p)
    mq, lq = policy.split(q)
    return ((mp - mq) ** 2 + (torch.exp(lp) - torch.exp(lq)) ** 2).sum(-1)


DIVERGENCES: dict[str, Divergence] = {
    "symmetric_kl": kl,
    "jensen_shannon": jensen_shannon,
    "total_variation": total_variation,
    "wasserstein2": wasserstein2,
}
"""Config names (``algo.distance``) -> per-state divergence. ``symmetric_kl`` maps to the
directed KL: :func:`policy_distances` makes it the symmetric KL of eq. 3.7."""


def get_divergence(name: str, policy: Policy) -> Divergence:
    """The per-state divergence called ``name``, checked against the policy kind."""
    if name not in DIVERGENCES:
        raise ValueError(f"unknown distance {name!r}: choose one of {', '.join(DIVERGENCES)}")
    if name == "wasserstein2" and policy.discrete:
        raise ValueError(
            f"distance {name!r} needs a Gaussian (continuous-action) policy, "
            f"got {type(policy).__name__}"
        )
    return DIVERGENCES[name]


def policy_distances(
    policy: Policy,
    divergence: Divergence,
    theta_n: Tensor,
    obs_n: Tensor,
    thetas: Tensor,
    obs: Tensor,
    lengths: Tensor,
) -> Tensor:
    """``d(n, j)`` of eq. 3.7/3.8 for every ``j`` at once, shape (M,):

    ``d(n, j) = ( mean_{s in B_n} D(pi_n, pi_j) + mean_{s in B_j} D(pi_j, pi_n) ) / 2``.

    ``thetas`` (M, P) are the other policies, ``obs`` (M, L, obs_dim) their batches' states
    zero-padded to a common length, ``lengths`` (M,) the true sizes. ``policy.dist`` takes the
    stacked policies as they are when it can (``policy.stacks``: the same kernels ``vmap``
    calls, without its per-call dispatch), else it is mapped over them with
    ``torch.func.vmap``; padded rows are masked out of the means.
    """
    on_n = policy.dist(theta_n, obs_n)
    if policy.stacks:
        j_on_n, j_on_j = policy.dist(thetas, obs_n), policy.dist(thetas, obs)
        n_on_j = policy.dist(theta_n, obs)
    else:
        j_on_n = torch.func.vmap(policy.dist, in_dims=(0, None))(thetas, obs_n)
        j_on_j = torch.func.vmap(policy.dist)(thetas, obs)
        n_on_j = torch.func.vmap(policy.dist, in_dims=(None, 0))(theta_n, obs)
    term_n = divergence(policy, on_n.expand_as(j_on_n), j_on_n).mean(-1)
    mask = torch.arange(obs.shape[1]) < lengths[:, None]
    per_state = torch.where(mask, divergence(policy, j_on_j, n_on_j), 0.0)
    term_j = per_state.sum(-1) / lengths.to(per_state.dtype)
    return 0.5 * (term_n + term_j)


def policy_distance(
    policy: Policy,
    divergence: Divergence,
    theta_n: Tensor,
    obs_n: Tensor,
    theta_j: Tensor,
    obs_j: Tensor,
) -> Tensor:
    """``d(n, j)`` of eq. 3.7/3.8 for one pair of policies and their batches (a scalar)."""
    lengths = torch.tensor([obs_j.shape[0]])
    return policy_distances(
        policy, divergence, theta_n, obs_n, theta_j[None], obs_j[None], lengths
    )[0]
