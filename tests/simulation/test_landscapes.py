import math

import pytest
import torch

from roial_torch.simulation import GaussianBumpLandscape, GPPriorLandscape, Hartmann3Utility, squared_exponential
from roial_torch.spaces import unit_grid


def _draws(points, n_seeds, **kwargs):
    return torch.stack([GPPriorLandscape(points.shape[-1], seed=s, **kwargs)(points) for s in range(n_seeds)])


def test_gp_prior_covariance_matches_squared_exponential():
    # Points at distances 0, 0.5 l, l, 2 l along a diagonal-free direction (l = 0.15).
    ls = 0.15
    x0 = torch.tensor([0.3, 0.4, 0.5], dtype=torch.float64)
    direction = torch.tensor([1.0, 2.0, -2.0], dtype=torch.float64) / 3.0
    dists = torch.tensor([0.0, 0.5, 1.0, 2.0], dtype=torch.float64) * ls
    pts = x0 + dists.unsqueeze(-1) * direction
    F = _draws(pts, 2000, lengthscale=ls, num_features=512)  # 2000 x 4
    emp = (F.T @ F) / F.shape[0]
    target = squared_exponential(pts, pts, ls)
    # standard error of an empirical second moment of N(0,1)s is <= sqrt(2/n) = 0.032
    torch.testing.assert_close(emp, target, atol=0.1, rtol=0)
    assert emp[0, 0].item() == pytest.approx(1.0, abs=0.1)
    corr = emp[0, 2] / emp[0, 0].sqrt() / emp[2, 2].sqrt()
    assert corr.item() == pytest.approx(math.exp(-0.5), abs=0.06)
    assert abs(F.mean(0)).max() < 0.1


def test_gp_prior_ard_lengthscales():
    # Along a dimension with a huge lengthscale the function barely changes.
    f = GPPriorLandscape(2, lengthscale=[0.1, 100.0], seed=3)
    t = torch.linspace(0, 1, 50, dtype=torch.float64)
    along_long = f(torch.stack([torch.full_like(t, 0.5), t], -1))
    along_short = f(torch.stack([t, torch.full_like(t, 0.5)], -1))
    assert along_long.std() < 0.05 * along_short.std()


def test_gp_prior_is_seeded_and_smooth():
    grid = unit_grid(3, 10).candidates()
    f1, f2, f3 = GPPriorLandscape(3, seed=7), GPPriorLandscape(3, seed=7), GPPriorLandscape(3, seed=8)
    torch.testing.assert_close(f1(grid), f2(grid))
    assert not torch.allclose(f1(grid), f3(grid))
    g = torch.Generator().manual_seed(7)
    torch.testing.assert_close(GPPriorLandscape(3, seed=g)(grid), f1(grid))
    y = f1(grid)
    assert y.shape == (1000,) and y.dtype == torch.float64
    assert 0.3 < y.std() < 2.0
    # defined off the grid and continuous: a tiny move changes little
    x = torch.rand(10, 3, dtype=torch.float64)
    assert (f1(x + 1e-6) - f1(x)).abs().max() < 1e-3
    # float32 and batch shapes
    assert f1(x.float()).dtype == torch.float32
    assert f1(x.reshape(2, 5, 3)).shape == (2, 5)
    with pytest.raises(ValueError, match="x 3 inputs"):
        f1(torch.rand(4, 2))
    with pytest.raises(ValueError, match="lengthscale"):
        GPPriorLandscape(3, lengthscale=[0.1, 0.2])


def test_hartmann3_utility():
    h = Hartmann3Utility()
    assert h(torch.tensor(h.optimizer, dtype=torch.float64)).item() == pytest.approx(1.0, abs=1e-4)
    y = h(unit_grid(3, 20).candidates())
    assert y.max() <= 1.0 + 1e-6 and y.min() >= 0.0
    assert y.max() > 0.9 and y.min() < 0.01
    # standard Hartmann3 value at the origin is -0.0680 -> 0.0176 after rescaling
    assert h(torch.zeros(3, dtype=torch.float64)).item() == pytest.approx(0.06797 / 3.86278, abs=1e-3)


def test_gaussian_bump():
    f = GaussianBumpLandscape((0.6,), width=0.2, height=2.0)
    assert f(torch.tensor([[0.6]])).item() == pytest.approx(2.0)
    assert f(torch.tensor([[0.8]], dtype=torch.float64)).item() == pytest.approx(2.0 * math.exp(-0.5))
    f2 = GaussianBumpLandscape((0.3, 0.7))
    assert f2.dim == 2
    assert f2(torch.tensor([[0.3, 0.5]], dtype=torch.float64)).item() == pytest.approx(math.exp(-0.5))
