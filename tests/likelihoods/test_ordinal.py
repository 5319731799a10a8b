import math

import pytest
import torch
from gpytorch.distributions import MultivariateNormal
from hypothesis import given, settings
from hypothesis import strategies as st

from roial_torch.likelihoods import OrdinalLikelihood, noiseless_labels


def _lik(thresholds=(-0.5, 0.0, 0.5), noise=0.1, link="logit"):
    return OrdinalLikelihood(torch.tensor(thresholds, dtype=torch.float64), noise, link=link).double()


@settings(max_examples=80, deadline=None)
@given(
    first=st.floats(-5, 5),
    gaps=st.lists(st.floats(1e-3, 3), min_size=0, max_size=5),
    noise=st.floats(1e-3, 10),
    f=st.lists(st.floats(-1e3, 1e3), min_size=1, max_size=8),
    link=st.sampled_from(["logit", "probit"]),
)
def test_probabilities_sum_to_one_and_lie_in_unit_interval(first, gaps, noise, f, link):
    b = torch.tensor([first, *gaps], dtype=torch.float64).cumsum(0)
    if len(gaps) and not (b[1:] > b[:-1]).all():  # rounding can merge tiny gaps
        return
    lik = OrdinalLikelihood(b, noise, link=link).double()
    lp = lik.log_probs(torch.tensor(f, dtype=torch.float64))
    assert torch.isfinite(lp).all()
    p = lp.exp()
    assert ((p >= 0) & (p <= 1)).all()
    torch.testing.assert_close(p.sum(-1), torch.ones(len(f), dtype=torch.float64), rtol=0, atol=1e-12)


@pytest.mark.parametrize("link", ["logit", "probit"])
def test_log_probs_finite_at_extremes_with_finite_gradients(link):
    lik = _lik(noise=1e-3, link=link)
    f = torch.tensor([1e3, -1e3, 0.25, -0.5, 0.5], dtype=torch.float64, requires_grad=True)
    lp = lik.log_probs(f)
    assert torch.isfinite(lp).all()
    lp.sum().backward()
    assert torch.isfinite(f.grad).all()
    assert torch.isfinite(lik.raw_noise.grad).all() and torch.isfinite(lik.raw_threshold_gaps.grad).all()


@pytest.mark.parametrize("link", ["logit", "probit"])
@pytest.mark.parametrize("noise", [1e-3, 0.1, 3.0])
def test_closed_form_derivatives_equal_autograd(link, noise):
    lik = _lik(noise=noise, link=link)
    g = torch.Generator().manual_seed(0)
    f = (torch.randn(300, generator=g, dtype=torch.float64) * 0.8).requires_grad_(True)
    labels = torch.randint(0, 4, (300,), generator=g)
    lp_auto = lik.log_likelihood(f, labels)
    (d1,) = torch.autograd.grad(lp_auto.sum(), f, create_graph=True)
    (d2,) = torch.autograd.grad(d1.sum(), f)
    lp, grad, w = lik.derivatives(f.detach(), labels)
    scale = 1 / noise
    torch.testing.assert_close(lp, lp_auto.detach(), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(grad, d1.detach(), rtol=1e-7, atol=1e-9 * scale)
    torch.testing.assert_close(w, -d2, rtol=1e-6, atol=1e-8 * scale**2)


def test_log_likelihood_matches_direct_formula():
    lik = _lik()
    f = torch.tensor([-1.0, -0.2, 0.3, 0.9], dtype=torch.float64)
    y = torch.tensor([0, 1, 2, 3])
    b = torch.tensor([-math.inf, -0.5, 0.0, 0.5, math.inf], dtype=torch.float64)
    want = torch.log(torch.sigmoid((b[y + 1] - f) / 0.1) - torch.sigmoid((b[y] - f) / 0.1))
    torch.testing.assert_close(lik.log_likelihood(f, y), want)


def test_forward_returns_categorical_and_marginal_matches_monte_carlo(make_link):
    for link in ["logit", "probit", make_link("cauchy")]:
        lik = _lik(link=link)
        cat = lik(torch.tensor([0.1, 2.0], dtype=torch.float64))
        assert isinstance(cat, torch.distributions.Categorical)
        assert cat.probs.shape == (2, 4)
        mean = torch.tensor([-0.6, 0.1, 0.4], dtype=torch.float64)
        var = torch.tensor([0.05, 0.3, 1.0], dtype=torch.float64)
        marg = lik(MultivariateNormal(mean, torch.diag(var)))
        g = torch.Generator().manual_seed(1)
        samples = mean + var.sqrt() * torch.randn(200_000, 3, generator=g, dtype=torch.float64)
        mc = lik.log_probs(samples).exp().mean(0)
        torch.testing.assert_close(marg.probs, mc, atol=4e-3, rtol=0)
        torch.testing.assert_close(cat.probs.sum(-1), torch.ones(2, dtype=torch.float64))


def test_thresholds_and_noise_properties_round_trip_and_stay_ordered():
    lik = _lik()
    torch.testing.assert_close(lik.thresholds.detach(), torch.tensor([-0.5, 0.0, 0.5], dtype=torch.float64))
    lik.thresholds = [-1.0, 0.2, 0.3]
    lik.noise = 0.05
    torch.testing.assert_close(lik.thresholds.detach(), torch.tensor([-1.0, 0.2, 0.3], dtype=torch.float64))
    assert lik.noise.item() == pytest.approx(0.05)
    with torch.no_grad():  # any optimizer step keeps the thresholds ordered
        lik.raw_threshold_gaps.add_(-20.0)
    assert (lik.thresholds[1:] > lik.thresholds[:-1]).all()
    assert lik.num_categories == 4


def test_first_threshold_fixed_by_default_and_every_hyperparameter_has_a_prior():
    lik = _lik()
    assert not lik.raw_first_threshold.requires_grad
    assert lik.raw_threshold_gaps.requires_grad and lik.raw_noise.requires_grad
    names = {name for name, *_ in lik.named_priors()}
    assert names == {"noise_prior", "threshold_gaps_prior", "first_threshold_prior"}
    free = OrdinalLikelihood([0.0, 1.0], 0.1, learn_first_threshold=True)
    assert free.raw_first_threshold.requires_grad
    for _, module, prior, closure, _ in lik.named_priors():
        assert torch.isfinite(prior.log_prob(closure(module))).all()


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"thresholds": [0.0, 0.0], "noise": 0.1}, "strictly increasing"),
        ({"thresholds": [0.5, -0.5], "noise": 0.1}, "strictly increasing"),
        ({"thresholds": [0.0, math.nan], "noise": 0.1}, "finite"),
        ({"thresholds": [], "noise": 0.1}, "non-empty"),
        ({"thresholds": [0.0, 1.0], "noise": 0.0}, "noise must be a finite positive"),
        ({"thresholds": [0.0, 1.0], "noise": -1.0}, "noise must be a finite positive"),
        ({"thresholds": [0.0, 1.0], "noise": math.inf}, "noise must be a finite positive"),
        ({"thresholds": [0.0, 1.0], "noise": 0.1, "link": "tanh"}, "link must be one of"),
    ],
)
def test_bad_construction_raises_clear_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        OrdinalLikelihood(**kwargs)


