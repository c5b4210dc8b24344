"""CMA-ES for many independent problems at once, as pure functions over a state of tensors.

The covariance matrix adaptation evolution strategy, (mu/mu_w, lambda) with rank-one and
rank-mu updates and cumulative step-size adaptation, as in Hansen, "The CMA Evolution
Strategy: A Tutorial" (arXiv:1604.00772), eqs. 39-47 with its default constants. Every tensor
has a leading problem axis ``P``: ``P`` problems of the same dimension ``n`` and population
``lambda`` advance in one batched step, which is what lets the IoT reference optimise every
evaluation scene together in one batched env (one row per scene and candidate).

Use: ``state = cmaes_init(mean, sigma)``, then per generation
``x = cmaes_ask(state, gen)`` ``(P, lambda, n)``, evaluate, ``state = cmaes_tell(state, x,
cost)`` with ``cost`` ``(P, lambda)`` to minimise. All maths in float64.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import torch


@dataclass(frozen=True)
class CMAESState:
    """Search state of ``P`` problems of dimension ``n``."""

    mean: torch.Tensor
    """(P, n) distribution mean."""
    sigma: torch.Tensor
    """(P,) step size."""
    cov: torch.Tensor
    """(P, n, n) covariance matrix C."""
    path_sigma: torch.Tensor
    """(P, n) conjugate evolution path p_sigma."""
    path_c: torch.Tensor
    """(P, n) evolution path p_c."""
    generation: int
    """Generations told so far."""
    population: int
    """Candidates per problem and generation (lambda)."""

    @property
    def dimension(self) -> int:
        return self.mean.shape[1]


@dataclass(frozen=True)
class CMAESConstants:
    """The tutorial's default strategy parameters for dimension ``n`` and population
    ``lambda``."""

    weights: torch.Tensor
    """(mu,) positive recombination weights, summing to 1."""
    mu_eff: float
    c_sigma: float
    d_sigma: float
    c_c: float
    c_1: float
    c_mu: float
    chi_n: float
    """E||N(0, I)||."""

    @classmethod
    def default(cls, n: int, population: int) -> CMAESConstants:
        mu = population // 2
        raw = math.log((population + 1) / 2) - torch.log(torch.arange(1, mu + 1).double())
        weights = raw / raw.sum()
        mu_eff = float(1.0 / weights.square().sum())
        c_sigma = (mu_eff + 2) / (n + mu_eff + 5)
        d_sigma = 1 + 2 * max(0.0, math.sqrt((mu_eff - 1) / (n + 1)) - 1) + c_sigma
        c_c = (4 + mu_eff / n) / (n + 4 + 2 * mu_eff / n)
        c_1 = 2 / ((n + 1.3) ** 2 + mu_eff)
        c_mu = min(1 - c_1, 2 * (mu_eff - 2 + 1 / mu_eff) / ((n + 2) ** 2 + mu_eff))
        chi_n = math.sqrt(n) * (1 - 1 / (4 * n) + 1 / (21 * n * n))
        return cls(weights, mu_eff, c_sigma, d_sigma, c_c, c_1, c_mu, chi_n)


def default_population(n: int) -> int:
    """The tutorial's lambda = 4 + floor(3 ln n)."""
    return 4 + int(math.floor(3 * math.log(n)))


def cmaes_init(
    mean: torch.Tensor, sigma: float | torch.Tensor, population: int | None = None
) -> CMAESState:
    """Start ``P`` searches at ``mean`` (P, n) with step size ``sigma`` (scalar or (P,)) and
    C = I; ``population`` defaults to :func:`default_population`."""
    mean = torch.as_tensor(mean, dtype=torch.float64)
    if mean.dim() != 2 or mean.shape[1] < 1:
        raise ValueError(f"mean must be (P, n) with n >= 1, got {tuple(mean.shape)}")
    p, n = mean.shape
    population = default_population(n) if population is None else int(population)
    if population < 2:
        raise ValueError(f"population must be >= 2, got {population}")
    sigma = torch.as_tensor(sigma, dtype=torch.float64).expand(p).clone()
    if not bool((sigma > 0).all()):
        raise ValueError("sigma must be > 0")
    eye = torch.eye(n, dtype=torch.float64).expand(p, n, n).clone()
    zeros = torch.zeros(p, n, dtype=torch.float64)
    return CMAESState(mean.clone(), sigma, eye, zeros, zeros.clone(), 0, population)


