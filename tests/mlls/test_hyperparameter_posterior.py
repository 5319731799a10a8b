import math

import pytest
import torch

from roial_torch.mlls.hyperparameter_posterior import (
    DEFAULT_NAMES,
    LogHyperparameterPosterior,
    pareto_smoothed_weights,
    sample_hyperparameters,
)
from roial_torch.models import OrdinalPreferenceGP, load_hyperparameter_samples

D = torch.float64


def _model(n=12, seed=0):
    g = torch.Generator().manual_seed(seed)
    X = torch.rand(n, 2, generator=g, dtype=D)
    f = torch.sin(4 * X[:, 0]) + X[:, 1]
    labels = torch.bucketize(f, torch.tensor([-0.5, -0.1, 0.3, 0.7], dtype=D))
    comps = torch.stack([torch.arange(1, n), torch.arange(n - 1)], -1)
    comps = torch.where((f[1:] > f[:-1]).unsqueeze(-1), comps, comps.flip(-1))
    return OrdinalPreferenceGP(X, torch.arange(n), labels, comps)


def test_the_gradient_is_the_derivative_of_the_log_density():
    model = _model()
    model.newton_tolerance = 1e-12  # finite differences of the value need a tightly solved MAP
    post = LogHyperparameterPosterior(model)
    theta = post.current() + torch.linspace(-0.2, 0.2, post.dim, dtype=D)
    value, grad = post.log_prob_and_gradient(theta)
    # the value from the solved state equals the evidence's one-Newton-step value to the solver's tolerance
    assert value == pytest.approx(post.log_prob(theta), abs=1e-7)
    h = 1e-4
    for i in range(post.dim):
        e = torch.zeros_like(theta)
        e[i] = h
        fd = (post.log_prob(theta + e) - post.log_prob(theta - e)) / (2 * h)
        assert grad[i].item() == pytest.approx(fd, rel=1e-4, abs=1e-5)


def test_the_density_is_the_evidence_plus_the_log_priors_plus_the_jacobian():
    model = _model()
    post = LogHyperparameterPosterior(model)
    theta = post.current()
    from roial_torch.mlls import LaplaceMarginalLogLikelihood

    with torch.no_grad():
        evidence = LaplaceMarginalLogLikelihood(model).log_evidence().item()
    c_o, gaps = model.ordinal_likelihood.noise, model.ordinal_likelihood.threshold_gaps
    c_p = model.preference_likelihood.noise
    ls = model.covar_module.base_kernel.lengthscale.reshape(-1)
    lognormal = torch.distributions.LogNormal
    expected = (
        evidence
        + lognormal(math.log(0.1), 0.5).log_prob(c_o).sum()
        + lognormal(torch.tensor([0.4, 0.4, 0.4], dtype=D).log(), 0.5).log_prob(gaps).sum()
        + lognormal(math.log(0.02), 0.5).log_prob(c_p).sum()
        # the lengthscale prior: 1 / l^2 ~ HalfCauchy(1 / 0.2^2), as a density on l (written out)
        + torch.log(4 * 0.2**2 / math.pi * ls / (ls**4 + 0.2**4)).sum()
        + theta.sum()
    )
    assert post.log_prob(theta) == pytest.approx(expected.item(), abs=1e-8)
    assert post.dim == 1 + 3 + 1 + 2


def test_laplace_samples_are_deterministic_leave_the_model_alone_and_centre_on_a_stationary_mode():
    model = _model()
    before = {k: v.clone() for k, v in model.state_dict().items()}
    a = sample_hyperparameters(model, 16, generator=3)
    b = sample_hyperparameters(model, 16, generator=3)
    assert all(torch.equal(a.values[n], b.values[n]) for n in DEFAULT_NAMES)
    assert all(torch.equal(v, model.state_dict()[k]) for k, v in before.items())
    assert a.names == DEFAULT_NAMES and a.num_samples == 16
    assert [a.values[n].shape[-1] for n in DEFAULT_NAMES] == [1, 3, 1, 2]
    assert all((v > 0).all() for v in a.values.values())
    _, grad = LogHyperparameterPosterior(model).log_prob_and_gradient(a.mode)
    assert grad.abs().max().item() < 1e-3
    # the samples' spread is the Laplace covariance's
    many = sample_hyperparameters(model, 4000, generator=4, start=a.mode)
    theta = torch.cat([v.log() for v in many.values.values()], -1)
    torch.testing.assert_close(theta.T.cov(), a.covariance, rtol=0.15, atol=0.05 * a.covariance.diag().max().item())


