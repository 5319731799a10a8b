"""Look-ahead acquisitions against dense Gaussian conditioning and Monte Carlo."""

from __future__ import annotations

import math

import pytest
import torch
from botorch.optim import optimize_acqf, optimize_acqf_discrete
from botorch.utils.probability.utils import ndtr

from roial_torch.acquisition import (
    ROIPenalizedAcquisitionFunction,
    ROIRestrictedAcquisitionFunction,
    RegionOfInterest,
    region_of_interest,
)
from roial_torch.acquisition.variance import (
    ROIExpectedLabelErrorReduction,
    ROIIntegratedVarianceReduction,
    expected_ordinal_information,
    expected_preference_information,
    posterior_cross_covariance,
)
from roial_torch.models import OrdinalPreferenceGP
from roial_torch.spaces import unit_grid

D = torch.float64


def _model():
    g = torch.Generator().manual_seed(3)
    X = torch.rand(9, 2, generator=g, dtype=D)
    return OrdinalPreferenceGP(X, ordinal_indices=list(range(9)), ordinal_labels=[0, 1, 4, 2, 3, 1, 0, 2, 3],
                               comparisons=[[2, 1], [4, 3], [8, 7]])


def test_cross_covariance_equals_the_posterior_covariance():
    model = _model()
    g = torch.Generator().manual_seed(0)
    X, R = torch.rand(5, 2, generator=g, dtype=D), torch.rand(4, 2, generator=g, dtype=D)
    with torch.no_grad():
        full = model.posterior(torch.cat([X, R]).unsqueeze(0)).distribution.covariance_matrix[0]
        torch.testing.assert_close(posterior_cross_covariance(model, X, R), full[:5, 5:], atol=1e-10, rtol=0)


@pytest.mark.parametrize("previous", [False, True])
def test_variance_reduction_equals_dense_gaussian_conditioning(previous):
    """Independent: condition the joint posterior of (f(x), f(x_p), f(R)) on the pseudo-observations."""
    model = _model()
    grid = unit_grid(2, 6).candidates()
    prev = model.datapoints[:1] if previous else None
    acq = ROIIntegratedVarianceReduction(model, grid, prev, roi=None)
    g = torch.Generator().manual_seed(1)
    X = torch.rand(3, 2, generator=g, dtype=D)
    with torch.no_grad():
        delta, mean, var = (t[0] for t in acq.variance_reduction(X))  # the one member's
        o, p = model.ordinal_likelihood, model.preference_likelihood
        for i in range(3):
            pts = torch.cat([X[i : i + 1], model.datapoints[:1], grid])
            S = model.posterior(pts.unsqueeze(0)).distribution.covariance_matrix[0]
            m = model.posterior(pts.unsqueeze(0)).mean[0, :, 0]
            info_o = expected_ordinal_information(m[:1], S[:1, 0], o.thresholds, o.noise, o.link)[0]
            if previous:
                A = torch.tensor([[1.0, 0.0], [1.0, -1.0]], dtype=D)
                d_var = S[0, 0] + S[1, 1] - 2 * S[0, 1]
                info_p = expected_preference_information(m[0] - m[1], d_var, p.noise, p.link)
                T = torch.diag(torch.stack([1 / info_o, 1 / info_p]))
                Sxx, Sxr = S[:2, :2], S[:2, 2:]
                C = A @ Sxr
                expected = (C * torch.linalg.solve(A @ Sxx @ A.T + T, C)).sum(0)
            else:
                expected = S[0, 2:] ** 2 / (S[0, 0] + 1 / info_o)
            torch.testing.assert_close(delta[i], expected, atol=1e-10, rtol=1e-8)


