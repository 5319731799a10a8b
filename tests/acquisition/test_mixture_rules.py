"""Every acquisition rule takes a fully Bayesian model: checked against Monte Carlo over its members."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
import torch

from roial_torch.acquisition import (
    RegionOfInterest,
    ROIExpectedLabelErrorReduction,
    ROIInformationGain,
    ROIIntegratedVarianceReduction,
    ROIPenalizedAcquisitionFunction,
    ROIRestrictedAcquisitionFunction,
    ROIUncertaintySampling,
)
from roial_torch.acquisition.information import feedback_probabilities
from roial_torch.acquisition.mixture import mixture_feedback_information
from roial_torch.likelihoods import OrdinalLikelihood, PreferenceLikelihood
from roial_torch.models import OrdinalPreferenceGP
from roial_torch.models.fully_bayesian import load_hyperparameter_samples, members, set_hyperparameters

D = torch.float64


def _entropy(p):
    return -(p * p.clamp_min(1e-300).log()).sum(-1)


def _conditional(f1, f2, b, c_o, c_p):
    """P(s, y | f) (logit links), ``... x 2r``: s = 1 (x preferred) first."""
    inf = torch.full((1,), float("inf"), dtype=D)
    edges = torch.cat([-inf, b, inf])
    cdf = torch.sigmoid((edges - f1.unsqueeze(-1)) / c_o)
    p_y = cdf[..., 1:] - cdf[..., :-1]
    p_s = torch.sigmoid((f1 - f2) / c_p).unsqueeze(-1)
    return torch.cat([p_s * p_y, (1 - p_s) * p_y], -1)


MEMBERS = [
    SimpleNamespace(ordinal_likelihood=SimpleNamespace(thresholds=torch.tensor(b, dtype=D), noise=torch.tensor(c, dtype=D),
                                                       link="logit"),
                    preference_likelihood=SimpleNamespace(noise=torch.tensor(cp, dtype=D), link="logit"))
    for b, c, cp in (([-0.5, -0.1, 0.3, 0.7], 0.1, 0.02), ([-0.5, 0.1, 0.4, 1.0], 0.05, 0.2), ([-0.5, -0.3, 0.0, 0.4], 0.3, 0.05))
]
MEANS = torch.tensor([[[0.1, -0.2], [-0.6, 0.3]], [[0.3, 0.0], [-0.4, 0.5]], [[-0.2, -0.1], [-0.7, 0.1]]], dtype=D)
COVS = torch.tensor([[[0.2, 0.05], [0.05, 0.1]], [[0.05, 0.0], [0.0, 0.3]]], dtype=D).expand(3, 2, 2, 2).clone()
COVS[1] *= 0.5


def test_feedback_probabilities_and_the_mixtures_information_against_monte_carlo():
    g = torch.Generator().manual_seed(0)
    N = 200_000
    k = torch.randint(0, 3, (N,), generator=g)
    L = torch.linalg.cholesky(COVS)  # 3 x 2 x 2 x 2
    z = torch.randn(N, 2, 2, generator=g, dtype=D)
    f = MEANS[k] + (L[k] @ z.unsqueeze(-1)).squeeze(-1)  # N x 2 candidates x 2
    p = torch.empty(N, 2, 10, dtype=D)
    for j, m in enumerate(MEMBERS):
        rows = k == j
        p[rows] = _conditional(f[rows, :, 0], f[rows, :, 1], m.ordinal_likelihood.thresholds,
                               m.ordinal_likelihood.noise, m.preference_likelihood.noise)
        # each member's predictive probabilities of the outcomes
        o = m.ordinal_likelihood
        probs = feedback_probabilities(MEANS[j], COVS[j], o.thresholds, o.noise, m.preference_likelihood.noise)
        torch.testing.assert_close(probs, p[rows].mean(0), rtol=0, atol=4e-3)
    mc = _entropy(p.mean(0)) - _entropy(p).mean(0)  # I(s, y; f, theta)
    info = mixture_feedback_information(MEANS, COVS, MEMBERS)
    torch.testing.assert_close(info, mc, rtol=0, atol=5e-3)
    # the mixture's information is not the mean of the members': the Jensen gap is large here
    from roial_torch.acquisition.information import ordinal_preference_information

    mean_of_members = torch.stack([
        ordinal_preference_information(MEANS[j], COVS[j], m.ordinal_likelihood.thresholds, m.ordinal_likelihood.noise,
                                       m.preference_likelihood.noise) for j, m in enumerate(MEMBERS)
    ]).mean(0)
    assert (info - mean_of_members).min() > 0.05


def test_one_ordinal_only_and_one_preference_only():
    one = mixture_feedback_information(MEANS[:1].expand(2, 2, 2), COVS[:1].expand(2, 2, 2, 2), MEMBERS[:1] * 2)
    from roial_torch.acquisition.information import ordinal_preference_information

    m = MEMBERS[0]
    alone = ordinal_preference_information(MEANS[0], COVS[0], m.ordinal_likelihood.thresholds,
                                           m.ordinal_likelihood.noise, m.preference_likelihood.noise)
    torch.testing.assert_close(one, alone, rtol=0, atol=1e-10)  # identical members: no gap
    for feedback, n in ((("ordinal",), 5), (("preference",), 2)):
        probs = feedback_probabilities(MEANS[0], COVS[0], m.ordinal_likelihood.thresholds, m.ordinal_likelihood.noise,
                                       m.preference_likelihood.noise, feedback=feedback)
        assert probs.shape == (2, n)
        torch.testing.assert_close(probs.sum(-1), torch.ones(2, dtype=D))


# ---------------------------------------------------------------------- on a model
@pytest.fixture(scope="module")
def built():
    g = torch.Generator().manual_seed(3)
    X = torch.rand(14, 2, generator=g, dtype=D)
    f = torch.sin(4 * X[:, 0]) + X[:, 1] - 0.3
    labels = (f.unsqueeze(-1) > torch.tensor([-0.5, -0.1, 0.3, 0.7], dtype=D)).sum(-1)
    comps = torch.tensor([[i, i - 1] if f[i] > f[i - 1] else [i - 1, i] for i in range(1, 14)])
    model = OrdinalPreferenceGP(
        X, ordinal_indices=torch.arange(14), ordinal_labels=labels, comparisons=comps,
        ordinal_likelihood=OrdinalLikelihood(torch.tensor([-0.5, -0.1, 0.3, 0.7], dtype=D), noise=0.1),
        preference_likelihood=PreferenceLikelihood(noise=0.02),
    )
    samples = {
        "ordinal_noise": torch.tensor([[0.05], [0.1], [0.3]], dtype=D),
        "threshold_gaps": torch.tensor([[0.4, 0.4, 0.4], [0.6, 0.3, 0.5], [0.3, 0.5, 0.3]], dtype=D),
        "preference_noise": torch.tensor([[0.02], [0.1], [0.05]], dtype=D),
    }
    singles = []  # the members built alone, as single models: the independent reference
    for k in range(3):
        single = model._copy()
        set_hyperparameters(single, {name: v[k] for name, v in samples.items()})
        singles.append(single.eval())
    return load_hyperparameter_samples(model, samples), singles


@pytest.fixture(scope="module")
def fb(built):
    return built[0]


@pytest.fixture(scope="module")
def singles(built):
    return built[1]


GRID = torch.stack(torch.meshgrid(torch.linspace(0, 1, 9, dtype=D), torch.linspace(0, 1, 9, dtype=D),
                                  indexing="ij"), -1).reshape(-1, 2)


def test_information_gain_of_a_mixture_model(fb, singles):
    prev = GRID[40:41]
    acqf = ROIInformationGain(fb, prev)
    with torch.no_grad():
        values = acqf(GRID.unsqueeze(-2))
        parts = [m.predict_with_reference(GRID, prev) for m in singles]
    want = mixture_feedback_information(torch.stack([p[0] for p in parts]), torch.stack([p[1] for p in parts]),
                                        singles)
    torch.testing.assert_close(values, want, rtol=0, atol=1e-8)
    each = torch.stack([ROIInformationGain(m, prev)(GRID.unsqueeze(-2)).detach() for m in singles])
    assert (values - each.mean(0) >= -1e-9).all() and (values - each.mean(0)).max() > 1e-3
    roi = RegionOfInterest(-0.45)
    inside = roi.mask(fb, GRID)
    index, value, num = acqf.discrete_argmax(GRID, roi=roi)
    assert num == int(inside.sum()) and 0 < num < GRID.shape[0]
    assert index == int(torch.where(inside, values, torch.tensor(-torch.inf, dtype=D)).argmax())
    assert value == pytest.approx(float(values[index]))
    first = ROIInformationGain(fb)  # first trial: the label alone
    with torch.no_grad():
        means, variances = fb.predict_members(GRID)
    from roial_torch.acquisition.mixture import mixture_ordinal_information

    b = fb.thresholds
    c = members(fb).ordinal_noise
    torch.testing.assert_close(first(GRID.unsqueeze(-2)).detach(), mixture_ordinal_information(means, variances, b, c),
                               rtol=0, atol=2e-3)  # the 2- and 4-component mixtures of the logistic differ a little


def test_look_aheads_average_their_members_over_the_mixtures_region(fb, singles):
    roi = RegionOfInterest(-0.45)
    prev = GRID[40:41]
    inside = roi.mask(fb, GRID)
    for cls in (ROIIntegratedVarianceReduction, ROIExpectedLabelErrorReduction):
        acqf = cls(fb, GRID, prev, roi=roi)
        with torch.no_grad():
            values = acqf(GRID.unsqueeze(-2))
            want = torch.stack([cls(m, GRID[inside], prev)(GRID.unsqueeze(-2)) for m in singles]).mean(0)
        torch.testing.assert_close(values, want, rtol=1e-7, atol=1e-10)
        assert values.max() > 0


def test_uncertainty_sampling_and_the_wrappers_take_a_mixture(fb):
    from botorch.optim import optimize_acqf_discrete

    us = ROIUncertaintySampling(fb)
    with torch.no_grad():
        torch.testing.assert_close(us(GRID.unsqueeze(-2)), fb.predict(GRID)[1])
    roi = RegionOfInterest(-0.45)
    inside = roi.mask(fb, GRID)
    x, _ = optimize_acqf_discrete(ROIRestrictedAcquisitionFunction(us, roi), q=1, choices=GRID)
    var = fb.predict(GRID)[1]
    best = int(torch.where(inside, var, torch.tensor(-1.0, dtype=D)).argmax())
    torch.testing.assert_close(x[0], GRID[best])
    pen = ROIPenalizedAcquisitionFunction(us, roi.soft())
    with torch.no_grad():
        v = pen(GRID.unsqueeze(-2))
    assert torch.isfinite(v).all() and bool((v[inside] > v[~inside].max() - 5).all())


def test_a_botorch_acquisition_averaging_over_the_members_works(fb):
    from botorch.acquisition import qUpperConfidenceBound
    from botorch.optim import optimize_acqf_discrete

    acqf = qUpperConfidenceBound(fb, beta=4.0)
    x, value = optimize_acqf_discrete(acqf, q=1, choices=GRID)
    means, variances = fb.predict_members(GRID)
    # q = 1: the mean over members of mu_k + sqrt(beta pi / 2) sigma_k (BoTorch's qUCB in expectation);
    # Monte Carlo here, so the maximiser is checked to be near the analytic one
    analytic = (means + (4.0 * torch.pi / 2) ** 0.5 * variances.sqrt()).mean(0)
    assert float(analytic[(GRID == x).all(-1)]) > float(analytic.max()) - 0.1