def test_the_mode_search_steps_at_most_one_unit_first_and_finds_the_unscaled_searchs_mode():
    """The search divides the objective by its gradient's size at the start: its first trial is
    within one unit of the start in log space (unscaled, L-BFGS-B's first step is the gradient:
    tens of units), and it ends where scipy's search of the unscaled density ends."""
    import numpy as np
    from scipy.optimize import minimize

    model = _model(n=30, seed=2)
    post = LogHyperparameterPosterior(model)
    start = post.current()
    trials = []
    evaluate = post.log_prob_and_gradient

    def recorded(theta):
        trials.append(theta.clone())
        return evaluate(theta)

    post.log_prob_and_gradient = recorded
    mode = post.mode()
    assert (trials[1] - start).abs().max().item() <= 1.0 + 1e-12
    _, g0 = evaluate(start)
    assert g0.abs().max().item() > 5  # the unscaled first step would have been long

    def negated(x):
        value, grad = evaluate(torch.as_tensor(x, dtype=D))
        return -value, -grad.numpy()

    x0 = start.numpy()
    reference = minimize(negated, x0, jac=True, method="L-BFGS-B", bounds=[(a - 12, a + 12) for a in x0],
                         options={"gtol": 1e-9, "ftol": 1e-15, "maxiter": 1000})
    np.testing.assert_allclose(mode.numpy(), reference.x, atol=1e-4)
    assert evaluate(mode)[0] >= -reference.fun - 1e-8


def test_the_shared_mode_search_and_hessian_on_a_gaussian_density_in_closed_form():
    """``log_density_mode`` and ``negated_hessian`` (used by the sampler and the population's noise
    posterior) on log N(mu, A^-1): the mode is mu, the negated Hessian A, the first trial within one
    unit of the start even where the gradient there is near 100, and a failed evaluation
    (a linear-algebra error) is a density of 0, not a crash."""
    from roial_torch.mlls.hyperparameter_posterior import log_density_mode, negated_hessian

    A = torch.tensor([[40.0, 6.0, 0.0], [6.0, 9.0, -2.0], [0.0, -2.0, 3.0]], dtype=D)
    mu = torch.tensor([2.5, -1.0, 4.0], dtype=D)
    trials = []

    def value_and_gradient(theta):
        trials.append(theta.clone())
        if theta[2] > 9.0:
            raise torch.linalg.LinAlgError("a solve failed here")
        r = theta - mu
        return (-0.5 * r @ A @ r).item(), -(A @ r)

    start = torch.zeros(3, dtype=D)
    assert value_and_gradient(start)[1].abs().max().item() > 50
    trials.clear()
    mode = log_density_mode(value_and_gradient, start)
    torch.testing.assert_close(mode, mu, rtol=0, atol=1e-5)
    assert (trials[1] - start).abs().max().item() <= 1.0 + 1e-12
    torch.testing.assert_close(negated_hessian(value_and_gradient, mu), A, rtol=0, atol=1e-6)
    torch.testing.assert_close(negated_hessian(value_and_gradient, mu, central=True), A, rtol=0, atol=1e-6)
    far = log_density_mode(value_and_gradient, torch.tensor([0.0, 0.0, 8.5], dtype=D))
    torch.testing.assert_close(far, mu, rtol=0, atol=1e-5)


def test_importance_and_metropolis_samples_come_with_their_diagnostics():
    model = _model(n=8)
    imp = sample_hyperparameters(model, 8, method="importance", num_proposals=24, generator=0)
    assert set(imp.diagnostics) == {"pareto_k", "ess", "evaluations", "log_marginal"}
    assert 1 <= imp.diagnostics["ess"] <= 24
    mh = sample_hyperparameters(model, 5, method="metropolis", num_steps=30, warmup_steps=5, generator=0,
                                start=imp.mode)
    assert mh.num_samples == 5 and 0 < mh.diagnostics["acceptance"] <= 1
    fb = load_hyperparameter_samples(model, imp)
    assert fb.num_mcmc_samples == 8
    assert fb.posterior(torch.rand(3, 1, 2, dtype=D)).mean.shape == (3, 8, 1, 1)


def test_pareto_smoothing_flags_a_proposal_narrower_than_the_target():
    g = torch.Generator().manual_seed(0)
    normal = torch.distributions.Normal(0.0, 1.0)
    for scale, reliable in ((1.5, True), (0.4, False)):
        x = scale * torch.randn(4000, generator=g, dtype=D)
        log_w = normal.log_prob(x) - torch.distributions.Normal(0.0, scale).log_prob(x)
        w, k_hat, ess = pareto_smoothed_weights(log_w)
        assert w.sum().item() == pytest.approx(1.0)
        assert (k_hat < 0.7) == reliable
        if reliable:
            assert (w * x * x).sum().item() == pytest.approx(1.0, abs=0.1)
            assert ess > 1000


def test_bad_arguments_are_named():
    model = _model(n=6)
    with pytest.raises(ValueError, match="method must be one of"):
        sample_hyperparameters(model, 4, method="nuts")
    with pytest.raises(ValueError, match="num_samples"):
        sample_hyperparameters(model, 0)
    with pytest.raises(ValueError, match="fixed by the gauge"):
        sample_hyperparameters(model, 4, names=["first_threshold"])
    with pytest.raises(ValueError, match="unknown hyperparameter"):
        sample_hyperparameters(model, 4, names=["noise"])


