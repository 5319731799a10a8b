import math

import pytest
import torch
from botorch.fit import fit_gpytorch_mll
from botorch.optim.utils import sample_all_priors
from gpytorch.priors import LogNormalPrior

from roial_torch.likelihoods import OrdinalLikelihood, PreferenceLikelihood
from roial_torch.mlls import HyperparameterWarning, LaplaceMarginalLogLikelihood, fit_hyperparameters
from roial_torch.models import OrdinalPreferenceGP
from roial_torch.simulation import GPPriorLandscape, SimulatedUser

D = torch.float64


def _model(case, link, n=10, seed=0):
    g = torch.Generator().manual_seed(seed)
    X = torch.rand(n, 2, generator=g, dtype=D)
    idx = labels = comps = None
    if case in ("ordinal", "mixed"):
        idx = torch.randint(0, n, (n + 4,), generator=g)
        labels = torch.randint(0, 4, (n + 4,), generator=g)
    if case in ("preference", "mixed"):
        comps = torch.stack([torch.randperm(n, generator=g)[:2] for _ in range(n + 4)])
    ordinal = OrdinalLikelihood(torch.tensor([-0.5, 0.0, 0.5], dtype=D), torch.tensor(0.2, dtype=D), link=link)
    pref = PreferenceLikelihood(torch.tensor(0.1, dtype=D), link=link)
    model = OrdinalPreferenceGP(
        X, idx, labels, comps, ordinal_likelihood=ordinal, preference_likelihood=pref, utility_noise=1e-2,
        newton_tolerance=1e-12,
    )
    model.covar_module.base_kernel.lengthscale = torch.tensor([[0.3, 0.5]], dtype=D)
    return model


def _evidence(mll):
    with torch.no_grad():
        return mll.log_evidence().item()


@pytest.mark.parametrize("link", ["logit", "probit", "cauchy"])
@pytest.mark.parametrize("case", ["ordinal", "preference", "mixed"])
def test_gradient_matches_central_finite_differences_for_every_hyperparameter(case, link, make_link):
    # "cauchy": a custom Link whose derivatives come from autograd, also inside the evidence
    model = _model(case, make_link(link))
    for p in model.parameters():
        p.requires_grad_(True)  # free everything, b_1 and outputscale included
    mll = LaplaceMarginalLogLikelihood(model)
    mll.log_evidence().backward()
    checked = 0
    for name, p in model.named_parameters():
        for i in range(p.numel()):
            h = 1e-5
            with torch.no_grad():
                p.view(-1)[i] += h
            up = _evidence(mll)
            with torch.no_grad():
                p.view(-1)[i] -= 2 * h
            down = _evidence(mll)
            with torch.no_grad():
                p.view(-1)[i] += h
            fd = (up - down) / (2 * h)
            auto = 0.0 if p.grad is None else p.grad.view(-1)[i].item()  # None: unused
            assert auto == pytest.approx(fd, rel=1e-4, abs=1e-6), (name, i, auto, fd)
            checked += 1
    assert checked == 9  # nugget, b_1, 2 gaps, c_o, c_p, outputscale, 2 lengthscales


def test_value_is_the_laplace_formula_and_priors_are_added():
    model = _model("mixed", "logit")
    mll = LaplaceMarginalLogLikelihood(model)
    s = model.laplace_state()
    with torch.no_grad():
        lik = model.ordinal_likelihood.log_likelihood(s.f[model.ordinal_indices], model.ordinal_labels).sum()
        c = model.comparisons
        lik = lik + model.preference_likelihood.log_likelihood(s.f[c[:, 0]] - s.f[c[:, 1]]).sum()
        K = model.prior_covariance()
        # dense form: log p(D|f) - 0.5 f^T K^-1 f - 0.5 log det(I + K W)
        want = lik - 0.5 * s.f @ torch.linalg.solve(K, s.f) - 0.5 * torch.logdet(torch.eye(10, dtype=D) + K @ s.W)
        assert mll.log_evidence().item() == pytest.approx(want.item(), rel=1e-10)
        log_prior = sum(p.log_prob(cl(m)).sum() for _, m, p, cl, _ in model.named_priors())
        assert mll().item() == pytest.approx(want.item() + log_prior.item(), rel=1e-10)
    # the call signature GPyTorch's fitting code uses is accepted (arguments are ignored)
    out = model(*model.train_inputs)
    assert mll(out, model.train_targets).item() == pytest.approx(mll().item())


