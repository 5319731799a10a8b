"""Tests for ``roial_torch.acquisition.bivariate_normal`` against independent references."""

from __future__ import annotations

import pytest
import torch
from botorch.utils.probability.bvn import bvnu
from scipy.stats import multivariate_normal

from roial_torch.acquisition.bivariate_normal import (
    bivariate_normal_orthant,
    bivariate_normal_orthants,
)

DT = torch.float64


def _scipy_orthant(h: float, k: float, r: float) -> float:
    """P(X > h, Y > k) = P(-X < -h, -Y < -k), by SciPy's Genz integrator at 1e-12."""
    mvn = multivariate_normal(mean=[0.0, 0.0], cov=[[1.0, r], [r, 1.0]], abseps=1e-12, releps=1e-12, allow_singular=True)
    return float(mvn.cdf([-h, -k]))


def _random_inputs(n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Bounds over +-10 and near the diagonal, correlations uniform and crowding +-1."""
    g = torch.Generator().manual_seed(seed)
    h = 20 * torch.rand(n, generator=g, dtype=DT) - 10
    k = 20 * torch.rand(n, generator=g, dtype=DT) - 10
    near = slice(0, n // 3)
    h[near] = 2 * torch.randn(n // 3, generator=g, dtype=DT)
    k[near] = h[near] + 0.3 * torch.randn(n // 3, generator=g, dtype=DT)
    r = 2 * torch.rand(n, generator=g, dtype=DT) - 1
    close = slice(n // 3, 2 * (n // 3))
    sign = torch.where(torch.rand(n // 3, generator=g) < 0.5, -1.0, 1.0).to(DT)
    r[close] = sign * (1 - 0.1 * torch.rand(n // 3, generator=g, dtype=DT) ** 4)
    return h, k, r


def test_matches_scipy_on_a_grid_of_extremes():
    values = (-12.0, -8.6, -3.0, -0.5, 0.0, 0.4, 2.5, 8.4, 30.0)
    rhos = (-1.0, -0.999999, -0.95, -0.7, -0.3, 0.0, 0.2, 0.59, 0.61, 0.9249, 0.9251, 0.99, 0.9999999, 1.0)
    cases = [(h, k, r) for h in values[::2] for k in values[1::2] for r in rhos]
    h, k, r = (torch.tensor(c, dtype=DT) for c in zip(*cases))
    got = bivariate_normal_orthant(h, k, r)
    ref = torch.tensor([_scipy_orthant(*c) for c in cases], dtype=DT)
    assert torch.isfinite(got).all() and (got >= 0).all() and (got <= 1).all()
    assert (got - ref).abs().max() < 1e-7


@pytest.mark.parametrize("band", [(0.0, 0.6), (0.6, 0.925), (0.925, 1.0)])
def test_matches_botorch_full_precision_per_band(band):
    h, k, _ = _random_inputs(30000, seed=int(100 * band[0]))
    g = torch.Generator().manual_seed(1)
    r = band[0] + (band[1] - band[0]) * torch.rand(h.numel(), generator=g, dtype=DT)
    r = torch.where(torch.rand(h.numel(), generator=g) < 0.5, -r, r)
    err = (bivariate_normal_orthant(h, k, r) - bvnu(r, h, k)).abs().max()
    assert err < 1e-7  # measured 2e-8, 4e-8, 7e-8


def test_shared_bounds_layout_and_broadcasting():
    h, k, r = _random_inputs(60, seed=3)
    H = torch.stack([h, h - 1, h + 2])  # 3 thresholds sharing k and rho
    got = bivariate_normal_orthants(H.view(3, 4, 15), k.view(4, 15), r.view(4, 15))
    assert got.shape == (3, 4, 15)
    for j in range(3):
        torch.testing.assert_close(got[j].reshape(-1), bivariate_normal_orthant(H[j], k, r), rtol=0, atol=1e-15)
    # broadcasting k and rho against h; 0-dim inputs
    out = bivariate_normal_orthants(H[:, :5], k[0], r[0])
    assert out.shape == (3, 5)
    assert bivariate_normal_orthant(torch.tensor(0.0, dtype=DT), torch.tensor(0.0, dtype=DT), torch.tensor(0.0, dtype=DT)) == pytest.approx(0.25, abs=1e-15)


def test_identities():
    h, k, r = _random_inputs(2000, seed=7)
    p = bivariate_normal_orthant(h, k, r)
    # symmetry in (h, k); P(X > h, Y > k) + P(X > h, Y < k) = P(X > h)
    torch.testing.assert_close(p, bivariate_normal_orthant(k, h, r), rtol=0, atol=2e-7)
    complement = bivariate_normal_orthant(h, -k, -r)
    torch.testing.assert_close(p + complement, torch.special.ndtr(-h), rtol=0, atol=3e-7)
    # independence and perfect correlation
    zero = bivariate_normal_orthant(h, k, torch.zeros_like(r))
    torch.testing.assert_close(zero, torch.special.ndtr(-h) * torch.special.ndtr(-k), rtol=0, atol=1e-15)
    one = bivariate_normal_orthant(h, k, torch.ones_like(r))
    torch.testing.assert_close(one, torch.special.ndtr(-torch.maximum(h, k)), rtol=0, atol=1e-15)
    minus_one = bivariate_normal_orthant(h, k, -torch.ones_like(r))
    torch.testing.assert_close(minus_one, (torch.special.ndtr(-k) - torch.special.ndtr(h)).clamp_min(0), rtol=0, atol=1e-15)


def test_gradients_are_analytic_and_finite():
    h = torch.tensor([0.3, -1.2, 2.0, 0.1, 5.0], dtype=DT, requires_grad=True)
    k = torch.tensor([0.1, 0.5, -0.4, 0.1, -5.0], dtype=DT, requires_grad=True)
    for value in (0.2, 0.75, 0.95, -0.97, 0.9999):
        r = torch.full((5,), value, dtype=DT, requires_grad=True)
        assert torch.autograd.gradcheck(bivariate_normal_orthant, (h, k, r), eps=1e-6, atol=2e-6, rtol=1e-4)
    # at |rho| = 1 and at huge bounds: finite
    r = torch.tensor([1.0, -1.0, 0.5, 1.0, 0.3], dtype=DT, requires_grad=True)
    hh = torch.tensor([0.0, 0.0, 1e6, -1e6, 3.0], dtype=DT, requires_grad=True)
    bivariate_normal_orthant(hh, k, r).sum().backward()
    assert torch.isfinite(hh.grad).all() and torch.isfinite(r.grad).all() and torch.isfinite(k.grad).all()


def test_float32():
    h, k, r = _random_inputs(5000, seed=11)
    got = bivariate_normal_orthant(h.float(), k.float(), r.float())
    assert got.dtype == torch.float32 and torch.isfinite(got).all()
    assert (got.double() - bvnu(r.float().double(), h.float().double(), k.float().double())).abs().max() < 2e-6


def test_scipy_sample():
    h, k, r = _random_inputs(90, seed=5)
    h, k = h.clamp(-6, 6), k.clamp(-6, 6)
    ref = torch.tensor([_scipy_orthant(a, b, c) for a, b, c in zip(h.tolist(), k.tolist(), r.tolist())], dtype=DT)
    assert (bivariate_normal_orthant(h, k, r) - ref).abs().max() < 1e-7
