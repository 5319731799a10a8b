import pytest
import torch

from roial_torch.acquisition.information import ordinal_information
from roial_torch.acquisition.mixture import mixture_ordinal_information, ordinal_label_probabilities

D = torch.float64

MEANS = torch.tensor([[-0.6, 0.0, 0.4, 1.0], [-0.2, 0.1, 0.3, 0.6], [-0.9, -0.3, 0.8, 0.2]], dtype=D)
VARIANCES = torch.tensor([[0.01, 0.2, 0.05, 0.5], [0.03, 0.1, 0.3, 0.02], [0.2, 0.01, 0.1, 0.3]], dtype=D)
THRESHOLDS = torch.tensor([[-0.5, -0.1, 0.3, 0.7], [-0.5, 0.0, 0.2, 0.9], [-0.5, -0.3, 0.5, 0.6]], dtype=D)
NOISES = torch.tensor([0.1, 0.05, 0.2], dtype=D)


def _conditional_probs(f, b, c):
    """P(y | f) for the logistic link, ``... x r``."""
    inf = torch.full((1,), float("inf"), dtype=D)
    edges = torch.cat([-inf, b, inf])
    cdf = torch.sigmoid((edges - f.unsqueeze(-1)) / c)
    return cdf[..., 1:] - cdf[..., :-1]


def _entropy(p):
    return -(p * p.clamp_min(1e-300).log()).sum(-1)


def test_matches_monte_carlo_over_components_utility_and_label():
    info = mixture_ordinal_information(MEANS, VARIANCES, THRESHOLDS, NOISES)
    g = torch.Generator().manual_seed(0)
    N = 200_000
    k = torch.randint(0, 3, (N,), generator=g)
    f = MEANS[k] + VARIANCES[k].sqrt() * torch.randn(N, 4, generator=g, dtype=D)
    p = torch.empty(N, 4, 5, dtype=D)
    for j in range(3):
        rows = k == j
        p[rows] = _conditional_probs(f[rows], THRESHOLDS[j], NOISES[j])
    # I(y; f, theta) = H[E P(y | f, theta)] - E H[P(y | f, theta)]
    mc = _entropy(p.mean(0)) - _entropy(p).mean(0)
    torch.testing.assert_close(info, mc, rtol=0, atol=4e-3)


def test_one_component_is_the_ordinal_information():
    info = mixture_ordinal_information(MEANS[:1], VARIANCES[:1], THRESHOLDS[0], NOISES[:1])
    torch.testing.assert_close(info, ordinal_information(MEANS[0], VARIANCES[0], THRESHOLDS[0], NOISES[0]))


def test_the_mixtures_information_is_not_the_mean_of_the_components():
    info = mixture_ordinal_information(MEANS, VARIANCES, THRESHOLDS, NOISES)
    mean_of_components = torch.stack(
        [ordinal_information(MEANS[k], VARIANCES[k], THRESHOLDS[k], NOISES[k]) for k in range(3)]
    ).mean(0)
    # the Jensen gap H[mean P_k] - mean H[P_k]: the label's information about the hyperparameters
    probs = torch.stack(
        [ordinal_label_probabilities(MEANS[k], VARIANCES[k], THRESHOLDS[k], NOISES[k]) for k in range(3)]
    )
    gap = _entropy(probs.mean(0)) - _entropy(probs).mean(0)
    torch.testing.assert_close(info - mean_of_components, gap, rtol=0, atol=1e-6)
    assert (info - mean_of_components).max() > 0.1
    same = mixture_ordinal_information(
        MEANS[:1].expand(3, 4), VARIANCES[:1].expand(3, 4), THRESHOLDS[0], NOISES[0]
    )
    torch.testing.assert_close(same, ordinal_information(MEANS[0], VARIANCES[0], THRESHOLDS[0], NOISES[0]))


def test_label_probabilities_are_closed_form_marginals():
    p = ordinal_label_probabilities(MEANS[0], VARIANCES[0], THRESHOLDS[0], NOISES[0])
    g = torch.Generator().manual_seed(1)
    f = MEANS[0] + VARIANCES[0].sqrt() * torch.randn(200_000, 4, generator=g, dtype=D)
    torch.testing.assert_close(p, _conditional_probs(f, THRESHOLDS[0], NOISES[0]).mean(0), rtol=0, atol=3e-3)
    assert p.sum(-1).sub(1).abs().max() < 1e-7  # the probit mixture weights sum to 1 - 1e-8


def test_mismatched_components_are_refused():
    with pytest.raises(ValueError, match="one row per component"):
        mixture_ordinal_information(MEANS, VARIANCES[:2], THRESHOLDS, NOISES)
