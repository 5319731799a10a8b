import pytest
import torch

from roial_torch.likelihoods import OrdinalLikelihood, OrdinalPreferenceLikelihood, PreferenceLikelihood
from roial_torch.mlls import LaplaceMarginalLogLikelihood
from roial_torch.models import OrdinalPreferenceGP

D = torch.float64

#: The model's state_dict keys as they were before ``model.likelihood`` existed: saved states
#: must keep loading.
SAVED_KEYS = [
    'raw_utility_noise', 'ordinal_likelihood.raw_first_threshold', 'ordinal_likelihood.raw_threshold_gaps',
    'ordinal_likelihood.raw_noise', 'ordinal_likelihood.raw_threshold_gaps_constraint.lower_bound',
    'ordinal_likelihood.raw_threshold_gaps_constraint.upper_bound',
    'ordinal_likelihood.raw_noise_constraint.lower_bound',
    'ordinal_likelihood.raw_noise_constraint.upper_bound', 'ordinal_likelihood.noise_prior._buffered_loc',
    'ordinal_likelihood.noise_prior._buffered_scale', 'ordinal_likelihood.threshold_gaps_prior._buffered_loc',
    'ordinal_likelihood.threshold_gaps_prior._buffered_scale', 'ordinal_likelihood.first_threshold_prior.loc',
    'ordinal_likelihood.first_threshold_prior.scale', 'preference_likelihood.raw_noise',
    'preference_likelihood.raw_noise_constraint.lower_bound', 'preference_likelihood.raw_noise_constraint.upper_bound',
    'preference_likelihood.noise_prior._buffered_loc', 'preference_likelihood.noise_prior._buffered_scale',
    'covar_module.raw_outputscale', 'covar_module.base_kernel.raw_lengthscale',
    'covar_module.base_kernel.lengthscale_prior.lengthscale',  # InverseSquaredHalfCauchyPrior's centre (issue 27)
    'covar_module.base_kernel.raw_lengthscale_constraint.lower_bound',
    'covar_module.base_kernel.raw_lengthscale_constraint.upper_bound',
    'covar_module.raw_outputscale_constraint.lower_bound', 'covar_module.raw_outputscale_constraint.upper_bound',
    'covar_module.outputscale_prior._buffered_loc', 'covar_module.outputscale_prior._buffered_scale',
    'raw_utility_noise_constraint.lower_bound', 'raw_utility_noise_constraint.upper_bound',
    'utility_noise_prior._buffered_loc', 'utility_noise_prior._buffered_scale',
]


def _model(seed=0, noise=0.1):
    g = torch.Generator().manual_seed(seed)
    X = torch.rand(6, 3, generator=g, dtype=D)
    ordinal = OrdinalLikelihood(torch.tensor([-0.5, -0.1, 0.3, 0.7], dtype=D), torch.tensor(noise, dtype=D))
    return OrdinalPreferenceGP(X, [0, 1, 2, 3], [0, 4, 2, 1], [[1, 0], [3, 2]], ordinal_likelihood=ordinal)


def test_the_joint_likelihood_holds_the_models_own_likelihoods_and_changes_no_name():
    model = _model()
    lik = model.likelihood
    assert isinstance(lik, OrdinalPreferenceLikelihood)
    assert lik.ordinal is model.ordinal_likelihood and lik.preference is model.preference_likelihood
    assert list(model.state_dict()) == SAVED_KEYS
    assert [n for n, _ in model.named_parameters()] == [k for k in SAVED_KEYS if k.split(".")[-1].startswith("raw_")]


def test_a_state_saved_under_the_old_names_loads():
    saved = _model(noise=0.25).state_dict()
    model = _model()
    model.load_state_dict({k: saved[k] for k in SAVED_KEYS})
    assert model.ordinal_likelihood.noise.item() == pytest.approx(0.25)
    assert model.likelihood.ordinal.noise.item() == pytest.approx(0.25)


def test_calling_it_gives_the_ordinal_or_the_preference_marginals():
    model = _model().eval()
    X = torch.rand(2, 3, dtype=D)
    post = model(X)
    torch.testing.assert_close(model.likelihood(post).probs, model.ordinal_likelihood(post).probs)
    comps = torch.tensor([[0, 1]])
    torch.testing.assert_close(
        model.likelihood(post, comparisons=comps).probs, model.preference_likelihood(post, comps).probs
    )
    f = torch.randn(2, dtype=D)
    torch.testing.assert_close(model.likelihood(f).probs, model.ordinal_likelihood(f).probs)
    torch.testing.assert_close(
        model.likelihood(f, comparisons=comps).probs, model.preference_likelihood(f, comps).probs
    )


def test_the_mll_takes_the_likelihood_and_the_model_as_gpytorch_and_botorch_do():
    model = _model()
    with torch.no_grad():
        one = LaplaceMarginalLogLikelihood(model)()
        two = LaplaceMarginalLogLikelihood(model.likelihood, model)()
    assert one.item() == two.item()
    assert isinstance(LaplaceMarginalLogLikelihood(model).likelihood, OrdinalPreferenceLikelihood)


@pytest.mark.parametrize("which", ["other model", "ordinal only", "preference only"])
def test_the_mll_refuses_a_likelihood_that_is_not_the_models(which):
    model, other = _model(), _model(seed=1)
    likelihood = {
        "other model": other.likelihood,
        "ordinal only": model.ordinal_likelihood,
        "preference only": OrdinalPreferenceLikelihood(model.ordinal_likelihood, PreferenceLikelihood(0.02)),
    }[which]
    with pytest.raises(TypeError, match="model's joint likelihood"):
        LaplaceMarginalLogLikelihood(likelihood, model)
    with pytest.raises(TypeError, match="must be an OrdinalPreferenceGP"):
        LaplaceMarginalLogLikelihood(model.likelihood, "model")