def test_defaults_fix_b1_outputscale_and_nugget_and_priors_respect_it():
    model = _model("mixed", "logit")
    learnable = {n for n, p in model.named_parameters() if p.requires_grad}
    assert learnable == {
        "ordinal_likelihood.raw_threshold_gaps",
        "ordinal_likelihood.raw_noise",
        "preference_likelihood.raw_noise",
        "covar_module.base_kernel.raw_lengthscale",
    }
    b1 = model.ordinal_likelihood.thresholds[0].item()
    sample_all_priors(model)  # what fit_gpytorch_mll does on a retry
    assert model.ordinal_likelihood.thresholds[0].item() == b1
    assert model.covar_module.outputscale.item() == pytest.approx(1.0)
    assert model.utility_noise.item() == pytest.approx(1e-2)


def test_fit_gpytorch_mll_and_a_torch_optim_loop_both_raise_the_objective():
    model = _model("mixed", "logit", n=20)
    mll = LaplaceMarginalLogLikelihood(model)
    before = mll().item()
    fit_gpytorch_mll(mll)
    after = mll().item()
    assert after > before
    assert model.laplace_state().result.converged
    model2 = _model("mixed", "probit", n=20)
    mll2 = LaplaceMarginalLogLikelihood(model2)
    opt = torch.optim.Adam([p for p in model2.parameters() if p.requires_grad], lr=0.05)
    start = mll2().item()
    for _ in range(25):
        opt.zero_grad()
        loss = -mll2()
        loss.backward()
        opt.step()
    assert mll2().item() > start
    assert (model2.ordinal_likelihood.thresholds.diff() > 0).all()


def _simulated_study(seed):
    """A 2-D utility from the GP prior; 200 datapoints, 400 labels, ~400 preferences."""
    land = GPPriorLandscape(2, lengthscale=0.2, seed=seed)
    g = torch.Generator().manual_seed(seed)
    n = 200
    X = torch.rand(n, 2, generator=g, dtype=D)
    user = SimulatedUser(
        land, num_categories=4, ordinal_noise=0.1, preference_noise=0.15, seed=seed,
        reference_points=torch.rand(4000, 2, generator=g, dtype=D),
    )
    idx = torch.cat([torch.arange(n)] * 2)
    labels = torch.tensor([int(user.label(X[i])) for i in idx])
    pairs = torch.randint(0, n, (2 * n, 2), generator=g)
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    first_wins = torch.tensor([bool(user.prefer(X[a], X[b])) for a, b in pairs])
    comps = torch.where(first_wins.unsqueeze(-1), pairs, pairs.flip(-1))
    X_test = torch.rand(1000, 2, generator=g, dtype=D)
    return X, idx, labels, comps, user, X_test


def _label_error(model, user, X_test):
    mean, var = model.predict(X_test)
    from gpytorch.distributions import MultivariateNormal

    probs = model.ordinal_likelihood.marginal(MultivariateNormal(mean, torch.diag_embed(var))).probs
    predicted = probs.argmax(-1)
    return (predicted - user.true_label(X_test)).abs().double().mean().item()


