"""Batched CMA-ES: the tutorial's constants, one update by hand, and convergence on known
problems (every problem of a batch independently)."""

from __future__ import annotations

import math

import pytest
import torch

from uavrl.algos.cmaes import (
    CMAESConstants,
    cmaes_ask,
    cmaes_init,
    cmaes_tell,
    default_population,
)


def test_the_default_constants_are_the_tutorials():
    # Hansen's tutorial, n = 10: lambda = 4 + floor(3 ln 10) = 10, mu = 5
    assert default_population(10) == 10
    k = CMAESConstants.default(10, 10)
    raw = torch.tensor([math.log(5.5) - math.log(i) for i in range(1, 6)], dtype=torch.float64)
    assert torch.allclose(k.weights, raw / raw.sum())
    mu_eff = 1.0 / float((raw / raw.sum()).square().sum())
    assert k.mu_eff == pytest.approx(mu_eff)
    assert mu_eff == pytest.approx(3.1672, abs=1e-4)
    assert k.c_sigma == pytest.approx((mu_eff + 2) / (10 + mu_eff + 5))
    assert k.c_1 == pytest.approx(2 / (11.3**2 + mu_eff))
    assert k.chi_n == pytest.approx(math.sqrt(10) * (1 - 1 / 40 + 1 / 2100))


def test_one_tell_moves_the_mean_to_the_weighted_best_half():
    state = cmaes_init(torch.zeros(1, 2), 0.5, population=6)
    x = torch.tensor([[[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0], [2.0, 2.0], [3.0, 0.0]]])
    cost = torch.tensor([[3.0, 1.0, 5.0, 0.0, 2.0, 4.0]])  # best: rows 3, 1, 4
    w = torch.tensor([math.log(3.5) - math.log(i) for i in (1, 2, 3)], dtype=torch.float64)
    w = w / w.sum()
    expected = w[0] * x[0, 3] + w[1] * x[0, 1] + w[2] * x[0, 4]
    new = cmaes_tell(state, x, cost)
    assert torch.allclose(new.mean[0], expected.double())
    assert new.generation == 1
    assert torch.allclose(new.cov, new.cov.transpose(1, 2))
    assert bool((torch.linalg.eigvalsh(new.cov) > 0).all())


def run(objective, state, generations, seed=0):
    gen = torch.Generator().manual_seed(seed)
    for _ in range(generations):
        x = cmaes_ask(state, gen)
        state = cmaes_tell(state, x, objective(x))
    return state


def test_three_spheres_with_different_optima_all_converge_in_one_batch():
    optimum = torch.tensor([[1.0, -2.0, 0.5, 3.0, 0.0], [0.0] * 5, [-4.0, 4.0, -4.0, 4.0, -4.0]])
    optimum = optimum.double()
    state = run(lambda x: (x - optimum[:, None]).square().sum(-1),
                cmaes_init(torch.zeros(3, 5), 1.0), 250)  # fmt: skip
    assert torch.allclose(state.mean, optimum, atol=1e-6)


def test_the_covariance_learns_the_inverse_hessian_of_a_rotated_ellipsoid():
    """On f(x) = x^T H x with cond(H) = 1e4, C converges to a multiple of H^-1: C H has a
    condition number near 1 (measured 1.8-3.7 over seeds 0-7), where the identity's is 1e4."""
    n = 4
    q, _ = torch.linalg.qr(torch.randn(n, n, generator=torch.Generator().manual_seed(1)).double())
    hessian = q @ torch.diag(torch.logspace(0, 4, n, dtype=torch.float64)) @ q.T

    def ellipsoid(x):
        return torch.einsum("pki,ij,pkj->pk", x, hessian, x)

    state = run(ellipsoid, cmaes_init(torch.ones(1, n), 0.5), 400)
    assert float(ellipsoid(state.mean[:, None])[0, 0]) < 1e-12
    product = torch.linalg.eigvals(state.cov[0] @ hessian).real
    assert float(product.max() / product.min()) < 5.0


def test_bad_inputs_are_refused_naming_the_field():
    with pytest.raises(ValueError, match="mean must be"):
        cmaes_init(torch.zeros(3), 1.0)
    with pytest.raises(ValueError, match="population must be"):
        cmaes_init(torch.zeros(1, 3), 1.0, population=1)
    with pytest.raises(ValueError, match="sigma must be"):
        cmaes_init(torch.zeros(1, 3), 0.0)
    state = cmaes_init(torch.zeros(1, 3), 1.0, population=4)
    with pytest.raises(ValueError, match="candidates must be"):
        cmaes_tell(state, torch.zeros(1, 5, 3), torch.zeros(1, 5))