def test_the_laplace_log_marginal_is_the_integral_of_the_density():
    # one hyperparameter: the integral of exp(log p(theta | D)) over theta by quadrature
    model = _model(n=30)
    samples = sample_hyperparameters(model, 4, names=["ordinal_noise"], generator=0)
    post = LogHyperparameterPosterior(model, ["ordinal_noise"])
    centre, sd = samples.mode.item(), samples.covariance.sqrt().item()
    theta = torch.linspace(centre - 8 * sd, centre + 8 * sd, 801, dtype=D)
    log_p = torch.tensor([post.log_prob(t.reshape(1)) for t in theta], dtype=D)
    by_quadrature = (torch.logsumexp(log_p, 0) + math.log(theta[1] - theta[0])).item()
    # Laplace's method is exact for a Gaussian; this one-dimensional posterior is close to one
    assert samples.diagnostics["log_marginal"] == pytest.approx(by_quadrature, abs=0.05)


def _from_lengthscale(lengthscale, n=40, seed=3):
    """A model (lengthscale 0.2, the default) of labels and preferences of a GP draw of ``lengthscale``."""
    from roial_torch.simulation import GPPriorLandscape

    g = torch.Generator().manual_seed(seed)
    X = torch.rand(n, 2, generator=g, dtype=D)
    f = GPPriorLandscape(2, lengthscale=lengthscale, seed=seed)(X).to(D)
    noisy = f + 0.1 * torch.randn(n, generator=g, dtype=D)
    labels = torch.bucketize(noisy, torch.tensor([-0.5, -0.1, 0.3, 0.7], dtype=D))
    comps = torch.stack([torch.arange(1, n), torch.arange(n - 1)], -1)
    comps = torch.where((noisy[1:] > noisy[:-1]).unsqueeze(-1), comps, comps.flip(-1))
    return OrdinalPreferenceGP(X, torch.arange(n), labels, comps)


def test_the_model_average_keeps_a_right_guess_and_drops_a_wrong_one():
    from roial_torch.mlls.hyperparameter_posterior import sample_model_average

    right = sample_model_average(_from_lengthscale(0.2), 8, generator=0)
    wrong = sample_model_average(_from_lengthscale(0.05), 8, generator=0)
    assert right.diagnostics["fixed_probability"] > 0.5 > wrong.diagnostics["fixed_probability"]
    for samples in (right, wrong):
        p, k1 = samples.diagnostics["fixed_probability"], int(samples.diagnostics["fixed_samples"])
        assert k1 == round(8 * p)
        # P(M_1 | D) is the logistic of the prior log odds plus the log marginals' difference
        logit = samples.diagnostics["log_marginal_fixed"] - samples.diagnostics["log_marginal_learned"]
        assert p == pytest.approx(1 / (1 + math.exp(-logit)), rel=1e-9, abs=1e-300)
        ls = samples.values["lengthscales"]
        assert torch.all(ls[:k1] == 0.2)  # M_1's members keep the model's lengthscales
        assert torch.all(ls[k1:] != 0.2)  # M_2's are sampled
        assert set(samples.values) == set(DEFAULT_NAMES)
    assert int(wrong.diagnostics["fixed_samples"]) < 8
    # the same seed, the same samples; and the mixture of them is a model
    again = sample_model_average(_from_lengthscale(0.2), 8, generator=0)
    assert all(torch.equal(again.values[k], right.values[k]) for k in right.values)
    load_hyperparameter_samples(_from_lengthscale(0.2), right)


def test_the_model_average_starts_its_learned_search_where_it_is_told():
    from roial_torch.mlls.hyperparameter_posterior import sample_model_average

    model = _from_lengthscale(0.05)
    cold = sample_model_average(model, 8, generator=0)
    # started at its own mode, M_2's search ends there at once: the same mode, fewer evaluations
    warm = sample_model_average(model, 8, generator=0, start=cold.mode)
    assert torch.allclose(warm.mode, cold.mode, atol=1e-4)
    assert warm.diagnostics["evaluations"] < cold.diagnostics["evaluations"]
    assert warm.diagnostics["log_marginal_learned"] == pytest.approx(cold.diagnostics["log_marginal_learned"], abs=1e-5)
    # a start far from the mode ends at the same mode too (the density is unimodal here)
    far = sample_model_average(model, 8, generator=0, start=cold.mode + 1.0)
    assert torch.allclose(far.mode, cold.mode, atol=1e-3)


def test_the_model_average_names_bad_arguments():
    from roial_torch.mlls.hyperparameter_posterior import sample_model_average

    model = _model()
    with pytest.raises(ValueError, match="fixed_or_learned must name some of"):
        sample_model_average(model, 4, fixed_or_learned=["lengthscales"], names=["ordinal_noise"])
    with pytest.raises(ValueError, match="prior_probability must be a number in"):
        sample_model_average(model, 4, prior_probability=1.0)
    with pytest.raises(ValueError, match="unknown hyperparameter"):
        sample_model_average(model, 4, fixed_or_learned=["lengthscale"])
