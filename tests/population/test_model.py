import numpy as np
import pytest
import torch
from scipy.optimize import minimize

from roial_torch.likelihoods import OrdinalLikelihood, PreferenceLikelihood
from roial_torch.mlls import LaplaceMarginalLogLikelihood
from roial_torch.models import OrdinalPreferenceGP
from roial_torch.models.ordinal_preference_gp import default_covar_module
from roial_torch.population import (
    ParticipantOrdinalLikelihood,
    ParticipantPreferenceLikelihood,
    PopulationGP,
    PopulationKernel,
)

D = torch.float64
THRESHOLDS = (-0.5, -0.1, 0.3, 0.7)


def _single(X, idx, labels, comps, b, c_o, c_p, kernel):
    return OrdinalPreferenceGP(X, idx, labels, comps, ordinal_likelihood=OrdinalLikelihood(b, c_o),
                               preference_likelihood=PreferenceLikelihood(c_p), covar_module=kernel,
                               utility_noise=1e-2, newton_tolerance=1e-12)


def _assert_same(pop_state, single_state, atol=1e-10):
    torch.testing.assert_close(pop_state.f, single_state.f, atol=atol, rtol=0)
    torch.testing.assert_close(pop_state.M, single_state.M, atol=atol, rtol=0)


@pytest.mark.parametrize("share", [0.0, 0.7])
def test_a_population_of_one_is_the_single_model(share, make_population_data):
    population_data = make_population_data
    # one participant: shared + personal with one kernel has the single model's prior, whatever the share
    X, idx, labels, comps = population_data(num_participants=1)
    kernel = default_covar_module(2)
    ordinal = ParticipantOrdinalLikelihood(1, THRESHOLDS, 0.1)
    pop = PopulationGP(X, idx, labels, comps, ordinal_likelihood=ordinal,
                       preference_likelihood=ParticipantPreferenceLikelihood(1, 0.05),
                       covar_module=PopulationKernel(kernel, num_participants=1, shares=share),
                       utility_noise=1e-2, newton_tolerance=1e-12)
    single = _single(X[:, :2], idx, labels, comps, THRESHOLDS, 0.1, 0.05, kernel)
    _assert_same(pop.laplace_state(), single.laplace_state())
    Xt = torch.rand(6, 2, dtype=D)
    for a, b in zip(pop.predict(torch.cat([Xt, torch.zeros(6, 1, dtype=D)], -1)), single.predict(Xt)):
        torch.testing.assert_close(a, b, atol=1e-10, rtol=0)
    torch.testing.assert_close(LaplaceMarginalLogLikelihood(pop).log_evidence(),
                               LaplaceMarginalLogLikelihood(single).log_evidence(), atol=1e-10, rtol=0)


def test_participants_with_no_share_are_independent_single_models(make_population):
    pop = make_population(shares=0.0)
    ordinal, preference = pop.participant_ordinal, pop.participant_preference
    X, p = pop.datapoints, pop.participants
    Xt = torch.rand(5, 2, dtype=D)
    total = 0.0
    for q in range(3):
        rows = (p == q).nonzero().flatten()
        offset = int(rows[0])
        keep = (p[pop.ordinal_indices] == q)
        comps = pop.comparisons[p[pop.comparisons[:, 0]] == q] - offset
        single = _single(X[rows, :2], pop.ordinal_indices[keep] - offset, pop.ordinal_labels[keep], comps,
                         ordinal.thresholds[q].detach(), ordinal.noise[q].detach(), preference.noise[q].detach(),
                         pop.covar_module.personal_kernel)
        torch.testing.assert_close(pop.utility[rows], single.utility, atol=1e-10, rtol=0)
        for a, b in zip(pop.participant_posterior(Xt, q), single.predict(Xt)):
            torch.testing.assert_close(a, b, atol=1e-10, rtol=0)
        total += LaplaceMarginalLogLikelihood(single).log_evidence().item()
    assert LaplaceMarginalLogLikelihood(pop).log_evidence().item() == pytest.approx(total, abs=1e-9)


