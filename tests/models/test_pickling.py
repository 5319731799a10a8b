"""Models survive ``pickle`` and ``torch.save`` with identical predictions, priors and fits."""

import io
import pickle

import torch
from botorch.optim.utils import sample_all_priors
from botorch.posteriors.fully_bayesian import MCMC_DIM

from roial_torch.mlls import LaplaceMarginalLogLikelihood, sample_hyperparameters
from roial_torch.models import OrdinalPreferenceGP, load_hyperparameter_samples
from roial_torch.models.fully_bayesian import FullyBayesianOrdinalPreferenceGP

D = torch.float64


def _model(seed=0, n=8):
    g = torch.Generator().manual_seed(seed)
    X = torch.rand(n, 2, generator=g, dtype=D)
    labels = torch.randint(0, 5, (n,), generator=g)
    comps = torch.stack([torch.arange(1, n), torch.arange(n - 1)], -1)
    return OrdinalPreferenceGP(X, torch.arange(n), labels, comps)


def _pickle(model):
    return pickle.loads(pickle.dumps(model))


def _torch_save(model):
    buffer = io.BytesIO()
    torch.save(model, buffer)
    buffer.seek(0)
    return torch.load(buffer, weights_only=False)


def _log_prior(model):
    return sum(prior.log_prob(closure(module)).sum() for _, module, prior, closure, _ in model.named_priors())


def test_the_plain_model_round_trips_with_identical_predictions_and_evidence():
    model = _model()
    model.ordinal_likelihood.noise = 0.07  # not the default, so a rebuilt default would differ
    X = torch.rand(5, 2, dtype=D)
    mean, var = model.predict(X)
    post = model.posterior(X.unsqueeze(1))
    evidence = LaplaceMarginalLogLikelihood(model)()
    log_prior = _log_prior(model)
    for round_trip in (_pickle, _torch_save):
        copy = round_trip(model)
        assert isinstance(copy, OrdinalPreferenceGP) and copy is not model
        m2, v2 = copy.predict(X)
        assert torch.equal(m2, mean) and torch.equal(v2, var)
        assert torch.equal(copy.posterior(X.unsqueeze(1)).mean, post.mean)
        assert torch.equal(LaplaceMarginalLogLikelihood(copy)(), evidence)
        assert torch.equal(_log_prior(copy), log_prior)


def test_a_conditioned_model_round_trips_before_and_after_it_solves():
    model = _model()
    X = torch.rand(4, 2, dtype=D)
    model.predict(X)
    child = model.condition_on_feedback(torch.rand(1, 2, dtype=D), [8], [3], [[8, 7]])
    copy = _pickle(child)  # unsolved: holds its parent's state
    mean, var = child.predict(X)
    m2, v2 = copy.predict(X)
    torch.testing.assert_close(m2, mean, rtol=0, atol=1e-12)
    torch.testing.assert_close(v2, var, rtol=0, atol=1e-12)


def test_the_prior_setting_closures_still_skip_fixed_hyperparameters_after_a_round_trip():
    copy = _pickle(_model())
    b1 = copy.ordinal_likelihood.thresholds[0].item()
    outputscale = copy.covar_module.outputscale.item()
    noise = copy.ordinal_likelihood.noise.item()
    torch.manual_seed(0)
    sample_all_priors(copy)
    assert copy.ordinal_likelihood.thresholds[0].item() == b1  # fixed: kept
    assert copy.covar_module.outputscale.item() == outputscale  # fixed: kept
    assert copy.ordinal_likelihood.noise.item() != noise  # learnable: drawn from its prior


def test_the_fully_bayesian_model_round_trips_with_identical_mixture_predictions():
    model = _model()
    samples = sample_hyperparameters(model, num_samples=3, generator=0)
    fb = load_hyperparameter_samples(model, samples)
    X = torch.rand(6, 2, dtype=D)
    mean, var = fb.predict(X)
    probs = fb.label_probabilities(X)
    post = fb.posterior(X.unsqueeze(1))
    for round_trip in (_pickle, _torch_save):
        copy = round_trip(fb)
        assert isinstance(copy, FullyBayesianOrdinalPreferenceGP) and copy.num_mcmc_samples == 3
        m2, v2 = copy.predict(X)
        assert torch.equal(m2, mean) and torch.equal(v2, var)
        assert torch.equal(copy.label_probabilities(X), probs)
        got = copy.posterior(X.unsqueeze(1))
        assert torch.equal(got.mean, post.mean) and got.mean.shape[MCMC_DIM] == 3