def _decompose(cov: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """C = B diag(D^2) B^T: eigenvectors B (P, n, n) and standard deviations D (P, n)."""
    sym = 0.5 * (cov + cov.transpose(1, 2))  # rounding can make C slightly asymmetric
    eigenvalues, basis = torch.linalg.eigh(sym)
    return basis, eigenvalues.clamp_min(1e-20).sqrt()


def cmaes_ask(state: CMAESState, generator: torch.Generator | None = None) -> torch.Tensor:
    """``lambda`` candidates per problem, ``x = m + sigma B D z`` with ``z ~ N(0, I)``:
    (P, lambda, n) float64."""
    p, n = state.mean.shape
    basis, std = _decompose(state.cov)
    z = torch.randn(p, state.population, n, generator=generator, dtype=torch.float64)
    y = torch.einsum("pij,pkj->pki", basis, z * std[:, None, :])
    return state.mean[:, None, :] + state.sigma[:, None, None] * y


def cmaes_tell(state: CMAESState, candidates: torch.Tensor, cost: torch.Tensor) -> CMAESState:
    """The next state from the candidates ``(P, lambda, n)`` of :func:`cmaes_ask` (or any
    others) and their ``cost`` ``(P, lambda)`` (lower is better; ties keep the lower index)."""
    p, n = state.mean.shape
    lam = state.population
    if tuple(candidates.shape) != (p, lam, n) or tuple(cost.shape) != (p, lam):
        raise ValueError(
            f"candidates must be {(p, lam, n)} and cost {(p, lam)}, got "
            f"{tuple(candidates.shape)} and {tuple(cost.shape)}"
        )
    k = CMAESConstants.default(n, lam)
    mu = k.weights.numel()
    candidates = candidates.double()
    best = torch.sort(cost.double(), dim=1, stable=True).indices[:, :mu]  # (P, mu)
    y = (candidates.gather(1, best[..., None].expand(p, mu, n)) - state.mean[:, None]) / (
        state.sigma[:, None, None]
    )
    y_w = (k.weights[None, :, None] * y).sum(dim=1)  # (P, n)
    mean = state.mean + state.sigma[:, None] * y_w

    basis, std = _decompose(state.cov)
    inv_sqrt = basis @ torch.diag_embed(1.0 / std) @ basis.transpose(1, 2)  # C^-1/2
    path_sigma = (1 - k.c_sigma) * state.path_sigma + math.sqrt(
        k.c_sigma * (2 - k.c_sigma) * k.mu_eff
    ) * torch.einsum("pij,pj->pi", inv_sqrt, y_w)
    norm = path_sigma.norm(dim=1)
    g = state.generation + 1
    h_sigma = (
        norm / math.sqrt(1 - (1 - k.c_sigma) ** (2 * g)) < (1.4 + 2 / (n + 1)) * k.chi_n
    ).double()
    path_c = (1 - k.c_c) * state.path_c + h_sigma[:, None] * math.sqrt(
        k.c_c * (2 - k.c_c) * k.mu_eff
    ) * y_w
    rank_one = path_c[:, :, None] * path_c[:, None, :]
    rank_mu = torch.einsum("m,pmi,pmj->pij", k.weights, y, y)
    # (1 - h_sigma) c_c (2 - c_c): the variance the stalled p_c update would have added
    lost = ((1 - h_sigma) * k.c_c * (2 - k.c_c))[:, None, None]
    cov = (
        (1 - k.c_1 - k.c_mu) * state.cov + k.c_1 * (rank_one + lost * state.cov) + k.c_mu * rank_mu
    )
    sigma = state.sigma * torch.exp((k.c_sigma / k.d_sigma) * (norm / k.chi_n - 1))
    return replace(
        state,
        mean=mean,
        sigma=sigma,
        cov=cov,
        path_sigma=path_sigma,
        path_c=path_c,
        generation=g,
    )
