"""The batched fully Bayesian model: each member against the single model built alone, the mixture
against Monte Carlo, BoTorch's conventions, and the errors that name what to do."""

import warnings

import pytest
import torch
from botorch.acquisition import UpperConfidenceBound, qSimpleRegret, qUpperConfidenceBound
from botorch.optim import optimize_acqf_discrete
from botorch.posteriors.fully_bayesian import MCMC_DIM, GaussianMixturePosterior
from botorch.sampling import SobolQMCNormalSampler
from botorch.utils.transforms import is_ensemble, is_fully_bayesian

from roial_torch.mlls import LaplaceMarginalLogLikelihood, fit_hyperparameters
from roial_torch.mlls.hyperparameter_posterior import sample_hyperparameters
from roial_torch.models import LaplaceConvergenceWarning, OrdinalPreferenceGP
from roial_torch.models.fully_bayesian import (
    FullyBayesianOrdinalPreferenceGP,
    load_hyperparameter_samples,
    members,
    mixture_moments,
    set_hyperparameters,
)

D = torch.float64


def _model(seed=0, n=10, dtype=D):
    g = torch.Generator().manual_seed(seed)
    X = torch.rand(n, 2, generator=g, dtype=torch.float64).to(dtype)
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
#: the same without the lengthscales: the members share the kernel (and the prior's factor)
NOISES = {name: v for name, v in SAMPLES.items() if name != "lengthscales"}
CASES = pytest.mark.parametrize("samples", [SAMPLES, NOISES], ids=["own-lengthscales", "shared-kernel"])


def _singles(model, samples):
    """Each member built alone: a copy of the single model with the member's values."""
    K = next(iter(samples.values())).shape[0]
    out = []
    for k in range(K):
        single = model._copy()
        set_hyperparameters(single, {name: v[k] for name, v in samples.items()})
        out.append(single.eval())
    return out


@CASES
def test_the_modules_have_the_members_batch_shape_and_the_posterior_botorchs(samples):
    model = _model()
    fb = load_hyperparameter_samples(model, samples)
    assert isinstance(fb, OrdinalPreferenceGP) and is_fully_bayesian(fb) and is_ensemble(fb)
    assert fb.batch_shape == torch.Size([3]) and fb.num_outputs == 1 and fb.num_mcmc_samples == 3
    assert fb.ordinal_likelihood.noise.shape == (3, 1) and fb.thresholds.shape == (3, 4)
    assert fb.preference_likelihood.noise.shape == (3, 1) and fb.utility_noise.shape == (3, 1)
    sampled = "lengthscales" in samples
    assert fb.shares_kernel is not sampled
    assert fb.covar_module.base_kernel.lengthscale.shape == ((3, 1, 2) if sampled else (1, 2))
    state = fb.laplace_state()
    assert state.v.shape == (3, 10) and state.C.shape == (3, 10, 10)
    assert state.L.shape == ((3, 10, 10) if sampled else (10, 10))  # one factor when the prior is shared
    assert model.ordinal_likelihood.noise.item() == pytest.approx(0.1)  # the single model is not changed
    X = torch.rand(4, 2, 2, dtype=D)
    post = fb.posterior(X)
    assert isinstance(post, GaussianMixturePosterior)
    assert post.mean.shape == (4, 3, 2, 1) and post.mixture_mean.shape == (4, 2, 1)
    assert fb.posterior(X[0]).mean.shape == (3, 2, 1)
    assert fb.predict(X).__len__() == 2 and fb.predict(X)[0].shape == (4, 2)
    assert fb.predict_members(X)[0].shape == (3, 4, 2)


@CASES
def test_each_member_is_the_single_model_built_alone(samples):
    model = _model()
    fb, singles = load_hyperparameter_samples(model, samples), _singles(model, samples)
    X = torch.rand(6, 2, dtype=D)
    prev = torch.rand(1, 2, dtype=D)
    means, variances = fb.predict_members(X)
    post = fb.posterior(X)
    probs = fb.member_label_probabilities(X)
    joint_mean, joint_cov = fb.predict_with_reference(X, prev)
    state = fb.laplace_state()
    for k, single in enumerate(singles):
        # both solves stop within the Newton tolerance (1e-9, whitened) of the MAP
        torch.testing.assert_close(state.f[k], single.utility, rtol=0, atol=1e-8)
        m, v = single.predict(X)
        torch.testing.assert_close(means[k], m, rtol=0, atol=1e-8)
        torch.testing.assert_close(variances[k], v, rtol=0, atol=1e-8)
        p = single.posterior(X)
        torch.testing.assert_close(post.mean.select(MCMC_DIM, k), p.mean, rtol=0, atol=1e-8)
        torch.testing.assert_close(post.distribution.covariance_matrix[k], p.distribution.covariance_matrix,
                                   rtol=0, atol=1e-8)
        torch.testing.assert_close(probs[k], single.likelihood(single(X)).probs, rtol=0, atol=1e-8)
        jm, jc = single.predict_with_reference(X, prev)
        torch.testing.assert_close(joint_mean[k], jm, rtol=0, atol=1e-8)
        torch.testing.assert_close(joint_cov[k], jc, rtol=0, atol=1e-8)
    # the mixture's predictive of a label: the members' predictives averaged
    torch.testing.assert_close(fb.label_probabilities(X), probs.mean(0))
    assert torch.equal(members(fb).thresholds, fb.thresholds)
    torch.testing.assert_close(members(fb).ordinal_noise, samples["ordinal_noise"][:, 0])