def test_bad_labels_and_setters_raise_clear_errors():
    lik = _lik()
    with pytest.raises(ValueError, match=r"lie in 0..3"):
        lik.check_labels(torch.tensor([0, 4]))
    with pytest.raises(ValueError, match=r"lie in 0..3"):
        lik.check_labels(torch.tensor([-1]))
    with pytest.raises(ValueError, match="must be integers"):
        lik.check_labels(torch.tensor([0.5]))
    with pytest.raises(ValueError, match="must have 3 entries"):
        lik.thresholds = [0.0, 1.0]
    with pytest.raises(ValueError, match="strictly increasing"):
        lik.thresholds = [0.0, 1.0, 0.5]
    with pytest.raises(ValueError, match="finite positive"):
        lik.noise = -0.1


def test_float32_works():
    lik = OrdinalLikelihood([-0.5, 0.0, 0.5], 0.1)
    f = torch.tensor([1e3, -1e3, 0.2], dtype=torch.float32)
    lp, d, w = lik.derivatives(f, torch.tensor([0, 3, 2]))
    assert lp.dtype == torch.float32 and torch.isfinite(lp).all() and torch.isfinite(d).all()
    p = lik.log_probs(f).exp().sum(-1)
    torch.testing.assert_close(p, torch.ones(3), atol=1e-6, rtol=0)


def test_noiseless_labels_are_the_zero_noise_limit_of_the_likelihood():
    b = torch.tensor([-0.5, 0.0, 0.5], dtype=torch.float64)
    f = torch.tensor([-3.0, -0.5, -0.2, 0.0, 0.49, 0.5, 7.0], dtype=torch.float64)
    # b_y <= f < b_{y+1}: a utility on a threshold b_j gets label j
    assert noiseless_labels(f, b).tolist() == [0, 1, 1, 2, 2, 3, 3]
    # the most probable label as c_o -> 0 (away from the thresholds)
    away = torch.tensor([-3.0, -0.2, 0.3, 7.0], dtype=torch.float64)
    assert torch.equal(noiseless_labels(away, b), _lik(noise=1e-4).log_probs(away).argmax(-1))
    # any shape; thresholds cast to the utilities' dtype; no autograd history
    grid = torch.linspace(-1, 1, 12, requires_grad=True).reshape(3, 4)
    labels = noiseless_labels(grid, b)
    assert labels.shape == (3, 4) and labels.dtype == torch.long and not labels.requires_grad
    assert torch.equal(labels.flatten(), (grid.detach().flatten().unsqueeze(-1) >= b.float()).sum(-1))


def test_setters_keep_a_float64_likelihoods_precision():
    # Python numbers given to a float64 likelihood are read at float64, not rounded through the
    # default dtype (float32: 0.3 would become 0.30000001192...)
    lik = _lik()
    lik.noise = 0.3
    lik.thresholds = [-0.7, 0.1, 0.3]
    assert abs(lik.noise.item() - 0.3) < 1e-14
    assert max(abs(a - b) for a, b in zip(lik.thresholds.tolist(), [-0.7, 0.1, 0.3])) < 1e-14
    lik.threshold_gaps = [0.3, 0.7]
    assert max(abs(a - b) for a, b in zip(lik.threshold_gaps.tolist(), [0.3, 0.7])) < 1e-14
    built = OrdinalLikelihood(torch.tensor([-0.5, 0.0, 0.5], dtype=torch.float64), 0.3)
    assert built.noise.dtype == torch.float64 and abs(built.noise.item() - 0.3) < 1e-14
    # a float32 likelihood still rounds to float32
    single = OrdinalLikelihood([-0.5, 0.0, 0.5], 0.1)
    single.noise = 0.3
    assert single.noise.dtype == torch.float32 and single.noise.item() == pytest.approx(0.3, rel=1e-6)
