import copy
import pickle

import pytest
import torch

from roial_torch.likelihoods import OrdinalLikelihood, PreferenceLikelihood
from roial_torch.mlls import LaplaceMarginalLogLikelihood
from roial_torch.models import OrdinalPreferenceGP
from roial_torch.population import (
    InformedKernel,
    InformedMean,
    ParticipantOrdinalLikelihood,
    ParticipantPreferenceLikelihood,
    PopulationGP,
    PopulationKernel,
    PopulationPrior,
    SharedLandscape,
)

D = torch.float64


def _informed(pop, share):
    """A new participant's prior from a PopulationGP (what Population.participant_prior builds)."""
    state = pop.laplace_state()
    kern = pop.covar_module
    weights = kern.share.detach().sqrt()[pop.participants]
    landscape = SharedLandscape(kern.shared_kernel, pop.datapoints[:, :-1], weights, state.alpha, state.M)
    prior = PopulationPrior(torch.tensor(0.0, dtype=D), torch.tensor(1.0, dtype=D), transform="logit",
                            learn_loc=False, learn_scale=False)
    covar = InformedKernel(landscape, kern.personal_kernel, share, prior)
    return covar, InformedMean(covar)


def _with_newcomer(pop, share):
    """The same population with one more participant (share ``share``) who has no answer yet."""
    P = pop.num_participants
    kern = pop.covar_module
    shares = torch.cat([kern.share.detach(), torch.tensor([share], dtype=D)])
    kernel = PopulationKernel(copy.deepcopy(kern.shared_kernel), copy.deepcopy(kern.personal_kernel),
                              num_participants=P + 1, shares=shares)
    o, p = pop.participant_ordinal, pop.participant_preference
    ordinal = ParticipantOrdinalLikelihood(P + 1, torch.cat([o.thresholds.detach(), o.thresholds[:1].detach()]),
                                           torch.cat([o.noise.detach(), o.noise[:1].detach()]))
    preference = ParticipantPreferenceLikelihood(P + 1, torch.cat([p.noise.detach(), p.noise[:1].detach()]))
    return PopulationGP(pop.datapoints, pop.ordinal_indices, pop.ordinal_labels, pop.comparisons,
                        ordinal_likelihood=ordinal, preference_likelihood=preference, covar_module=kernel,
                        utility_noise=pop.utility_noise.item(), newton_tolerance=1e-12)


@pytest.mark.parametrize("share", [0.0, 0.3, 0.8])
def test_the_prior_is_the_populations_predictive_of_a_new_member(small_population, share):
    pop = small_population
    covar, mean = _informed(pop, share)
    joint = _with_newcomer(pop, share)
    Xt = torch.rand(7, 2, dtype=D)
    post = joint.posterior(torch.cat([Xt, torch.full((7, 1), 3.0, dtype=D)], -1))
    with torch.no_grad():
        torch.testing.assert_close(mean(Xt), post.mean.reshape(-1), atol=1e-7, rtol=0)
        torch.testing.assert_close(covar(Xt).to_dense(), post.distribution.covariance_matrix, atol=1e-8, rtol=0)
        torch.testing.assert_close(covar(Xt, diag=True), post.variance.reshape(-1), atol=1e-8, rtol=0)


def _newcomer_data(n=10, seed=3):
    g = torch.Generator().manual_seed(seed)
    X = torch.rand(n, 2, generator=g, dtype=D)
    labels = torch.randint(0, 5, (n,), generator=g)
    comps = torch.stack([torch.arange(1, n), torch.arange(n - 1)], -1)
    return X, torch.arange(n), labels, comps


def _model(covar, mean, data, **kw):
    return OrdinalPreferenceGP(*data, ordinal_likelihood=OrdinalLikelihood([-0.5, -0.1, 0.3, 0.7], 0.1),
                               preference_likelihood=PreferenceLikelihood(0.05), covar_module=covar,
                               mean_module=mean, utility_noise=1e-2, newton_tolerance=1e-12, **kw)


def test_a_share_of_zero_is_the_individual_model_with_the_personal_kernel(small_population):
    covar, mean = _informed(small_population, 0.0)
    data = _newcomer_data()
    informed = _model(covar, mean, data)
    alone = _model(small_population.covar_module.personal_kernel, None, data)
    torch.testing.assert_close(informed.utility, alone.utility, atol=1e-10, rtol=0)
    Xt = torch.rand(6, 2, dtype=D)
    for a, b in zip(informed.predict(Xt), alone.predict(Xt)):
        torch.testing.assert_close(a, b, atol=1e-10, rtol=0)