def test_one_member_with_the_models_values_is_the_single_model():
    model = _model()
    own = {
        "ordinal_noise": model.ordinal_likelihood.noise.detach().reshape(1, -1),
        "threshold_gaps": model.ordinal_likelihood.threshold_gaps.detach().reshape(1, -1),
        "lengthscales": model.covar_module.base_kernel.lengthscale.detach().reshape(1, -1),
    }
    fb = load_hyperparameter_samples(model, own)
    X = torch.rand(6, 2, dtype=D)
    post, single = fb.posterior(X), model.posterior(X)
    torch.testing.assert_close(post.mixture_mean, single.mean, rtol=0, atol=1e-10)
    torch.testing.assert_close(post.distribution.covariance_matrix[0], single.distribution.covariance_matrix,
                               rtol=0, atol=1e-10)
    mean, var = fb.predict(X)
    m1, v1 = model.predict(X)
    torch.testing.assert_close(mean, m1, rtol=0, atol=1e-10)  # two solves, each within its tolerance
    torch.testing.assert_close(var, v1, rtol=0, atol=1e-10)
    model.eval()
    torch.testing.assert_close(fb.label_probabilities(X), model.likelihood(model(X)).probs, rtol=0, atol=1e-10)


def test_the_mixtures_marginals_with_a_shared_kernel_are_the_law_of_total_variance():
    fb = load_hyperparameter_samples(_model(), NOISES)
    X = torch.rand(50, 2, dtype=D)
    mean, var = fb.predict(X)  # the members' mean predictive matrix, one product
    want = mixture_moments(*fb.predict_members(X))  # each member's variance, then the law
    torch.testing.assert_close(mean, want[0], rtol=0, atol=1e-13)
    torch.testing.assert_close(var, want[1], rtol=0, atol=1e-12)


@CASES
def test_mixture_mean_and_variance_match_monte_carlo_over_members_and_utility(samples):
    fb = load_hyperparameter_samples(_model(), samples)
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
    model = _model()
    fb, singles = load_hyperparameter_samples(model, SAMPLES), _singles(model, SAMPLES)
    X = torch.rand(4, 2, dtype=D)
    probs = fb.label_probabilities(X)
    means, variances = fb.predict_members(X)
    g = torch.Generator().manual_seed(2)
    torch.manual_seed(2)
    N = 200_000
    k = torch.randint(0, 3, (N,), generator=g)
    f = means[k] + variances[k].sqrt() * torch.randn(N, 4, generator=g, dtype=D)
    labels = torch.empty(N, 4, dtype=torch.long)
    for j, m in enumerate(singles):  # each draw answered by its own member's likelihood
        rows = k == j
        labels[rows] = m.ordinal_likelihood(f[rows]).sample()
    freq = torch.nn.functional.one_hot(labels, 5).double().mean(0)
    se = (probs * (1 - probs) / N).sqrt()
    assert ((freq - probs).abs() < 4.5 * se + 1e-9).all()
    # one likelihood on the mixture's Gaussian (mean and variance of the averaged utility) differs
    from gpytorch.distributions import MultivariateNormal
    from linear_operator.operators import DiagLinearOperator

    mean, var = fb.predict(X)
    averaged = singles[1].ordinal_likelihood.marginal(MultivariateNormal(mean, DiagLinearOperator(var))).probs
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