def _dense_objective(pop, K_inv, f):
    ordinal, preference = pop.participant_ordinal, pop.participant_preference
    p = pop.participants
    c = pop.comparisons
    return (0.5 * f @ K_inv @ f - ordinal.log_likelihood(f[pop.ordinal_indices], pop.ordinal_labels,
                                                          p[pop.ordinal_indices]).sum()
            - preference.log_likelihood(f[c[:, 0]] - f[c[:, 1]], p[c[:, 0]]).sum())


def test_map_posterior_and_shared_landscape_equal_dense_linear_algebra(small_population):
    pop = small_population
    with torch.no_grad():
        K = pop.prior_covariance()
    K_inv = torch.linalg.inv(K)

    def fun(x):
        f = torch.tensor(x, dtype=D, requires_grad=True)
        val = _dense_objective(pop, K_inv, f)
        (g,) = torch.autograd.grad(val, f)
        return val.item(), g.numpy()

    res = minimize(fun, np.zeros(K.shape[0]), jac=True, method="L-BFGS-B", options={"gtol": 1e-11, "ftol": 1e-16,
                                                                                       "maxiter": 5000})
    f_hat = torch.tensor(res.x, dtype=D)
    torch.testing.assert_close(pop.utility, f_hat, atol=1e-5, rtol=0)
    f_hat = pop.utility  # the dense Hessian at the solver's MAP
    W = torch.autograd.functional.hessian(lambda t: _dense_objective(pop, torch.zeros_like(K), t), f_hat)
    post = torch.linalg.inv(K_inv + W)  # the Laplace covariance at the datapoints
    kern = pop.covar_module
    Xt = torch.rand(5, 2, dtype=D)
    with torch.no_grad():
        # the shared landscape: Cov(g(x*), f) = sqrt(s_p) k_s(x*, x), prior k_s(x*, x*)
        C = kern.shared_cross_covariance(Xt, pop.datapoints)
        A = C @ K_inv
        mean = A @ f_hat
        var = kern.shared_kernel(Xt, diag=True) - (A * C).sum(-1) + (A @ post * A).sum(-1)
        got = pop.shared_posterior(Xt)
        torch.testing.assert_close(got[0], mean, atol=1e-8, rtol=0)
        torch.testing.assert_close(got[1], var, atol=1e-8, rtol=0)
        full = pop.shared_posterior(Xt, full_covariance=True)[1]
        torch.testing.assert_close(full, kern.shared_kernel(Xt).to_dense() - A @ C.T + A @ post @ A.T, atol=1e-8,
                                   rtol=0)
        # a participant's deviation h_q and utility f_q the same way
        Ch = kern.personal_cross_covariance(Xt, 1, pop.datapoints)
        Ah = Ch @ K_inv
        got = pop.personal_posterior(Xt, 1)
        torch.testing.assert_close(got[0], Ah @ f_hat, atol=1e-8, rtol=0)
        torch.testing.assert_close(got[1], kern.personal_kernel(Xt, diag=True) - (Ah * Ch).sum(-1)
                                   + (Ah @ post * Ah).sum(-1), atol=1e-8, rtol=0)
        Z = torch.cat([Xt, torch.ones(5, 1, dtype=D)], -1)
        Cf = kern(Z, pop.datapoints).to_dense()
        Af = Cf @ K_inv
        got = pop.participant_posterior(Xt, 1)
        torch.testing.assert_close(got[1], kern(Z, diag=True) - (Af * Cf).sum(-1) + (Af @ post * Af).sum(-1),
                                   atol=1e-8, rtol=0)


def test_evidence_gradient_matches_finite_differences_for_every_hyperparameter(make_population):
    pop = make_population(num_participants=2, n=6)
    for p in pop.parameters():
        p.requires_grad_(True)
    # the population priors' own parameters enter only the log prior; the evidence needs the rest
    mll = LaplaceMarginalLogLikelihood(pop)
    mll.log_evidence().backward()
    checked = set()
    for name, p in pop.named_parameters():
        if "prior" in name:
            continue
        for i in range(p.numel()):
            h = 1e-5
            with torch.no_grad():
                p.view(-1)[i] += h
                up = mll.log_evidence().item()
                p.view(-1)[i] -= 2 * h
                down = mll.log_evidence().item()
                p.view(-1)[i] += h
            fd = (up - down) / (2 * h)
            auto = 0.0 if p.grad is None else p.grad.view(-1)[i].item()
            assert auto == pytest.approx(fd, rel=1e-4, abs=1e-6), (name, i, auto, fd)
            checked.add(name.rsplit(".", 1)[-1])
    assert {"raw_share", "raw_noise", "raw_threshold_gaps", "raw_first_threshold", "raw_lengthscale"} <= checked