def test_recovers_hyperparameters_from_a_start_wrong_by_a_factor_of_two():
    X, idx, labels, comps, user, X_test = _simulated_study(seed=4)
    true_b = user.thresholds.to(D)
    factor = 2.0
    b0 = true_b.clone()
    b0[1:] = true_b[0] + factor * (true_b[1:] - true_b[0])  # b_1 is the known anchor
    gaps0 = b0.diff()
    # priors centred on the (wrong) starting values, one log-unit wide: the user's belief
    ordinal = OrdinalLikelihood(
        b0, torch.tensor(0.1 * factor, dtype=D),
        noise_prior=LogNormalPrior(torch.tensor([math.log(0.1 * factor)], dtype=D), torch.ones(1, dtype=D)),
        threshold_gaps_prior=LogNormalPrior(gaps0.log(), torch.ones_like(gaps0)),
    )
    pref = PreferenceLikelihood(
        torch.tensor(0.15 * factor, dtype=D),
        noise_prior=LogNormalPrior(torch.tensor([math.log(0.15 * factor)], dtype=D), torch.ones(1, dtype=D)),
    )
    model = OrdinalPreferenceGP(X, idx, labels, comps, ordinal_likelihood=ordinal, preference_likelihood=pref)
    model.covar_module.base_kernel.lengthscale = torch.full((1, 2), 0.2 * factor, dtype=D)
    error_before = _label_error(model, user, X_test)
    values = fit_hyperparameters(model)
    error_after = _label_error(model, user, X_test)
    assert values["log_evidence_after"] > values["log_evidence_before"] + 50
    assert error_after < error_before
    # Tolerances: with 400 labels and ~400 preferences the evidence is flat along the
    # scale direction (gaps, noises and |f - b_1| together); fits of this data started at
    # 0.5x, 1x and 2x the truth ended within 1 nat of each other with thresholds 0.1-0.2
    # apart. So: noises within 25 %, lengthscales within 15 %, thresholds within 0.3.
    assert values["ordinal_noise"] == pytest.approx(0.1, rel=0.25)
    assert values["preference_noise"] == pytest.approx(0.15, rel=0.25)
    assert values["lengthscales"] == pytest.approx([0.2, 0.2], rel=0.15)
    torch.testing.assert_close(torch.tensor(values["thresholds"], dtype=D), true_b, atol=0.3, rtol=0)
    assert values["thresholds"][0] == true_b[0].item()


@pytest.mark.parametrize("noise", [1e-3, 1e2])
def test_extreme_starting_noise_fits_or_fails_clearly(noise):
    X, idx, labels, comps, user, _ = _simulated_study(seed=5)
    ordinal = OrdinalLikelihood(user.thresholds.to(D), torch.tensor(noise, dtype=D))
    pref = PreferenceLikelihood(torch.tensor(noise, dtype=D))
    keep = (comps < 60).all(-1)
    model = OrdinalPreferenceGP(
        X[:60], idx[:60], labels[:60], comps[keep], ordinal_likelihood=ordinal, preference_likelihood=pref
    )
    try:
        values = fit_hyperparameters(model)
    except Exception as err:  # a clear, named failure is acceptable
        assert "fit" in str(err).lower()
        return
    assert all(math.isfinite(v) for v in [values["ordinal_noise"], values["preference_noise"], *values["thresholds"]])
    assert all(b > a for a, b in zip(values["thresholds"], values["thresholds"][1:]))
    assert model.laplace_state().result.converged
    assert values["objective_after"] >= values["objective_before"]


