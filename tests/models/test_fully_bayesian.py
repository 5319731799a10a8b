import pytest
import torch
from botorch.acquisition import UpperConfidenceBound, qSimpleRegret, qUpperConfidenceBound
from botorch.optim import optimize_acqf_discrete
from botorch.posteriors.fully_bayesian import MCMC_DIM, GaussianMixturePosterior
from botorch.sampling import SobolQMCNormalSampler
from botorch.utils.transforms import is_ensemble, is_fully_bayesian

from roial_torch.models import OrdinalPreferenceGP
from roial_torch.models.fully_bayesian import (
    FullyBayesianOrdinalPreferenceGP,
    load_hyperparameter_samples,
    set_hyperparameters,
)

D = torch.float64


def _model(seed=0, n=10):
    g = torch.Generator().manual_seed(seed)
    X = torch.rand(n, 2, generator=g, dtype=D)
    labels = torch.randint(0, 5, (n,), generator=g)
    comps = torch.stack([torch.arange(1, n), torch.arange(n - 1)], -1)
    return OrdinalPreferenceGP(X, torch.arange(n), labels, comps)


#: three samples that differ in every hyperparameter (K = 3)
SAMPLES = {
    "ordinal_noise": torch.tensor([[0.05], [0.1], [0.3]], dtype=D),
    "threshold_gaps": torch.tensor([[0.4, 0.4, 0.4], [0.2, 0.5, 0.3], [0.6, 0.3, 0.8]], dtype=D),
    "preference_noise": torch.tensor([[0.02], [0.05], [0.01]], dtype=D),
    "lengthscales": torch.tensor([[0.2, 0.2], [0.1, 0.5], [0.6, 0.3]], dtype=D),
}


def _own_values(model):
    return {
        "ordinal_noise": model.ordinal_likelihood.noise.detach().reshape(1, -1),
        "threshold_gaps": model.ordinal_likelihood.threshold_gaps.detach().reshape(1, -1),
        "preference_noise": model.preference_likelihood.noise.detach().reshape(1, -1),
        "lengthscales": model.covar_module.base_kernel.lengthscale.detach().reshape(1, -1),
    }


def test_members_carry_the_samples_and_the_posterior_has_botorchs_shapes():
    model = _model()
    fb = load_hyperparameter_samples(model, SAMPLES)
    assert fb.batch_shape == torch.Size([3]) and fb.num_outputs == 1 and fb.num_mcmc_samples == 3
    assert is_fully_bayesian(fb) and is_ensemble(fb)
    for k, m in enumerate(fb.models):
        assert m.ordinal_likelihood.noise.item() == pytest.approx(SAMPLES["ordinal_noise"][k].item())
        lengthscales = m.covar_module.base_kernel.lengthscale.detach().reshape(-1)
        torch.testing.assert_close(lengthscales, SAMPLES["lengthscales"][k])
    assert model.ordinal_likelihood.noise.item() == pytest.approx(0.1)  # the single model is not changed
    X = torch.rand(4, 2, 2, dtype=D)
    post = fb.posterior(X)
    assert isinstance(post, GaussianMixturePosterior)
    assert post.mean.shape == (4, 3, 2, 1) and post.mixture_mean.shape == (4, 2, 1)
    for k, m in enumerate(fb.models):
        single = m.posterior(X)
        torch.testing.assert_close(post.mean.select(MCMC_DIM, k), single.mean)
        torch.testing.assert_close(post.distribution.covariance_matrix[:, k], single.distribution.covariance_matrix)
    assert fb.posterior(X[0]).mean.shape == (3, 2, 1)


def test_one_member_with_the_models_values_is_the_single_model():
    model = _model()
    fb = load_hyperparameter_samples(model, _own_values(model))
    X = torch.rand(6, 2, dtype=D)
    post, single = fb.posterior(X), model.posterior(X)
    assert torch.equal(post.mixture_mean, single.mean)
    assert torch.equal(post.distribution.covariance_matrix[0], single.distribution.covariance_matrix)
    mean, var = fb.predict(X)
    m1, v1 = model.predict(X)
    assert torch.equal(mean, m1)
    torch.testing.assert_close(var, v1, rtol=0, atol=1e-14)
    model.eval()
    torch.testing.assert_close(fb.label_probabilities(X), model.likelihood(model(X)).probs, rtol=0, atol=1e-12)


