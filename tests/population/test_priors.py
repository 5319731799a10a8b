import math

import pytest
import torch
from gpytorch.priors import LogNormalPrior, NormalPrior

from roial_torch.population import PopulationPrior

D = torch.float64


def test_log_transform_is_gpytorchs_log_normal_and_identity_is_normal():
    x = torch.tensor([0.03, 0.1, 0.4], dtype=D)
    prior = PopulationPrior(torch.tensor(math.log(0.1), dtype=D), torch.tensor(0.5, dtype=D))
    t = lambda v: torch.tensor(v, dtype=D)  # noqa: E731
    torch.testing.assert_close(prior.log_prob(x), LogNormalPrior(t(math.log(0.1)), t(0.5)).log_prob(x))
    normal = PopulationPrior(t(-0.5), t(0.3), transform="identity")
    torch.testing.assert_close(normal.log_prob(x), NormalPrior(t(-0.5), t(0.3)).log_prob(x))


def test_logit_density_integrates_to_one_and_quantiles_invert_the_cdf():
    prior = PopulationPrior(torch.tensor(0.7, dtype=D), torch.tensor(0.8, dtype=D), transform="logit")
    s = torch.linspace(1e-6, 1 - 1e-6, 200001, dtype=D)
    density = prior.log_prob(s).exp()
    assert torch.trapezoid(density, s).item() == pytest.approx(1.0, abs=1e-6)
    q = prior.quantiles(torch.tensor([0.05, 0.5, 0.95], dtype=D)).reshape(-1)
    cdf = torch.cumulative_trapezoid(density, s)
    for level, value in zip((0.05, 0.5, 0.95), q.tolist()):
        assert cdf[(s[1:] < value).sum() - 1].item() == pytest.approx(level, abs=1e-3)
    assert prior.median().item() == pytest.approx(torch.sigmoid(torch.tensor(0.7)).item())
    assert prior.icdf(0.5).item() == pytest.approx(prior.median().item())


def test_learned_parameters_get_hyperpriors_and_fixed_ones_none():
    learned = PopulationPrior(torch.zeros(3, dtype=D), torch.tensor(0.5, dtype=D))
    assert [n for n, *_ in learned.named_priors()] == ["loc_prior", "scale_prior"]
    fixed = PopulationPrior(torch.zeros(3, dtype=D), torch.tensor(0.5, dtype=D), learn_loc=False, learn_scale=False)
    assert list(fixed.named_priors()) == [] and not any(p.requires_grad for p in fixed.parameters())
    # gradients reach the location and the spread
    value = learned.log_prob(torch.tensor([[0.5, 1.0, 2.0]], dtype=D)).sum()
    value.backward()
    assert learned.loc.grad is not None and learned.raw_scale.grad is not None


def test_samples_follow_the_distribution_and_errors_are_named():
    prior = PopulationPrior(torch.tensor([0.0, 1.0], dtype=D), torch.tensor(0.2, dtype=D))
    draws = prior.sample(torch.Size([20000]), generator=torch.Generator().manual_seed(0))
    assert draws.shape == (20000, 2)
    torch.testing.assert_close(draws.log().mean(0), torch.tensor([0.0, 1.0], dtype=D), atol=0.01, rtol=0)
    with pytest.raises(ValueError, match="transform"):
        PopulationPrior(torch.tensor(0.0), torch.tensor(1.0), transform="sqrt")
    with pytest.raises(ValueError, match="scale"):
        PopulationPrior(torch.tensor(0.0), torch.tensor(-1.0))