def test_the_optimisers_unconverged_trial_points_are_counted_not_warned_and_the_fit_is_checked():
    """From c_o = c_p = 100 L-BFGS-B's first trial point has a noise so small that the labels are
    separated and no finite MAP exists there (the solver's warning): the fit ends elsewhere with a
    converged MAP, and the probe is counted in its values, not shown as a warning about the model."""
    import warnings

    from roial_torch.models import LaplaceConvergenceWarning

    X, idx, labels, comps, user, _ = _simulated_study(seed=5)
    ordinal = OrdinalLikelihood(user.thresholds.to(D), torch.tensor(100.0, dtype=D))
    pref = PreferenceLikelihood(torch.tensor(100.0, dtype=D))
    keep = (comps < 60).all(-1)
    model = OrdinalPreferenceGP(
        X[:60], idx[:60], labels[:60], comps[keep], ordinal_likelihood=ordinal, preference_likelihood=pref
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error", LaplaceConvergenceWarning)
        warnings.simplefilter("ignore", HyperparameterWarning)
        values = fit_hyperparameters(model)
    assert values["laplace_probe_failures"] >= 1
    assert model.laplace_state().result.converged  # the fitted model's own MAP, checked independently
    assert values["objective_after"] > values["objective_before"]


def _small_model(seed=0):
    g = torch.Generator().manual_seed(seed)
    X = torch.rand(8, 2, generator=g, dtype=torch.float64)
    return OrdinalPreferenceGP(
        X, torch.arange(8), torch.tensor([0, 1, 2, 3, 4, 2, 1, 3]), torch.tensor([[0, 1], [2, 3]])
    )


def test_hyperparameter_names_map_to_the_models_raw_parameters():
    from roial_torch.mlls import hyperparameter_parameters
    from roial_torch.vocabulary import HYPERPARAMETERS

    model = _small_model()
    params = hyperparameter_parameters(model)
    assert tuple(params) == tuple(n for n in HYPERPARAMETERS if n != "population_share")  # a population's only
    assert params["lengthscales"] is model.covar_module.base_kernel.raw_lengthscale
    assert params["ordinal_noise"] is model.ordinal_likelihood.raw_noise
    assert params["utility_noise"] is model.raw_utility_noise
    # the fitted values use the same names where they report a hyperparameter as it is
    values = fit_hyperparameters(model, learn="ordinal_noise", optimizer_kwargs={"options": {"maxiter": 5}})
    assert {"ordinal_noise", "preference_noise", "lengthscales", "outputscale", "utility_noise"} <= set(values)


def test_learn_fits_only_the_named_hyperparameters_and_restores_the_flags():
    model = _small_model()
    flags = {n: p.requires_grad for n, p in model.named_parameters()}
    gaps = model.ordinal_likelihood.threshold_gaps.detach().clone()
    lengthscale = model.covar_module.base_kernel.lengthscale.detach().clone()
    values = fit_hyperparameters(model, learn=("ordinal_noise",))
    assert values["ordinal_noise"] != pytest.approx(0.1)
    torch.testing.assert_close(model.ordinal_likelihood.threshold_gaps.detach(), gaps)
    torch.testing.assert_close(model.covar_module.base_kernel.lengthscale.detach(), lengthscale)
    assert {n: p.requires_grad for n, p in model.named_parameters()} == flags
    with pytest.raises(ValueError, match=r"unknown hyperparameter\(s\) \['lengthscale'\]"):
        fit_hyperparameters(model, learn=("lengthscale",))


def test_a_fitting_failure_is_a_model_fitting_error_and_a_bug_is_not(monkeypatch):
    """What the loop's scheduled refit may swallow is ModelFittingError and only that."""
    from botorch.exceptions.errors import ModelFittingError

    import roial_torch.mlls.fitting as fitting

    model = _small_model()
    start = {k: v.clone() for k, v in model.state_dict().items()}

    def singular(mll, **kwargs):
        mll.model.ordinal_likelihood.noise = torch.tensor(0.5, dtype=torch.float64)  # a change to undo
        raise torch.linalg.LinAlgError("cholesky: the leading minor of order 3 is not positive-definite")

    monkeypatch.setattr(fitting, "fit_gpytorch_mll", singular)
    with pytest.raises(ModelFittingError, match="LinAlgError.*keeps its starting values"):
        fit_hyperparameters(model)
    for k, v in model.state_dict().items():
        torch.testing.assert_close(v, start[k])

    def bug(mll, **kwargs):
        raise TypeError("unsupported operand type(s)")

    monkeypatch.setattr(fitting, "fit_gpytorch_mll", bug)
    with pytest.raises(TypeError, match="unsupported operand"):
        fit_hyperparameters(model)


def _dense_laplace_evidence(model):
    r"""The Laplace evidence by plain dense torch: the MAP by Newton's method on
    :math:`\log p(\mathcal D \mid f) - \tfrac12 f^\top K^{-1} f` (``W`` by autograd), then
    :math:`\log p(\mathcal D \mid \hat f) - \tfrac12 \hat f^\top K^{-1} \hat f - \tfrac12 \log\det(I + W K)`."""
    from roial_torch.models.laplace import log_likelihood

    data, ordinal, preference = model.feedback, model.ordinal_likelihood, model.preference_likelihood
    with torch.no_grad():
        K = model.prior_covariance()
    n = K.shape[-1]
    Kinv = torch.linalg.inv(K)

    def loglik(f):
        return log_likelihood(f, data, ordinal, preference)

    def objective(f):
        return loglik(f) - 0.5 * f @ Kinv @ f

    f = torch.zeros(n, dtype=K.dtype)
    for _ in range(200):
        g = torch.autograd.functional.jacobian(loglik, f)
        W = -torch.autograd.functional.hessian(loglik, f)
        step = torch.linalg.solve(Kinv + W, g - Kinv @ f)
        t = 1.0  # halve the Newton step until the objective does not decrease
        while t > 1e-6 and objective(f + t * step) < objective(f):
            t /= 2
        f = f + t * step
        if (t * step).abs().max() < 1e-13:
            break
    W = -torch.autograd.functional.hessian(loglik, f)
    with torch.no_grad():
        return (loglik(f) - 0.5 * f @ Kinv @ f - 0.5 * torch.logdet(torch.eye(n, dtype=K.dtype) + W @ K)).item()


@pytest.mark.parametrize("case", ["ordinal", "preference", "mixed"])
def test_the_value_only_evidence_is_the_evidence_and_the_dense_laplace_one(case):
    model = _model(case, "probit")
    mll = LaplaceMarginalLogLikelihood(model)
    value = mll.log_evidence_value()
    assert not value.requires_grad and value.shape == ()
    assert value.item() == pytest.approx(_evidence(mll), abs=1e-10, rel=0)
    assert value.item() == pytest.approx(_dense_laplace_evidence(model), abs=1e-8, rel=0)


def test_the_value_only_evidence_of_a_batched_model_is_each_members():
    from roial_torch.models import load_hyperparameter_samples

    model = _model("mixed", "logit")
    samples = {"ordinal_noise": torch.tensor([[0.1], [0.3], [0.6]], dtype=D),
               "lengthscales": torch.tensor([[0.2, 0.4], [0.5, 0.5], [1.0, 0.3]], dtype=D)}
    fb = load_hyperparameter_samples(model, samples)
    mll = LaplaceMarginalLogLikelihood(fb)
    value = mll.log_evidence_value()
    assert value.shape == (3,) and not value.requires_grad
    with torch.no_grad():
        torch.testing.assert_close(value, mll.log_evidence(), atol=1e-10, rtol=0)
    from roial_torch.hyperparameters import set_positive_values

    for k in range(3):
        single = model._copy()
        set_positive_values(single, {name: v[k] for name, v in samples.items()})
        assert value[k].item() == pytest.approx(_dense_laplace_evidence(single), abs=1e-8, rel=0)


def test_the_samplers_density_is_the_mlls_evidence():
    from roial_torch.mlls.hyperparameter_posterior import LogHyperparameterPosterior

    post = LogHyperparameterPosterior(_model("mixed", "probit"))
    theta = post.current() + 0.1
    value = post.log_prob(theta)
    value_too, _ = post.log_prob_and_gradient(theta)
    assert value == pytest.approx(value_too, abs=1e-9, rel=0)
    log_prior = sum(p.log_prob(c(m)).sum() for m, p, c in post._priors).item()
    assert value == pytest.approx(post.mll.log_evidence_value().item() + log_prior + theta.sum().item(), abs=1e-12)