@CASES
def test_the_evidence_is_each_members_with_its_gradient(samples):
    model = _model()
    fb, singles = load_hyperparameter_samples(model, samples), _singles(model, samples)
    mll = LaplaceMarginalLogLikelihood(fb.likelihood, fb)
    value = mll()
    assert value.shape == (3,)
    value.sum().backward()
    grad = fb.ordinal_likelihood.raw_noise.grad[:, 0].clone()
    gaps = fb.ordinal_likelihood.raw_threshold_gaps.grad.clone()
    for k, single in enumerate(singles):
        one = LaplaceMarginalLogLikelihood(single)()
        assert value[k].item() == pytest.approx(one.item(), abs=1e-7)
        one.backward()
        assert grad[k].item() == pytest.approx(single.ordinal_likelihood.raw_noise.grad.item(), rel=1e-6, abs=1e-8)
        torch.testing.assert_close(gaps[k], single.ordinal_likelihood.raw_threshold_gaps.grad, rtol=1e-6, atol=1e-8)
    # finite differences on the batched model: moving member 1's c_o moves member 1's evidence alone
    h = 1e-5
    raw = fb.ordinal_likelihood.raw_noise
    values = []
    for sign in (1, -1):
        with torch.no_grad():
            raw[1, 0] += sign * h
            values.append(LaplaceMarginalLogLikelihood(fb)().detach())
            raw[1, 0] -= sign * h
    fd = (values[0] - values[1]) / (2 * h)
    assert fd[1].item() == pytest.approx(grad[1].item(), rel=1e-4, abs=1e-6)
    assert fd[0].abs().item() < 1e-6 and fd[2].abs().item() < 1e-6
    assert mll.compute_custom_loss().item() == pytest.approx(-value.sum().item())


@CASES
def test_condition_on_feedback_warm_starts_every_member_from_its_own_map(samples):
    model = _model(n=8)
    fb = load_hyperparameter_samples(model, samples)
    before = fb.laplace_state()
    new_x = torch.rand(1, 2, dtype=D)
    feedback = (new_x, torch.tensor([8]), torch.tensor([3]), torch.tensor([[8, 7]]))
    more = fb.condition_on_feedback(*feedback)
    assert isinstance(more, FullyBayesianOrdinalPreferenceGP) and more.num_datapoints == 9 and more.num_mcmc_samples == 3
    state = more.laplace_state()
    assert state.result.all_converged
    # the prior's factor is extended by the new row, not refactorised: the old one is its block
    assert torch.equal(state.L[..., :8, :8], before.L)
    X = torch.rand(5, 2, dtype=D)
    m, v = more.predict_members(X)
    for k, single in enumerate(_singles(model, samples)):
        single.laplace_state()
        expected = single.condition_on_feedback(*feedback)  # warm-started from its MAP
        em, ev = expected.predict(X)
        torch.testing.assert_close(m[k], em, rtol=0, atol=1e-8)
        torch.testing.assert_close(v[k], ev, rtol=0, atol=1e-8)
        # the same warm start (the member's MAP, the bordered Hessian there): the same Newton path, to
        # one iteration (the two parents' MAPs agree to the tolerance, not to the last bit)
        assert abs(int(state.result.factorizations[k]) - expected.laplace_state().result.factorizations) <= 1


@CASES
def test_fantasize_conditions_each_member_on_its_own_draws(samples):
    model = _model()
    fb, singles = load_hyperparameter_samples(model, samples), _singles(model, samples)
    Xf = torch.rand(2, 2, dtype=D)
    X = torch.rand(5, 2, dtype=D)
    fantasy = fb.fantasize(Xf, SobolQMCNormalSampler(torch.Size([4]), seed=0))
    assert is_fully_bayesian(fantasy) and fantasy.batch_shape == torch.Size([4, 3])
    post = fantasy.posterior(X)
    assert isinstance(post, GaussianMixturePosterior) and post.mean.shape == (4, 3, 5, 1)
    for k, single in enumerate(singles):
        # independent: the single member's joint posterior, conditioned on the member's draws
        c = single.ordinal_likelihood.noise.item()
        joint = single.posterior(torch.cat([Xf, X])).distribution
        m, S = joint.mean, joint.covariance_matrix
        S_oo = S[:2, :2] + (2 * c) ** 2 * torch.eye(2, dtype=D)
        A = torch.linalg.solve(S_oo, S[:2, 2:])
        cov = S[2:, 2:] - S[2:, :2] @ A
        for s in range(4):
            mean = m[2:] + A.T @ (fantasy._y[s, k] - m[:2])
            torch.testing.assert_close(post.mean[s, k, :, 0], mean, rtol=0, atol=1e-8)
            torch.testing.assert_close(post.distribution.covariance_matrix[s, k], cov, rtol=0, atol=1e-8)


