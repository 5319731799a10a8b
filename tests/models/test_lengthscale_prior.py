"""InverseSquaredHalfCauchyPrior against its closed forms, Monte Carlo and the distribution it is built from."""

import math
import pickle

import pytest
import torch
from torch.distributions import HalfCauchy

from roial_torch.models import default_covar_module
from roial_torch.models.priors import InverseSquaredHalfCauchyPrior

D = torch.float64


def test_the_density_is_that_of_one_over_the_square_root_of_a_half_cauchy():
    # rho = 1 / l^2 ~ HalfCauchy(1 / l0^2): p(l) = p_rho(l^-2) |d rho / d l| = p_rho(l^-2) 2 l^-3
    l0 = torch.tensor([0.05, 0.2, 3.0], dtype=D)
    prior = InverseSquaredHalfCauchyPrior(l0)
    for l in (1e-3, 0.07, 0.2, 1.0, 40.0):
        value = torch.full((3,), l, dtype=D)
        by_change = HalfCauchy(l0**-2).log_prob(value**-2) + math.log(2) - 3 * value.log()
        assert torch.allclose(prior.log_prob(value), by_change, rtol=1e-12, atol=1e-12)


def test_it_integrates_to_one_and_its_quantiles_invert_its_cdf():
    prior = InverseSquaredHalfCauchyPrior(torch.tensor(0.2, dtype=D))
    u = torch.linspace(-30, 30, 200001, dtype=D)  # log l: the density in log space is p(l) l
    density = prior.log_prob(u.exp()).exp() * u.exp()
    assert torch.trapezoid(density, u).item() == pytest.approx(1.0, abs=1e-9)
    q = torch.tensor([0.005, 0.05, 0.5, 0.95, 0.995], dtype=D)
    x = prior.icdf(q)
    assert torch.allclose(prior.cdf(x), q, atol=1e-12)
    assert x[2].item() == pytest.approx(0.2, rel=1e-12)  # the median is the centre
    assert (x[1] / 0.2).item() == pytest.approx(1 / 3.5646, abs=1e-4)  # 90%: 0.28 to 3.56 times the centre
    assert (x[3] / 0.2).item() == pytest.approx(3.5646, abs=1e-4)


def test_samples_follow_the_quantiles():
    prior = InverseSquaredHalfCauchyPrior(torch.full((1, 2), 0.5, dtype=D))
    torch.manual_seed(0)
    s = prior.rsample(torch.Size([200_000]))
    assert s.shape == (200_000, 1, 2)
    q = torch.tensor([0.1, 0.5, 0.9], dtype=D)
    empirical = torch.quantile(s[:, 0, 0], q)
    assert torch.allclose(empirical, prior.icdf(q.reshape(3, 1, 1))[:, 0, 0], rtol=0.02)


def test_tails_let_a_parameter_be_irrelevant_and_forbid_a_collapse_to_zero():
    prior = InverseSquaredHalfCauchyPrior(torch.tensor(0.2, dtype=D))
    at = lambda l: prior.log_prob(torch.tensor(l, dtype=D)).item()  # noqa: E731
    # ten and a hundred times the centre cost log((r^3 + 1/r) / 2) nats (an l^-3 tail)
    assert at(0.2) - at(2.0) == pytest.approx(math.log((1e3 + 1e-1) / 2), abs=1e-12)
    assert at(0.2) - at(20.0) == pytest.approx(math.log((1e6 + 1e-2) / 2), abs=1e-12)
    # the density vanishes at 0 like l: a MAP fit is not pulled to a zero lengthscale
    assert at(1e-6) - at(1e-7) == pytest.approx(math.log(10), abs=1e-6)
    # finite at extreme legal values, in float64 and float32
    for dtype in (torch.float64, torch.float32):
        p = InverseSquaredHalfCauchyPrior(torch.tensor(0.2, dtype=dtype))
        assert torch.isfinite(p.log_prob(torch.tensor([1e-30, 1e30], dtype=dtype))).all()


def test_bad_centres_are_refused_by_name():
    with pytest.raises(ValueError, match="lengthscale of an InverseSquaredHalfCauchyPrior must be positive"):
        InverseSquaredHalfCauchyPrior(torch.tensor([0.2, 0.0], dtype=D))


def test_it_pickles_copies_expands_and_converts_dtype_as_a_module():
    prior = InverseSquaredHalfCauchyPrior(torch.full((1, 3), 0.2, dtype=D))
    x = torch.tensor([[0.1, 0.3, 2.0]], dtype=D)
    assert torch.equal(pickle.loads(pickle.dumps(prior)).log_prob(x), prior.log_prob(x))
    assert prior.expand(torch.Size([4, 1, 3])).log_prob(x).shape == (4, 1, 3)
    assert prior.to(torch.float32).lengthscale.dtype == torch.float32


def test_the_default_kernel_centres_its_prior_on_its_lengthscales():
    kernel = default_covar_module(3, lengthscale=torch.tensor([0.1, 0.2, 0.4], dtype=D))
    prior = kernel.base_kernel.lengthscale_prior
    assert isinstance(prior, InverseSquaredHalfCauchyPrior)
    assert torch.allclose(prior.icdf(torch.tensor(0.5, dtype=D)), torch.tensor([[0.1, 0.2, 0.4]], dtype=D))
    assert torch.allclose(kernel.base_kernel.lengthscale, torch.tensor([[0.1, 0.2, 0.4]], dtype=D))
    assert torch.allclose(default_covar_module(2).base_kernel.lengthscale_prior.lengthscale,
                          torch.full((1, 2), 0.2, dtype=D))
    with pytest.raises(ValueError, match="lengthscale must be one or 3 positive finite numbers"):
        default_covar_module(3, lengthscale=[0.1, 0.2])