def test_the_log_prior_has_each_prior_once_and_its_gradient_reaches_the_population(make_population):
    pop = make_population()
    names = [n for n, *_ in pop.named_priors()]
    assert len(names) == len(set(names))
    assert sum("noise_prior" == n.rsplit(".", 1)[-1] for n in names) == 2  # ordinal and preference, once each
    prior = pop.participant_ordinal.noise_prior
    LaplaceMarginalLogLikelihood(pop).log_prior().backward()
    assert prior.loc.grad is not None and prior.raw_scale.grad is not None


def test_conditioning_rebinds_the_likelihoods_and_equals_a_fresh_solve(make_population, make_population_data):
    population_model, population_data = make_population, make_population_data
    X, idx, labels, comps = population_data(n=8)
    full = population_model(n=8)
    keep = X[:, 0] > -1  # all datapoints
    last = torch.tensor([7, 15, 23])
    first = torch.ones(24, dtype=torch.bool)
    first[last] = False
    # the model without each participant's last datapoint, then conditioned on them
    old = first.nonzero().flatten()
    remap = torch.full((24,), -1)
    remap[old] = torch.arange(old.numel())
    remap[last] = torch.arange(old.numel(), 24)
    X2 = torch.cat([X[old], X[last]])
    lab_old = torch.isin(idx, old)
    comp_old = torch.isin(comps, old).all(-1)
    base = population_model(n=8)
    base._set_data(X[old], remap[idx[lab_old]], labels[lab_old], remap[comps[comp_old]])
    base._state = None
    new = base.condition_on_feedback(X[last], remap[idx[~lab_old]], labels[~lab_old], remap[comps[~comp_old]])
    fresh = population_model(n=8)
    fresh._set_data(X2, remap[idx], labels, remap[comps])
    fresh._state = None
    assert new.ordinal_likelihood.participants.numel() == 24
    torch.testing.assert_close(new.laplace_state().f, fresh.laplace_state().f, atol=1e-8, rtol=0)
    del full, keep


def test_float32_is_close_to_float64(make_population):
    a = make_population()
    b = make_population(dtype=torch.float32)
    torch.testing.assert_close(b.utility.double(), a.utility, atol=2e-3, rtol=0)
    Xt = torch.rand(4, 2)
    torch.testing.assert_close(b.shared_posterior(Xt)[0].double(), a.shared_posterior(Xt.double())[0], atol=2e-3,
                               rtol=0)


def test_errors_name_the_mismatch(make_population_data):
    population_data = make_population_data
    X, idx, labels, comps = population_data(num_participants=2)
    kernel = PopulationKernel(default_covar_module(2), num_participants=2)
    ordinal = ParticipantOrdinalLikelihood(2, THRESHOLDS, 0.1)
    preference = ParticipantPreferenceLikelihood(2, 0.02)
    with pytest.raises(ValueError, match="different participants"):
        PopulationGP(X, idx, labels, torch.tensor([[0, 9]]), ordinal_likelihood=ordinal,
                     preference_likelihood=preference, covar_module=kernel)
    with pytest.raises(ValueError, match="3 participants but the kernel has 2"):
        PopulationGP(X, idx, labels, comps, ordinal_likelihood=ParticipantOrdinalLikelihood(3, THRESHOLDS, 0.1),
                     preference_likelihood=preference, covar_module=kernel)
    with pytest.raises(TypeError, match="PopulationKernel"):
        PopulationGP(X, idx, labels, comps, ordinal_likelihood=ordinal, preference_likelihood=preference,
                     covar_module=default_covar_module(3))
    pop = PopulationGP(X, idx, labels, comps, ordinal_likelihood=ordinal, preference_likelihood=preference,
                       covar_module=kernel)
    with pytest.raises(ValueError, match="N x 2"):
        pop.shared_posterior(torch.rand(3, 3, dtype=D))
