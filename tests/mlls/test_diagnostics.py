import warnings

import pytest
import torch

from roial_torch.likelihoods import OrdinalLikelihood, PreferenceLikelihood
from roial_torch.mlls import HyperparameterWarning, fit_hyperparameters
from roial_torch.mlls.diagnostics import PRIOR_INTERVAL, check_within_priors, prior_of
from roial_torch.models import OrdinalPreferenceGP
from roial_torch.simulation import GPPriorLandscape, SimulatedUser

D = torch.float64


def _study(ordinal_noise, n=60, seed=3):
    """A 2-D user with c_o = 0.1, c_p = 0.05; a model whose c_o (and prior) starts at ``ordinal_noise``."""
    g = torch.Generator().manual_seed(seed)
    X = torch.rand(n, 2, generator=g, dtype=D)
    user = SimulatedUser(
        GPPriorLandscape(2, lengthscale=0.3, seed=seed), num_categories=4, ordinal_noise=0.1,
        preference_noise=0.05, seed=seed, reference_points=torch.rand(2000, 2, generator=g, dtype=D),
    )
    idx = torch.cat([torch.arange(n)] * 2)
    labels = torch.tensor([int(user.label(X[i])) for i in idx])
    pairs = torch.stack([torch.arange(n - 1), torch.arange(1, n)], -1)
    wins = torch.tensor([bool(user.prefer(X[a], X[b])) for a, b in pairs])
    comps = torch.where(wins.unsqueeze(-1), pairs, pairs.flip(-1))
    ordinal = OrdinalLikelihood(user.thresholds.to(D), torch.tensor(ordinal_noise, dtype=D))
    model = OrdinalPreferenceGP(
        X, idx, labels, comps, ordinal_likelihood=ordinal, preference_likelihood=PreferenceLikelihood(0.05)
    )
    model.covar_module.base_kernel.lengthscale = torch.full((1, 2), 0.3, dtype=D)
    return model


def test_a_fit_far_out_in_the_prior_warns_naming_the_hyperparameter_and_the_value():
    model = _study(ordinal_noise=2.0)  # prior LogNormal(log 2, 0.5): 99% within [0.55, 7.3]
    message = r"moved ordinal_noise to 0\.\d+, outside its prior's 99% interval"
    with pytest.warns(HyperparameterWarning, match=message):
        values = fit_hyperparameters(model, learn=["ordinal_noise"])
    prior, value = prior_of(model, "ordinal_noise")
    assert value.item() == values["ordinal_noise"] < prior.icdf(torch.tensor(PRIOR_INTERVAL[0], dtype=D)).item()


def test_a_fit_that_stays_within_its_priors_is_silent():
    model = _study(ordinal_noise=0.1)
    with warnings.catch_warnings():
        warnings.simplefilter("error", HyperparameterWarning)
        fit_hyperparameters(model, learn=["ordinal_noise", "preference_noise"])


def test_each_entry_of_a_vector_hyperparameter_is_checked():
    model = _study(ordinal_noise=0.1)
    # the lengthscale prior (1 / l^2 ~ HalfCauchy(25)) has its 99.5% quantile at 2.26: 20 is far out, 0.2 is its median
    model.covar_module.base_kernel.lengthscale = torch.tensor([[0.2, 20.0]], dtype=D)
    with pytest.warns(HyperparameterWarning, match=r"lengthscales\[1\] to 20,") as record:
        messages = check_within_priors(model, ["lengthscales", "ordinal_noise"])
    assert len(messages) == len(record) == 1


def test_learning_outputscale_and_first_threshold_together_warns_before_the_fit():
    model = _study(ordinal_noise=0.1, n=20)
    with pytest.warns(HyperparameterWarning, match="'outputscale' and 'first_threshold'"):
        fit_hyperparameters(
            model, learn=["outputscale", "first_threshold"], optimizer_kwargs={"options": {"maxiter": 3}}
        )


def _free_both_gauge_directions(model):
    model.covar_module.raw_outputscale.requires_grad_(True)
    model.ordinal_likelihood.raw_first_threshold.requires_grad_(True)


def test_botorchs_fit_of_the_mll_warns_as_fit_hyperparameters_does_when_the_gauge_is_free():
    from botorch.fit import fit_gpytorch_mll

    from roial_torch.mlls import LaplaceMarginalLogLikelihood

    messages = {}
    for route in ("fit_hyperparameters", "fit_gpytorch_mll"):
        model = _study(ordinal_noise=0.1, n=20)
        _free_both_gauge_directions(model)
        with pytest.warns(HyperparameterWarning, match="'outputscale' and 'first_threshold'") as record:
            if route == "fit_hyperparameters":
                fit_hyperparameters(model, optimizer_kwargs={"options": {"maxiter": 3}})
            else:
                fit_gpytorch_mll(
                    LaplaceMarginalLogLikelihood(model.likelihood, model), optimizer_kwargs={"options": {"maxiter": 3}}
                )
        gauge = [str(w.message) for w in record if "first_threshold" in str(w.message)]
        assert len(gauge) == 1, gauge  # once per fit, not once per attempt
        messages[route] = gauge[0]
    assert messages["fit_hyperparameters"] == messages["fit_gpytorch_mll"]


def test_the_mll_is_silent_about_the_gauge_when_one_direction_is_fixed():
    from botorch.fit import fit_gpytorch_mll

    from roial_torch.mlls import LaplaceMarginalLogLikelihood

    for free in ("raw_outputscale", "raw_first_threshold", None):
        model = _study(ordinal_noise=0.1, n=20)
        if free == "raw_outputscale":
            model.covar_module.raw_outputscale.requires_grad_(True)
        elif free == "raw_first_threshold":
            model.ordinal_likelihood.raw_first_threshold.requires_grad_(True)
        mll = LaplaceMarginalLogLikelihood(model)
        with warnings.catch_warnings(record=True) as record:
            warnings.simplefilter("always")
            fit_gpytorch_mll(mll, optimizer_kwargs={"options": {"maxiter": 3}})
        assert not [w for w in record if "first_threshold" in str(w.message)], free
    _free_both_gauge_directions(model)
    with pytest.warns(HyperparameterWarning, match="only the priors fix the scale"):
        LaplaceMarginalLogLikelihood(model).train()  # a hand-written optimiser loop starts here too