def test_expected_information_of_a_label_against_monte_carlo():
    """The normal approximation of the logistic density, smoothed by the posterior, within 3%."""
    b, c = torch.tensor([-0.5, -0.1, 0.3, 0.7], dtype=D), torch.tensor(0.1, dtype=D)
    g = torch.Generator().manual_seed(0)
    for mean, sd in ((0.0, 0.3), (-0.4, 0.1), (1.5, 0.5), (0.25, 0.05)):
        f = mean + sd * torch.randn(400_000, generator=g, dtype=D)
        s = torch.sigmoid((b - f.unsqueeze(-1)) / c)
        mc = (s * (1 - s)).sum(-1).mean() / c**2  # E_f sum_j sigmoid'((b_j - f) / c_o) / c_o^2
        approx = expected_ordinal_information(torch.tensor(mean, dtype=D), torch.tensor(sd**2, dtype=D), b, c, "logit")
        assert float(approx) == pytest.approx(float(mc), rel=0.03), (mean, sd)
    # probit: exact (E[phi((b - f) / c)] in closed form), so Monte Carlo agrees to its own error
    f = 0.1 + 0.2 * torch.randn(400_000, generator=g, dtype=D)
    phi = torch.exp(-0.5 * ((b - f.unsqueeze(-1)) / c) ** 2) / math.sqrt(2 * math.pi)
    approx = expected_ordinal_information(torch.tensor(0.1, dtype=D), torch.tensor(0.04, dtype=D), b, c, "probit")
    assert float(approx) == pytest.approx(float(phi.sum(-1).mean() / c**2), rel=5e-3)


def test_expected_label_error_after_the_look_ahead_against_monte_carlo():
    """sum_j P(sign(f - b_j) != sign(mu' - b_j)) with mu' ~ N(mu, Delta), f | mu' ~ N(mu', var - Delta)."""
    model = _model()
    grid = unit_grid(2, 5).candidates()
    acq = ROIExpectedLabelErrorReduction(model, grid, roi=None)
    x = torch.tensor([[0.5, 0.5]], dtype=D)
    with torch.no_grad():
        delta = acq.variance_reduction(x)[0][0]  # the one member's
        value = acq(x.unsqueeze(-2))[0]
    b = model.ordinal_likelihood.thresholds.detach()
    mu, var, dl = acq.reference_mean[0], acq.reference_variance[0], delta[0]
    g = torch.Generator().manual_seed(2)
    S = 200_000
    mu_new = mu + dl.sqrt() * torch.randn(S, mu.numel(), generator=g, dtype=D)
    f = mu_new + (var - dl).clamp_min(0).sqrt() * torch.randn(S, mu.numel(), generator=g, dtype=D)
    after = ((f.unsqueeze(-1) - b).sign() != (mu_new.unsqueeze(-1) - b).sign()).double().sum(-1).mean(0)
    now = ndtr(-(mu.unsqueeze(-1) - b).abs() / var.sqrt().unsqueeze(-1)).sum(-1)
    mc_value = (now - after).mean()
    assert float(value) == pytest.approx(float(mc_value), abs=3e-3)  # Monte Carlo error about 1e-3
    assert float(value) > 0


@pytest.mark.parametrize("cls", [ROIIntegratedVarianceReduction, ROIExpectedLabelErrorReduction])
def test_botorch_optimisers(cls):
    model = _model()
    grid = unit_grid(2, 12).candidates()
    roi = RegionOfInterest(-0.45)
    hard = ROIRestrictedAcquisitionFunction(cls(model, grid, model.datapoints[:1], roi=roi, num_reference=64), roi)
    # the value integrates over the reference actions inside the region, the first 64 of them
    inside = region_of_interest(model, grid, -0.45)
    assert inside.any() and not inside.all()
    assert torch.equal(hard.raw_acqf.reference_points, grid[inside][:64])
    x, v = optimize_acqf_discrete(hard, q=1, choices=grid)
    with torch.no_grad():
        values = hard(grid.unsqueeze(-2))
    assert float(v) == pytest.approx(float(values.max()), abs=1e-12) and bool(torch.isfinite(v))
    soft = ROIPenalizedAcquisitionFunction(cls(model, grid, model.datapoints[:1], roi=roi, num_reference=64), roi.soft())
    bounds = torch.tensor([[0.0, 0.0], [1.0, 1.0]], dtype=D)
    xb, vb = optimize_acqf(soft, bounds=bounds, q=1, num_restarts=2, raw_samples=32)
    assert bool(torch.isfinite(vb)) and bool(((xb >= 0) & (xb <= 1)).all())
