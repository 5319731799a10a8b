import math

import pytest
import torch
from gpytorch.distributions import MultivariateNormal
from hypothesis import given, settings
from hypothesis import strategies as st

from roial_torch.likelihoods import PreferenceLikelihood


@settings(max_examples=60, deadline=None)
@given(diff=st.floats(-2e3, 2e3), noise=st.floats(1e-3, 10), link=st.sampled_from(["logit", "probit"]))
def test_probabilities_complementary_finite_and_in_unit_interval(diff, noise, link):
    lik = PreferenceLikelihood(noise, link=link).double()
    d = torch.tensor([diff], dtype=torch.float64)
    lp, lq = lik.log_likelihood(d), lik.log_likelihood(-d)
    assert torch.isfinite(lp).all() and torch.isfinite(lq).all()
    torch.testing.assert_close(lp.exp() + lq.exp(), torch.ones(1, dtype=torch.float64), atol=1e-12, rtol=0)


@pytest.mark.parametrize("link", ["logit", "probit"])
@pytest.mark.parametrize("noise", [1e-3, 0.02, 2.0])
def test_closed_form_derivatives_equal_autograd(link, noise):
    lik = PreferenceLikelihood(noise, link=link).double()
    g = torch.Generator().manual_seed(0)
    d = (torch.randn(200, generator=g, dtype=torch.float64) * 0.1).requires_grad_(True)
    lp = lik.log_likelihood(d)
    (d1,) = torch.autograd.grad(lp.sum(), d, create_graph=True)
    (d2,) = torch.autograd.grad(d1.sum(), d)
    lp_c, grad, w = lik.derivatives(d.detach())
    torch.testing.assert_close(lp_c, lp.detach())
    torch.testing.assert_close(grad, d1.detach(), rtol=1e-7, atol=1e-9 / noise)
    torch.testing.assert_close(w, -d2, rtol=1e-6, atol=1e-8 / noise**2)


def test_logit_closed_form_is_the_papers():
    lik = PreferenceLikelihood(0.02).double()
    d = torch.tensor([0.01, -0.03], dtype=torch.float64)
    s = torch.sigmoid(d / 0.02)
    _, grad, w = lik.derivatives(d)
    torch.testing.assert_close(grad, (1 - s) / 0.02)
    torch.testing.assert_close(w, s * (1 - s) / 0.02**2)


def test_extremes_finite_with_gradients():
    for link in ["logit", "probit"]:
        lik = PreferenceLikelihood(1e-3, link=link).double()
        d = torch.tensor([2e3, -2e3, 0.0], dtype=torch.float64, requires_grad=True)
        lp = lik.log_likelihood(d)
        assert torch.isfinite(lp).all()
        lp.sum().backward()
        assert torch.isfinite(d.grad).all() and torch.isfinite(lik.raw_noise.grad).all()


def test_forward_and_marginal():
    lik = PreferenceLikelihood(torch.tensor(0.5, dtype=torch.float64), link="probit")
    bern = lik(torch.tensor([[0.3, 0.1]], dtype=torch.float64))
    assert isinstance(bern, torch.distributions.Bernoulli)
    assert bern.probs.item() == pytest.approx(0.5 * (1 + math.erf(0.4 / math.sqrt(2))))
    with_idx = lik.forward(torch.tensor([0.0, 1.0, 2.0], dtype=torch.float64), torch.tensor([[2, 0], [0, 1]]))
    assert with_idx.probs.shape == (2,)
    mean = torch.tensor([0.2, -0.1], dtype=torch.float64)
    cov = torch.tensor([[0.3, 0.1], [0.1, 0.2]], dtype=torch.float64)
    marg = lik.marginal(MultivariateNormal(mean, cov))
    # exact for probit: Phi(mu_d / sqrt(c^2 + var_d))
    want = 0.5 * (1 + math.erf(0.3 / math.sqrt(0.25 + 0.3) / math.sqrt(2)))
    assert marg.probs.item() == pytest.approx(want, rel=1e-10)
    with pytest.raises(ValueError, match="last dimension of size 2"):
        lik(torch.zeros(3, dtype=torch.float64))


def test_noise_property_prior_and_errors():
    lik = PreferenceLikelihood(0.02)
    assert lik.noise.item() == pytest.approx(0.02)
    lik.noise = 0.05
    assert lik.noise.item() == pytest.approx(0.05)
    assert [n for n, *_ in lik.named_priors()] == ["noise_prior"]
    for bad in [0.0, -1.0, math.nan]:
        with pytest.raises(ValueError, match="noise must be a finite positive"):
            PreferenceLikelihood(bad)
    with pytest.raises(ValueError, match="link must be one of"):
        PreferenceLikelihood(0.1, link="logistic")


def test_custom_links_forward_marginal_and_derivatives(make_link):
    from roial_torch.likelihoods import Link

    class Gumbel(Link):  # asymmetric, log-concave: g(z) = exp(-exp(-z))
        def log_cdf(self, z):
            return -torch.exp(-z)

    d = torch.tensor([-0.3, 0.0, 0.05, 2.0], dtype=torch.float64)
    for link, cdf in ((Gumbel(), lambda z: torch.exp(-torch.exp(-z))), (make_link("cauchy"), lambda z: 0.5 + torch.atan(z) / math.pi)):
        lik = PreferenceLikelihood(0.1, link=link).double()
        torch.testing.assert_close(lik.log_likelihood(d).exp(), cdf(d / 0.1))
        # forward: P(first preferred) = g(diff / c) as written, no symmetry assumed
        torch.testing.assert_close(lik(torch.stack([d, torch.zeros_like(d)], -1)).probs, cdf(d / 0.1))
        t = d.clone().requires_grad_(True)
        (g1,) = torch.autograd.grad(lik.log_likelihood(t).sum(), t, create_graph=True)
        (g2,) = torch.autograd.grad(g1.sum(), t)
        lp, grad, w = lik.derivatives(d)
        torch.testing.assert_close(grad, g1.detach())
        torch.testing.assert_close(w, -g2)
        mean = torch.tensor([0.2, -0.1], dtype=torch.float64)
        cov = torch.tensor([[0.3, 0.1], [0.1, 0.2]], dtype=torch.float64)
        z = (mean[0] - mean[1] + math.sqrt(0.3) * torch.randn(400_000, dtype=torch.float64, generator=torch.Generator().manual_seed(2)))
        assert lik.marginal(MultivariateNormal(mean, cov)).probs.item() == pytest.approx(cdf(z / 0.1).mean().item(), abs=3e-3)


def test_the_noise_setter_keeps_a_float64_likelihoods_precision():
    lik = PreferenceLikelihood(torch.tensor(0.02, dtype=torch.float64))
    lik.noise = 0.3
    assert lik.noise.dtype == torch.float64 and abs(lik.noise.item() - 0.3) < 1e-14