def test_the_batched_newton_solve_is_each_members_solve():
    from roial_torch.models import laplace as lp

    model = _model(n=12)
    fb, singles = load_hyperparameter_samples(model, SAMPLES), _singles(model, SAMPLES)
    L = torch.stack([lp.prior_factor(s.prior_covariance())[0] for s in singles])
    v0 = torch.zeros(3, 12, dtype=D)
    res = lp.newton_solve(L, fb.feedback, fb.ordinal_likelihood, fb.preference_likelihood, v0)
    assert res.converged.all() and res.factored.all()
    for k, single in enumerate(singles):
        one = lp.newton_solve(L[k], single.feedback, single.ordinal_likelihood, single.preference_likelihood,
                              v0[k])
        torch.testing.assert_close(res.v[k], one.v, rtol=0, atol=1e-9)
        assert res.objective[k].item() == pytest.approx(one.objective, rel=1e-12)
        assert int(res.factorizations[k]) == one.factorizations and int(res.iterations[k]) == one.iterations


def test_float32_members_agree_with_float64():
    fb64 = load_hyperparameter_samples(_model(), SAMPLES)
    fb32 = load_hyperparameter_samples(_model(dtype=torch.float32), {k: v.float() for k, v in SAMPLES.items()})
    X = torch.rand(8, 2, dtype=D)
    m32, v32 = fb32.predict(X.float())
    m64, v64 = fb64.predict(X)
    assert m32.dtype == torch.float32 and fb32.laplace_state().result.all_converged
    torch.testing.assert_close(m32.double(), m64, rtol=0, atol=5e-3)  # the float32 Newton tolerance is 1e-3
    torch.testing.assert_close(v32.double(), v64, rtol=0, atol=5e-3)


def test_extreme_legal_members_are_finite_and_converge():
    extreme = {
        "ordinal_noise": torch.tensor([[1e-3], [10.0], [0.1], [1e-3]], dtype=D),
        "preference_noise": torch.tensor([[1e-3], [10.0], [0.02], [5.0]], dtype=D),
        "lengthscales": torch.tensor([[0.01, 0.01], [10.0, 10.0], [0.01, 10.0], [10.0, 0.01]], dtype=D),
        "utility_noise": torch.tensor([[1e-8], [1.0], [1e-8], [1.0]], dtype=D),
    }
    model = _model(n=20)
    model.raw_utility_noise.requires_grad_(True)  # a learnable nugget, so that it can be sampled
    with warnings.catch_warnings():
        warnings.simplefilter("error", LaplaceConvergenceWarning)
        fb = load_hyperparameter_samples(model, extreme)
        assert fb.laplace_state().result.all_converged
        X = torch.rand(30, 2, dtype=D)
        mean, var = fb.predict(X)
        assert torch.isfinite(mean).all() and torch.isfinite(var).all() and (var >= 0).all()
        assert torch.isfinite(fb.label_probabilities(X)).all()
        assert torch.isfinite(LaplaceMarginalLogLikelihood(fb)()).all()


def test_bare_errors_are_clear_and_name_what_to_do():
    model = _model()
    fb = load_hyperparameter_samples(model, SAMPLES)
    X = torch.rand(3, 2, dtype=D)
    with pytest.raises(NotImplementedError, match="condition_on_feedback"):
        fb.condition_on_observations(X, torch.rand(3, 1, dtype=D))
    with pytest.raises(NotImplementedError, match="FullyBayesianOrdinalPreferenceGP has one output"):
        fb.subset_output([0])
    with pytest.raises(ValueError, match="FullyBayesianOrdinalPreferenceGP has a single output.*output_indices"):
        fb.posterior(X, output_indices=[1])
    assert fb.posterior(X, output_indices=[0]).mean.shape == (3, 3, 1)
    with pytest.raises(TypeError, match="Fit the single model"):
        fit_hyperparameters(fb)
    with pytest.raises(TypeError, match="single OrdinalPreferenceGP"):
        sample_hyperparameters(fb, 2)
    with pytest.raises(TypeError, match="single OrdinalPreferenceGP"):
        load_hyperparameter_samples(fb, SAMPLES)
    with pytest.raises(TypeError, match="load_hyperparameter_samples"):
        FullyBayesianOrdinalPreferenceGP([model, _model(seed=1)])


def test_bad_samples_are_refused():
    model = _model()
    with pytest.raises(ValueError, match="K x size"):
        load_hyperparameter_samples(model, {"ordinal_noise": torch.ones(3, 1), "lengthscales": torch.ones(2, 2)})
    with pytest.raises(ValueError, match="first threshold and the outputscale"):
        load_hyperparameter_samples(model, {"outputscale": torch.ones(2, 1, dtype=D)})
    with pytest.raises(ValueError, match="2 positive value"):
        set_hyperparameters(model, {"lengthscales": torch.ones(3, dtype=D)})
    with pytest.raises(ValueError, match="at least one member"):
        load_hyperparameter_samples(model, {"ordinal_noise": torch.ones(0, 1, dtype=D)})