def test_mixture_mean_and_variance_match_monte_carlo_over_members_and_utility():
    fb = load_hyperparameter_samples(_model(), SAMPLES)
    X = torch.rand(5, 2, dtype=D)
    mean, var = fb.predict(X)
    means, variances = fb.predict_members(X)
    g = torch.Generator().manual_seed(1)
    N = 400_000
    k = torch.randint(0, 3, (N,), generator=g)
    f = means[k] + variances[k].sqrt() * torch.randn(N, 5, generator=g, dtype=D)
    se = f.std(0) / N**0.5
    assert ((f.mean(0) - mean).abs() < 4 * se).all()
    torch.testing.assert_close(f.var(0), var, rtol=0.01, atol=1e-4)
    post = fb.posterior(X.unsqueeze(-2))
    torch.testing.assert_close(post.mixture_mean.reshape(-1), mean)
    torch.testing.assert_close(post.mixture_variance.reshape(-1), var)


def test_label_probabilities_are_the_mixtures_not_the_labels_of_the_averaged_utility():
    fb = load_hyperparameter_samples(_model(), SAMPLES)
    X = torch.rand(4, 2, dtype=D)
    probs = fb.label_probabilities(X)
    means, variances = fb.predict_members(X)
    g = torch.Generator().manual_seed(2)
    torch.manual_seed(2)
    N = 200_000
    k = torch.randint(0, 3, (N,), generator=g)
    f = means[k] + variances[k].sqrt() * torch.randn(N, 4, generator=g, dtype=D)
    labels = torch.empty(N, 4, dtype=torch.long)
    for j, m in enumerate(fb.models):  # each draw answered by its own member's likelihood
        rows = k == j
        labels[rows] = m.ordinal_likelihood(f[rows]).sample()
    freq = torch.nn.functional.one_hot(labels, 5).double().mean(0)
    se = (probs * (1 - probs) / N).sqrt()
    assert ((freq - probs).abs() < 4.5 * se + 1e-9).all()
    # one likelihood on the mixture's Gaussian (mean and variance of the averaged utility) differs
    from gpytorch.distributions import MultivariateNormal
    from linear_operator.operators import DiagLinearOperator

    mean, var = fb.predict(X)
    averaged = fb.models[1].ordinal_likelihood.marginal(MultivariateNormal(mean, DiagLinearOperator(var))).probs
    assert (averaged - probs).abs().max() > 0.02


def test_botorch_acquisitions_reduce_over_the_members():
    fb = load_hyperparameter_samples(_model(), SAMPLES)
    choices = torch.rand(30, 2, dtype=D)
    means, variances = fb.predict_members(choices)
    ucb = UpperConfidenceBound(fb, beta=4.0)
    expected = (means + 2.0 * variances.sqrt()).mean(0)
    torch.testing.assert_close(ucb(choices.unsqueeze(-2)), expected)
    x, value = optimize_acqf_discrete(ucb, q=1, choices=choices)
    assert torch.equal(x[0], choices[expected.argmax()])
    sampler = SobolQMCNormalSampler(torch.Size([2048]), seed=0)
    regret = qSimpleRegret(fb, sampler=sampler)(choices.unsqueeze(-2))
    torch.testing.assert_close(regret, means.mean(0), rtol=0, atol=0.03)
    qucb = qUpperConfidenceBound(fb, beta=4.0, sampler=SobolQMCNormalSampler(torch.Size([2048]), seed=0))
    torch.testing.assert_close(qucb(choices.unsqueeze(-2)), expected, rtol=0, atol=0.05)
    x, _ = optimize_acqf_discrete(qucb, q=2, choices=choices)
    assert x.shape == (2, 2)


def test_condition_on_feedback_conditions_every_member():
    model = _model(n=8)
    fb = load_hyperparameter_samples(model, SAMPLES)
    new_x = torch.rand(1, 2, dtype=D)
    more = fb.condition_on_feedback(new_x, torch.tensor([8]), torch.tensor([3]), torch.tensor([[8, 7]]))
    assert more.num_datapoints == 9 and more.num_mcmc_samples == 3
    X = torch.rand(5, 2, dtype=D)
    for m_new, m_old in zip(more.models, fb.models):
        expected = m_old.condition_on_feedback(new_x, torch.tensor([8]), torch.tensor([3]), torch.tensor([[8, 7]]))
        torch.testing.assert_close(m_new.predict(X), expected.predict(X))


def test_bad_samples_and_members_are_refused():
    model = _model()
    with pytest.raises(ValueError, match="K x size"):
        load_hyperparameter_samples(model, {"ordinal_noise": torch.ones(3, 1), "lengthscales": torch.ones(2, 2)})
    with pytest.raises(ValueError, match="first threshold and the outputscale"):
        load_hyperparameter_samples(model, {"outputscale": torch.ones(2, 1, dtype=D)})
    with pytest.raises(ValueError, match="2 positive value"):
        set_hyperparameters(model, {"lengthscales": torch.ones(3, dtype=D)})
    with pytest.raises(ValueError, match="share the data"):
        FullyBayesianOrdinalPreferenceGP([model, _model(seed=1)])
    with pytest.raises(ValueError, match="at least one member"):
        FullyBayesianOrdinalPreferenceGP([])