def test_with_answers_it_is_close_to_one_solve_over_everyone(small_population):
    # the population's posterior held fixed (the participant's model) against one joint solve
    # with the newcomer's answers appended: the same to within the Laplace approximation's change
    pop, share = small_population, 0.6
    covar, mean = _informed(pop, share)
    X, idx, labels, comps = _newcomer_data()
    informed = _model(covar, mean, (X, idx, labels, comps))
    joint = _with_newcomer(pop, share)
    n = pop.num_datapoints
    joint = joint.condition_on_feedback(torch.cat([X, torch.full((10, 1), 3.0, dtype=D)], -1), idx + n, labels,
                                        comps + n)
    joint.participant_ordinal.thresholds = torch.cat([joint.participant_ordinal.thresholds[:3].detach(),
                                                      torch.tensor([[-0.5, -0.1, 0.3, 0.7]], dtype=D)])
    joint.participant_ordinal.noise = torch.cat([joint.participant_ordinal.noise[:3].detach(),
                                                 torch.tensor([0.1], dtype=D)])
    joint.participant_preference.noise = torch.cat([joint.participant_preference.noise[:3].detach(),
                                                    torch.tensor([0.05], dtype=D)])
    Xt = torch.rand(20, 2, dtype=D)
    m1, v1 = informed.predict(Xt)
    m2, v2 = joint.predict(torch.cat([Xt, torch.full((20, 1), 3.0, dtype=D)], -1))
    assert (m1 - m2).abs().max() < 0.05 and (v1 - v2).abs().max() < 0.02


def test_the_share_is_a_hyperparameter_with_exact_evidence_gradients(small_population):
    from roial_torch.mlls import fit_hyperparameters, hyperparameter_parameters

    covar, mean = _informed(small_population, 0.5)
    model = _model(covar, mean, _newcomer_data())
    assert hyperparameter_parameters(model)["population_share"] is covar.raw_share
    mll = LaplaceMarginalLogLikelihood(model)
    (grad,) = torch.autograd.grad(mll.log_evidence(), covar.raw_share)
    h, values = 1e-5, []
    for step in (h, -h):
        with torch.no_grad():
            covar.raw_share += step
            values.append(mll.log_evidence().item())
            covar.raw_share -= step
    assert grad.item() == pytest.approx((values[0] - values[1]) / (2 * h), rel=1e-5, abs=1e-7)
    # the prior is counted once (the mean reads the kernel's share, it does not hold the kernel)
    assert [n for n, *_ in model.named_priors()].count("covar_module.share_prior") == 1
    values = fit_hyperparameters(model, learn=("population_share",), optimizer_kwargs={"options": {"maxiter": 20}})
    assert 0.0 < values["population_share"] < 1.0


def test_the_memo_returns_what_a_fresh_computation_does_and_is_shared_by_copies_not_pickles(small_population):
    covar, mean = _informed(small_population, 0.4)
    Xt = torch.rand(9, 2, dtype=D)
    first = covar(Xt).to_dense()
    again = covar(Xt.clone()).to_dense()  # equal values: from the memo
    assert torch.equal(first, again) and len(covar._memo.entries) > 0
    fresh = covar._parts(Xt, Xt, False)
    torch.testing.assert_close(first, 0.4 * fresh[0] + 0.6 * fresh[1], atol=1e-12, rtol=0)
    copied = copy.deepcopy(covar)
    assert copied._memo is covar._memo
    restored = pickle.loads(pickle.dumps(covar))
    assert restored._memo.entries == []
    torch.testing.assert_close(restored(Xt).to_dense(), first)
    # a gradient through the inputs is never served from the memo
    Xg = Xt.clone().requires_grad_(True)
    covar(Xg, diag=True).sum().backward()
    assert Xg.grad is not None and Xg.grad.abs().sum() > 0


def test_the_sites_of_an_informed_model_are_the_tables_with_the_share(small_population):
    from roial_torch.hyperparameters import (
        HYPERPARAMETERS,
        TABLE,
        hyperparameter_parameters,
        hyperparameter_sites,
        hyperparameter_values,
        prior_of,
    )

    # the table's names are what a population-informed model resolves, the share with them

    covar, mean = _informed(small_population, 0.3)
    model = _model(covar, mean, _newcomer_data())
    sites = hyperparameter_sites(model)
    assert tuple(sites) == HYPERPARAMETERS
    assert all(sites[h.name].raw == h.raw and sites[h.name].prior == h.prior for h in TABLE)
    present = hyperparameter_parameters(model)
    assert present["population_share"] is covar.raw_share is getattr(sites["population_share"].module, "raw_share")
    _, value = prior_of(model, "population_share")
    assert value.item() == pytest.approx(0.3) and hyperparameter_values(model)["population_share"] == pytest.approx(0.3)
