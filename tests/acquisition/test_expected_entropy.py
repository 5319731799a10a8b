"""Tests for ``roial_torch.acquisition.expected_entropy`` against dense quadrature."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from roial_torch.acquisition.expected_entropy import (
    binary_entropy,
    ordinal_entropy,
    ordinal_entropy_table,
    preference_entropy_table,
)

DT = torch.float64
B5 = torch.tensor([-0.5, -0.1, 0.3, 0.7], dtype=DT)  # the paper's simulation, c_o = 0.1
UNEVEN = torch.tensor([-1.0, -0.95, 0.3, 2.0], dtype=DT)  # a close pair and a wide gap


def _dense_expectation(h, mean, sd, lo, hi, panels=24, nodes=120):
    r"""E[h(mean + sd T)] by composite Gauss-Legendre in t over +-9 intersected with the support."""
    x, w = (torch.as_tensor(a, dtype=DT) for a in np.polynomial.legendre.leggauss(nodes))
    sd = sd.clamp_min(1e-300)
    t_lo = ((lo - mean) / sd).clamp(-9, 9)
    t_hi = ((hi - mean) / sd).clamp(-9, 9)
    out = torch.zeros_like(mean)
    for p in range(panels):
        a = t_lo + (t_hi - t_lo) * p / panels
        b = t_lo + (t_hi - t_lo) * (p + 1) / panels
        t = 0.5 * (a + b).unsqueeze(-1) + 0.5 * (b - a).unsqueeze(-1) * x
        f = h((mean.unsqueeze(-1) + sd.unsqueeze(-1) * t).reshape(-1)).reshape(t.shape)
        out += (0.5 * (b - a).unsqueeze(-1) * w * torch.exp(-0.5 * t * t) / math.sqrt(2 * math.pi) * f).sum(-1)
    return out


def _points(n, seed, spread):
    """Means within +-(spread + 4 sd) and sd log-uniform in [1e-8, 1e4], plus exact zeros."""
    g = torch.Generator().manual_seed(seed)
    sd = torch.exp(torch.empty(n, dtype=DT).uniform_(math.log(1e-8), math.log(1e4), generator=g))
    sd[:20] = 0.0
    mean = (2 * torch.rand(n, generator=g, dtype=DT) - 1) * (spread + 4 * sd)
    return mean, sd


@pytest.mark.parametrize("link", ["logit", "probit"])
def test_preference_table_matches_dense_quadrature(link):
    table = preference_entropy_table(link)
    mean, sd = _points(3000, seed=1, spread=35.0)
    ref = _dense_expectation(lambda z: binary_entropy(z, link), mean, sd, -40.0, 40.0)
    got = table(mean, sd * sd)
    assert (got - ref).abs().max() < 1e-6  # measured 1.4e-7 (logit), 5.7e-7 (probit)
    # a known value: exactly the entropy at the mean
    torch.testing.assert_close(got[:20], binary_entropy(mean[:20], link), rtol=0, atol=1e-15)


@pytest.mark.parametrize("link", ["logit", "probit"])
@pytest.mark.parametrize("thresholds", [B5, UNEVEN], ids=["sim", "uneven"])
def test_ordinal_table_matches_dense_quadrature(link, thresholds):
    noise = 0.1
    table, origin = ordinal_entropy_table(thresholds, noise, link)
    offsets = (thresholds - origin) / noise
    mean, sd = _points(3000, seed=2, spread=60.0)
    mean = mean + offsets.mean()
    ref = _dense_expectation(lambda z: ordinal_entropy(z, offsets, link), mean, sd, offsets[0] - 40, offsets[-1] + 40)
    got = table(mean, sd * sd)
    assert (got - ref).abs().max() < 1e-6  # measured 2.0e-7 (logit), 5.9e-7 (probit)


def test_ordinal_table_is_cached_by_gaps_in_units_of_the_noise():
    t1, o1 = ordinal_entropy_table(B5, torch.tensor(0.1), "logit")
    t2, o2 = ordinal_entropy_table(B5 + 0.3, 0.1, "logit")  # shifted: same table
    t3, _ = ordinal_entropy_table(2 * B5, 0.2, "logit")  # scaled with the noise: same table
    t4, _ = ordinal_entropy_table(B5, 0.12, "logit")
    assert t1 is t2 and t1 is t3 and t1 is not t4
    assert o2 == pytest.approx(o1 + 0.3)
    with pytest.raises(ValueError, match="link"):
        ordinal_entropy_table(B5, 0.1, "cauchit")


def test_extremes_gradients_and_float32():
    table = preference_entropy_table("logit")
    mean = torch.tensor([0.0, 0.3, -2.0, 1e8, -1e300, 5.0, 0.0], dtype=DT, requires_grad=True)
    var = torch.tensor([0.0, 1e-300, 8.99, 9.01, 1e300, 1e12, math.inf], dtype=DT, requires_grad=True)
    out = table(mean, var)
    assert torch.isfinite(out).all() and (out >= 0).all()
    out[:-1].sum().backward()
    assert torch.isfinite(mean.grad).all() and torch.isfinite(var.grad[:-1]).all()
    # continuity across the boundary between the narrow and the wide region (sigma = 3)
    m = torch.linspace(-20, 20, 401, dtype=DT)
    below, above = table(m, torch.full_like(m, 9.0 - 1e-9)), table(m, torch.full_like(m, 9.0 + 1e-9))
    assert (below - above).abs().max() < 1e-6
    # float32: same table, cast
    m32, v32 = _points(500, seed=4, spread=30.0)
    got = table(m32.float(), (v32 * v32).float())
    assert got.dtype == torch.float32
    assert (got.double() - table(m32.float().double(), (v32 * v32).float().double())).abs().max() < 1e-5
