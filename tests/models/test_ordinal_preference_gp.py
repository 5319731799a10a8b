import math
import warnings

import numpy as np
import pytest
import torch
from botorch.models import PairwiseGP
from botorch.models.transforms.input import Normalize
from botorch.posteriors.gpytorch import GPyTorchPosterior
from gpytorch.kernels import MaternKernel, RBFKernel, ScaleKernel
from scipy.optimize import minimize

from roial_torch.likelihoods import OrdinalLikelihood, PreferenceLikelihood
from roial_torch.models import LaplaceConvergenceWarning, OrdinalPreferenceGP

D = torch.float64


def _data(n=12, d=2, n_o=10, m=10, seed=0, r=4):
    g = torch.Generator().manual_seed(seed)
    X = torch.rand(n, d, generator=g, dtype=D)
    idx = torch.randint(0, n, (n_o,), generator=g)
    labels = torch.randint(0, r, (n_o,), generator=g)
    pairs = torch.stack([torch.randperm(n, generator=g)[:2] for _ in range(m)]) if m else None
    return X, idx, labels, pairs


def _model(X, idx, labels, pairs, link="logit", **kw):
    ordinal = OrdinalLikelihood(torch.tensor([-0.5, 0.0, 0.5], dtype=D), torch.tensor(0.1, dtype=D), link=link)
    pref = PreferenceLikelihood(torch.tensor(0.05, dtype=D), link=link)
    kw.setdefault("utility_noise", 1e-2)
    return OrdinalPreferenceGP(X, idx, labels, pairs, ordinal_likelihood=ordinal, preference_likelihood=pref, **kw)


def _model32(X, idx, labels, pairs):
    """``_model``'s float32 counterpart (likelihoods from plain numbers take the datapoints' dtype)."""
    ordinal, pref = OrdinalLikelihood([-0.5, 0.0, 0.5], 0.1), PreferenceLikelihood(0.05)
    return OrdinalPreferenceGP(
        X.float(), idx, labels, pairs, ordinal_likelihood=ordinal, preference_likelihood=pref, utility_noise=1e-2
    )


def _neg_log_posterior(model, K_inv, f):
    """Independent objective: 0.5 f^T K^-1 f - log p(D | f), via the likelihoods' log_likelihood."""
    total = 0.5 * f @ K_inv @ f
    if model.ordinal_indices.numel():
        total = total - model.ordinal_likelihood.log_likelihood(f[model.ordinal_indices], model.ordinal_labels).sum()
    if model.comparisons.numel():
        c = model.comparisons
        total = total - model.preference_likelihood.log_likelihood(f[c[:, 0]] - f[c[:, 1]]).sum()
    return total


def _scipy_map(model, K, x0=None):
    K_inv = torch.linalg.inv(K)

    def fun(x):
        f = torch.tensor(x, dtype=D, requires_grad=True)
        val = _neg_log_posterior(model, K_inv, f)
        (g,) = torch.autograd.grad(val, f)
        return val.item(), g.numpy()

    def hess(x):
        f = torch.tensor(x, dtype=D)
        return torch.autograd.functional.hessian(lambda t: _neg_log_posterior(model, K_inv, t), f).numpy()

    x0 = np.zeros(K.shape[0]) if x0 is None else np.asarray(x0, dtype=float)
    res = minimize(fun, x0, jac=True, hess=hess, method="trust-exact", options={"gtol": 1e-12})
    # trust-exact may stop at the rounding floor before gtol=1e-12: polish with plain dense
    # Newton steps in f (autograd gradient and Hessian), then check the gradient.
    x = res.x
    for _ in range(3):
        _, g = fun(x)
        x = x - np.linalg.solve(hess(x), g)
    assert np.abs(fun(x)[1]).max() < 1e-9, res.message
    return torch.tensor(x, dtype=D)


CASES = {
    "ordinal": dict(m=0),
    "preference": dict(n_o=0),
    "mixed": dict(),
}


@pytest.mark.parametrize("link", ["logit", "probit"])
@pytest.mark.parametrize("case", list(CASES))
def test_map_equals_independent_optimisation(link, case):
    kw = CASES[case]
    X, idx, labels, pairs = _data(**kw)
    if kw.get("n_o") == 0:
        idx = labels = None
    model = _model(X, idx, labels, pairs, link=link)
    with torch.no_grad():
        K = model.prior_covariance()
    f_ref = _scipy_map(model, K)
    torch.testing.assert_close(model.utility, f_ref, atol=1e-6, rtol=0)
    assert model.laplace_state().result.converged


def _dense_laplace(model, X_test):
    """Laplace over datapoints + test points jointly, with dense inverses."""
    Z = torch.cat([model.datapoints, X_test])
    n = model.num_datapoints
    with torch.no_grad():
        K = model.covar_module(Z).to_dense()
        nug = torch.cat([model.utility_noise.expand(n), torch.full((X_test.shape[0],), 1e-12, dtype=D)])
        K = K + torch.diag(nug)
    f_hat = _scipy_map(model, K)
    K_inv = torch.linalg.inv(K)
    lik_only = lambda t: _neg_log_posterior(model, torch.zeros_like(K), t)  # noqa: E731
    W = torch.autograd.functional.hessian(lik_only, f_hat)
    cov = torch.linalg.inv(K_inv + W)
    return f_hat[n:], cov[n:, n:]


@pytest.mark.parametrize("link", ["logit", "probit"])
def test_posterior_equals_dense_laplace_and_is_psd(link):
    X, idx, labels, pairs = _data(n=8, n_o=8, m=6)
    model = _model(X, idx, labels, pairs, link=link, utility_noise=0.05)
    X_test = torch.tensor([[0.1, 0.9], [0.5, 0.5], [0.95, 0.05], [0.3, 0.2]], dtype=D)
    mean_ref, cov_ref = _dense_laplace(model, X_test)
    post = model.posterior(X_test)
    assert isinstance(post, GPyTorchPosterior)
    torch.testing.assert_close(post.mean.squeeze(-1), mean_ref, atol=1e-6, rtol=0)
    cov = post.distribution.covariance_matrix
    torch.testing.assert_close(cov, cov_ref, atol=1e-6, rtol=0)
    assert torch.linalg.eigvalsh(cov).min() > -1e-12
    mean, var = model.predict(X_test)
    torch.testing.assert_close(mean, mean_ref, atol=1e-6, rtol=0)
    torch.testing.assert_close(var, torch.diagonal(cov_ref), atol=1e-6, rtol=0)


def test_posterior_shapes_batches_and_gradients():
    X, idx, labels, pairs = _data()
    model = _model(X, idx, labels, pairs)
    Xb = torch.rand(5, 3, 2, dtype=D, requires_grad=True)
    post = model.posterior(Xb)
    assert post.mean.shape == (5, 3, 1) and post.variance.shape == (5, 3, 1)
    assert post.distribution.covariance_matrix.shape == (5, 3, 3)
    # batch entries agree with evaluating each q-batch alone
    alone = model.posterior(Xb[2].detach())
    torch.testing.assert_close(post.mean[2].detach(), alone.mean)
    torch.testing.assert_close(post.distribution.covariance_matrix[2].detach(), alone.distribution.covariance_matrix)
    (post.mean.sum() + post.variance.sum()).backward()
    assert torch.isfinite(Xb.grad).all() and Xb.grad.abs().sum() > 0
    deep = model.posterior(torch.rand(2, 4, 1, 2, dtype=D))
    assert deep.mean.shape == (2, 4, 1, 1)
    with pytest.raises(ValueError, match="2 columns"):
        model.posterior(torch.rand(3, 1, 5, dtype=D))


def test_no_feedback_gives_the_prior():
    X = torch.rand(4, 2, dtype=D)
    model = OrdinalPreferenceGP(X)
    Xt = torch.rand(3, 2, dtype=D)
    post = model.posterior(Xt)
    torch.testing.assert_close(post.mean.squeeze(-1), torch.zeros(3, dtype=D))
    prior = model.covar_module(Xt).to_dense().detach()
    # conditioning on datapoints without feedback changes nothing
    torch.testing.assert_close(post.distribution.covariance_matrix.detach(), prior, atol=1e-10, rtol=0)
    empty = OrdinalPreferenceGP(torch.zeros(0, 2, dtype=D))
    mean, var = empty.predict(Xt)
    torch.testing.assert_close(var, torch.ones(3, dtype=D))


def test_matches_botorch_pairwise_gp_on_preference_only_probit_data():
    g = torch.Generator().manual_seed(4)
    n = 10
    X = torch.rand(n, 2, generator=g, dtype=D)
    utility = torch.sin(3 * X[:, 0]) + X[:, 1]
    pairs = torch.stack([torch.randperm(n, generator=g)[:2] for _ in range(14)])
    pairs = torch.where((utility[pairs[:, 0]] >= utility[pairs[:, 1]]).unsqueeze(-1), pairs, pairs.flip(-1))
    kernel = ScaleKernel(RBFKernel(ard_num_dims=2)).to(D)
    kernel.base_kernel.lengthscale = torch.tensor([[0.4, 0.6]], dtype=D)
    kernel.outputscale = torch.tensor(1.5, dtype=D)
    ref = PairwiseGP(X, pairs, covar_module=kernel, jitter=1e-6)
    ref.eval()
    model = OrdinalPreferenceGP(
        X,
        comparisons=pairs,
        preference_likelihood=PreferenceLikelihood(torch.tensor(math.sqrt(2), dtype=D), link="probit"),
        covar_module=kernel,
        utility_noise=1e-12,
    )
    z = (model.utility[pairs[:, 0]] - model.utility[pairs[:, 1]]) / math.sqrt(2)
    assert z.abs().max() < 3  # PairwiseGP clamps z to +-3; compare only where that does not bind
    Xt = torch.rand(20, 2, generator=g, dtype=D)
    with torch.no_grad():
        ref_post = ref.posterior(Xt)
        post = model.posterior(Xt)
    torch.testing.assert_close(post.mean, ref_post.mean, atol=1e-4, rtol=0)
    torch.testing.assert_close(post.variance, ref_post.variance, atol=1e-4, rtol=0)


def test_condition_on_feedback_matches_refit_and_warm_starts():
    X, idx, labels, pairs = _data(n=10)
    model = _model(X, idx, labels, pairs)
    model.utility  # solve once
    x_new = torch.rand(2, 2, dtype=D)
    new = model.condition_on_feedback(x_new, ordinal_indices=[10, 3], ordinal_labels=[2, 1], comparisons=[[10, 11]])
    full = _model(
        torch.cat([X, x_new]), torch.cat([idx, torch.tensor([10, 3])]), torch.cat([labels, torch.tensor([2, 1])]),
        torch.cat([pairs, torch.tensor([[10, 11]])]),
    )
    torch.testing.assert_close(new.utility, full.utility, atol=1e-8, rtol=0)
    # one more label: the warm start from the previous MAP needs fewer Newton steps
    one = model.condition_on_feedback(x_new[:1], ordinal_indices=[10], ordinal_labels=[2])
    cold = _model(torch.cat([X, x_new[:1]]), torch.cat([idx, torch.tensor([10])]), torch.cat([labels, torch.tensor([2])]), pairs)
    torch.testing.assert_close(one.utility, cold.utility, atol=1e-8, rtol=0)
    assert one.laplace_state().result.iterations < cold.laplace_state().result.iterations
    assert model.num_datapoints == 10 and new.num_datapoints == 12  # the original is unchanged
    assert new.ordinal_likelihood is not model.ordinal_likelihood
    just_labels = model.condition_on_feedback(ordinal_indices=[0], ordinal_labels=[3])
    assert just_labels.num_datapoints == 10 and just_labels.ordinal_labels.numel() == idx.numel() + 1


def test_hyperparameter_change_invalidates_the_cached_map():
    X, idx, labels, pairs = _data()
    model = _model(X, idx, labels, pairs)
    f1 = model.utility.clone()
    model.ordinal_likelihood.noise = 0.3
    f2 = model.utility
    assert not torch.allclose(f1, f2)
    fresh = _model(X, idx, labels, pairs)
    fresh.ordinal_likelihood.noise = 0.3
    torch.testing.assert_close(f2, fresh.utility, atol=1e-8, rtol=0)
    with torch.no_grad():
        model.covar_module.base_kernel.raw_lengthscale.add_(0.5)  # in-place, like an optimizer step
    assert not torch.allclose(model.utility, f2)


def test_float32_supported_and_close_to_float64():
    X, idx, labels, pairs = _data()
    m64 = _model(X, idx, labels, pairs)
    m32 = _model32(X, idx, labels, pairs)
    assert m32.utility.dtype == torch.float32
    assert m32.laplace_state().result.converged
    torch.testing.assert_close(m32.utility.double(), m64.utility, atol=2e-3, rtol=0)
    mean, var = m32.predict(torch.rand(7, 2))
    assert mean.dtype == torch.float32 and torch.isfinite(var).all()


def test_any_gpytorch_kernel_and_input_transform():
    X, idx, labels, pairs = _data()
    bounds = torch.tensor([[0.0, 0.0], [10.0, 2.0]], dtype=D)
    Xs = X * (bounds[1] - bounds[0])
    kern = MaternKernel(nu=2.5, ard_num_dims=2).to(D)
    plain = _model(X, idx, labels, pairs, covar_module=kern)
    scaled = _model(Xs, idx, labels, pairs, covar_module=kern, input_transform=Normalize(d=2, bounds=bounds))
    torch.testing.assert_close(scaled.utility, plain.utility)
    Xt = torch.rand(4, 1, 2, dtype=D)
    torch.testing.assert_close(scaled.posterior(Xt * (bounds[1] - bounds[0])).mean, plain.posterior(Xt).mean)


def test_nonconvergence_warns():
    X, idx, labels, pairs = _data()
    model = _model(X, idx, labels, pairs, max_newton_iterations=1)
    with pytest.warns(LaplaceConvergenceWarning, match="did not converge"):
        state = model.laplace_state()
    assert not state.result.converged


def test_extreme_but_legal_inputs_converge():
    X, idx, labels, pairs = _data(n=15, n_o=20, m=20)
    ordinal = OrdinalLikelihood(torch.tensor([-0.5, 0.0, 0.5], dtype=D), torch.tensor(1e-3, dtype=D))
    pref = PreferenceLikelihood(torch.tensor(1e-3, dtype=D))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model = OrdinalPreferenceGP(
            X, idx, labels, pairs, ordinal_likelihood=ordinal, preference_likelihood=pref, utility_noise=1e-6
        )
        assert model.laplace_state().result.converged
        assert torch.isfinite(model.utility).all()


def test_model_exposes_modules_and_hyperparameters_have_priors():
    model = OrdinalPreferenceGP(torch.rand(3, 2, dtype=D), [0], [1])
    assert isinstance(model.ordinal_likelihood, OrdinalLikelihood)
    assert isinstance(model.preference_likelihood, PreferenceLikelihood)
    assert isinstance(model.covar_module, ScaleKernel)
    prior_names = {name for name, *_ in model.named_priors()}
    assert {
        "utility_noise_prior",
        "ordinal_likelihood.noise_prior",
        "ordinal_likelihood.threshold_gaps_prior",
        "preference_likelihood.noise_prior",
        "covar_module.base_kernel.lengthscale_prior",
        "covar_module.outputscale_prior",
    } <= prior_names
    assert model.ordinal_likelihood.thresholds.dtype == D
    assert model.ordinal_likelihood.noise.item() == pytest.approx(0.1, rel=1e-14)  # not via float32
    assert model.num_outputs == 1 and model.batch_shape == torch.Size()


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(ordinal_indices=[0, 1], ordinal_labels=[0, 7]), r"lie in 0..4"),
        (dict(ordinal_indices=[0], ordinal_labels=[-1]), r"lie in 0..4"),
        (dict(ordinal_indices=[0], ordinal_labels=[1.5]), "must be integers"),
        (dict(ordinal_indices=[0.5], ordinal_labels=[1]), "must be integers"),
        (dict(ordinal_indices=[0, 5], ordinal_labels=[1, 2]), r"out of range 0..3"),
        (dict(ordinal_indices=[-1], ordinal_labels=[1]), r"out of range 0..3"),
        (dict(ordinal_indices=[0, 1], ordinal_labels=[1]), "same length"),
        (dict(ordinal_indices=[0]), "given together"),
        (dict(comparisons=[[0, 0]]), "with itself in rows \\[0\\]"),
        (dict(comparisons=[[0, 4]]), r"out of range 0..3"),
        (dict(comparisons=[0, 1, 2]), "m x 2"),
        (dict(comparisons=[[0.0, math.nan]]), "NaN or inf"),
        (dict(utility_noise=0.0), "utility_noise must be a finite positive"),
        (dict(utility_noise=math.nan), "utility_noise must be a finite positive"),
    ],
)
def test_bad_input_raises_clear_errors(kwargs, match):
    X = torch.rand(4, 2, dtype=D)
    with pytest.raises(ValueError, match=match):
        OrdinalPreferenceGP(X, **kwargs)


def test_bad_datapoints_raise_clear_errors():
    with pytest.raises(ValueError, match=r"NaN or inf \(rows \[1\]\)"):
        OrdinalPreferenceGP(torch.tensor([[0.0, 1.0], [math.inf, 0.0]], dtype=D))
    with pytest.raises(ValueError, match="n x d"):
        OrdinalPreferenceGP(torch.rand(4, dtype=D))
    model = OrdinalPreferenceGP(torch.rand(4, 2, dtype=D))
    with pytest.raises(ValueError, match="3 columns|2 columns"):
        model.condition_on_feedback(torch.rand(1, 3, dtype=D))
    with pytest.raises(ValueError, match="with itself"):
        model.condition_on_feedback(comparisons=[[2, 2]])
    with pytest.raises(TypeError, match="OrdinalLikelihood"):
        OrdinalPreferenceGP(torch.rand(4, 2, dtype=D), ordinal_likelihood=PreferenceLikelihood(0.1))


def test_posterior_at_repeated_points_is_valid():
    X, idx, labels, pairs = _data()
    model = _model(X, idx, labels, pairs)
    x = torch.tensor([[0.3, 0.7], [0.3, 0.7]], dtype=D)
    post = model.posterior(x)  # singular 2 x 2 covariance: legal, must not raise
    v = post.variance.squeeze(-1)
    assert torch.isfinite(v).all() and torch.isclose(v[0], v[1])


def test_fantasize_conditions_the_laplace_posterior_on_gaussian_pseudo_observations():
    from botorch.sampling import SobolQMCNormalSampler

    X, idx, labels, pairs = _data()
    model = _model(X, idx, labels, pairs)
    Xf = torch.tensor([[0.2, 0.2], [0.8, 0.4]], dtype=D)
    Xs = torch.tensor([[0.25, 0.2], [0.5, 0.5], [0.9, 0.9]], dtype=D)
    sampler = SobolQMCNormalSampler(sample_shape=torch.Size([4]), seed=0)
    fantasy = model.fantasize(Xf, sampler, observation_noise=0.05)
    post = fantasy.posterior(Xs)
    assert post.mean.shape == (4, 3, 1)
    # independent: precision form of the joint Laplace posterior over (Xf, Xs)
    joint = model.posterior(torch.cat([Xf, Xs])).distribution.covariance_matrix.detach()
    P = torch.linalg.inv(joint)
    P[:2, :2] += torch.eye(2, dtype=D) / 0.05
    want = torch.linalg.inv(P)[2:, 2:]
    torch.testing.assert_close(post.distribution.covariance_matrix[0].detach(), want, atol=1e-8, rtol=0)
    with pytest.raises(ValueError, match="observation_noise"):
        model.fantasize(Xf, sampler, observation_noise=-1.0)


def test_predict_with_reference_equals_the_q2_joint_posterior():
    X, idx, labels, pairs = _data()
    model = _model(X, idx, labels, pairs)
    Xc = torch.rand(7, 2, dtype=D, requires_grad=True)
    ref = torch.tensor([0.4, 0.6], dtype=D)
    mean, cov = model.predict_with_reference(Xc, ref)
    joint = model.posterior(torch.stack([torch.cat([x.unsqueeze(0), ref.unsqueeze(0)]) for x in Xc.detach()]))
    torch.testing.assert_close(mean.detach(), joint.mean.squeeze(-1).detach())
    torch.testing.assert_close(cov.detach(), joint.distribution.covariance_matrix.detach())
    cov[..., 0, 1].sum().backward()
    assert torch.isfinite(Xc.grad).all()
    m2, c2 = model.predict_with_reference(Xc.detach().reshape(7, 1, 2), ref.unsqueeze(0))
    assert m2.shape == (7, 1, 2) and c2.shape == (7, 1, 2, 2)


def test_lists_and_integer_tensors_give_a_float64_model():
    # The README's float64 predict must work on a model built from plain Python data.
    lists = OrdinalPreferenceGP([[0.1, 0.2], [0.7, 0.9], [0.4, 0.4]], [0, 1], [1, 3], [[1, 0]])
    assert lists.dtype == torch.float64 and lists.datapoints[0, 0].item() == 0.1  # no float32 round trip
    ints = OrdinalPreferenceGP(torch.tensor([[0, 1], [1, 0], [1, 1]]), [0, 1], [1, 3], [[1, 0]])
    assert ints.dtype == torch.float64 and ints.utility.dtype == torch.float64
    for model in (lists, ints):
        mean, var = model.predict(torch.tensor([[0.5, 0.5]], dtype=torch.float64))
        assert mean.dtype == var.dtype == torch.float64 and torch.isfinite(var).all()
    # a float32 tensor keeps its dtype, and so does a float32 array
    assert OrdinalPreferenceGP(torch.rand(3, 2)).dtype == torch.float32
    assert OrdinalPreferenceGP(np.random.rand(3, 2).astype(np.float32)).dtype == torch.float32


def test_dtype_mismatch_is_a_clear_error_and_float32_with_float32_works():
    X, idx, labels, pairs = _data()
    m64 = _model(X, idx, labels, pairs)
    m32 = _model32(X, idx, labels, pairs)
    X32, X64 = torch.rand(4, 2), torch.rand(4, 2, dtype=D)
    for model, bad in ((m64, X32), (m32, X64)):
        for call in (
            lambda: model.predict(bad),
            lambda: model.posterior(bad.unsqueeze(-2)),
            lambda: model.predict_with_reference(bad, bad[0]),
        ):
            with pytest.raises(ValueError, match=f"X has dtype {bad.dtype} but the model computes in {model.dtype}"):
                call()
    mean, var = m32.predict(X32)
    post = m32.posterior(X32.unsqueeze(-2))
    m_ref, c_ref = m32.predict_with_reference(X32, X32[0].tolist())  # a list reference takes X's dtype
    assert mean.dtype == post.mean.dtype == c_ref.dtype == torch.float32
    torch.testing.assert_close(post.mean.reshape(-1), mean)
    torch.testing.assert_close(c_ref[:, 0, 0], var)
    # float32 agrees with float64 to float32 accuracy
    mean64, var64 = m64.predict(X32.double())
    torch.testing.assert_close(mean.double(), mean64, atol=5e-3, rtol=0)
    torch.testing.assert_close(var.double(), var64, atol=5e-3, rtol=0)


def test_model_call_in_eval_mode_is_the_posterior_and_likelihood_of_it_the_predictive():
    from botorch.utils.probability.utils import ndtr

    X, idx, labels, pairs = _data(n=10, n_o=10, m=8)
    model = _model(X, idx, labels, pairs, link="probit")
    Xt = torch.rand(6, 2, dtype=D, generator=torch.Generator().manual_seed(3))
    # train mode (a new model's): the prior, as ExactGP's forward in training
    assert model.training
    prior = model(Xt)
    torch.testing.assert_close(prior.mean, torch.zeros(6, dtype=D))
    torch.testing.assert_close(prior.covariance_matrix, model.covar_module(Xt).to_dense().detach())
    model.eval()
    dist = model(Xt)
    post = model.posterior(Xt).distribution
    torch.testing.assert_close(dist.mean, post.mean)
    torch.testing.assert_close(dist.covariance_matrix, post.covariance_matrix)
    mean, var = model.predict(Xt)
    # probit: P(y) = Phi((b_{y+1} - m) / sqrt(c^2 + v)) - Phi((b_y - m) / sqrt(c^2 + v)), by hand
    lik = model.ordinal_likelihood
    probs = lik(model(Xt)).probs.detach()
    b = torch.cat([torch.tensor([-math.inf], dtype=D), lik.thresholds.detach(), torch.tensor([math.inf], dtype=D)])
    cdf = ndtr((b - mean.unsqueeze(-1)) / torch.sqrt(lik.noise.detach() ** 2 + var).unsqueeze(-1))
    torch.testing.assert_close(probs, cdf[:, 1:] - cdf[:, :-1], atol=1e-12, rtol=0)
    pref = model.preference_likelihood
    p_first = pref(model(Xt[:2])).probs.detach()
    cov = post.covariance_matrix.detach()
    d_var = cov[0, 0] + cov[1, 1] - 2 * cov[0, 1]
    torch.testing.assert_close(p_first, ndtr((mean[0] - mean[1]) / torch.sqrt(pref.noise.detach()[0] ** 2 + d_var)))


def test_likelihood_of_model_call_agrees_with_monte_carlo_over_the_laplace_posterior():
    X, idx, labels, pairs = _data(n=10, n_o=10, m=8)
    model = _model(X, idx, labels, pairs)  # logistic: the closed form goes through the probit mixture
    model.eval()
    Xt = torch.rand(5, 2, dtype=D, generator=torch.Generator().manual_seed(4))
    probs = model.ordinal_likelihood(model(Xt)).probs.detach()
    mean, var = model.predict(Xt)
    g = torch.Generator().manual_seed(0)
    f = mean + var.sqrt() * torch.randn(150_000, 5, dtype=D, generator=g)
    mc = model.ordinal_likelihood.log_probs(f).exp().mean(0).detach()
    torch.testing.assert_close(probs, mc, atol=5e-3, rtol=0)  # 4.5 MC standard errors
    # the joint: P(first preferred) by Monte Carlo over the bivariate posterior
    joint = model(Xt[:2])
    s = joint.mean + torch.randn(150_000, 2, dtype=D, generator=g) @ torch.linalg.cholesky(joint.covariance_matrix).T
    mc_pref = model.preference_likelihood.log_likelihood(s[:, 0] - s[:, 1]).exp().mean().detach()
    torch.testing.assert_close(model.preference_likelihood(joint).probs.detach(), mc_pref, atol=5e-3, rtol=0)


# ---------------------------------------------------------------------------- open likelihoods
def _consistent_data(n=12, n_o=10, m=10, seed=0):
    """Labels and preferences that agree with one utility (a unimodal posterior even for a
    heavy-tailed link, checked by multi-start below)."""
    g = torch.Generator().manual_seed(seed)
    X = torch.rand(n, 2, generator=g, dtype=D)
    f = torch.sin(3 * X[:, 0]) + X[:, 1] - 0.8
    idx = torch.randperm(n, generator=g)[:n_o]
    labels = torch.bucketize(f[idx], torch.tensor([-0.5, 0.0, 0.5], dtype=D))
    pairs = torch.stack([torch.randperm(n, generator=g)[:2] for _ in range(m)]) if m else None
    if m:
        pairs = torch.where((f[pairs[:, 0]] >= f[pairs[:, 1]]).unsqueeze(-1), pairs, pairs.flip(-1))
    return X, (idx if n_o else None), (labels if n_o else None), pairs


def _dense_objective_derivatives(model, f):
    """Gradient and Hessian of 0.5 f^T K^-1 f - log p(D | f) by autograd on dense matrices."""
    with torch.no_grad():
        K_inv = torch.linalg.inv(model.prior_covariance())
    fun = lambda t: _neg_log_posterior(model, K_inv, t)  # noqa: E731
    f = f.detach().clone().requires_grad_(True)
    (grad,) = torch.autograd.grad(fun(f), f)
    return grad, torch.autograd.functional.hessian(fun, f.detach())


@pytest.mark.parametrize("case", list(CASES))
def test_custom_link_map_equals_independent_optimisation(case, make_link):
    X, idx, labels, pairs = _consistent_data(**CASES[case])
    model = _model(X, idx, labels, pairs, link=make_link("cauchy"))
    with torch.no_grad():
        K = model.prior_covariance()
    L = torch.linalg.cholesky(K)
    g = torch.Generator().manual_seed(1)
    starts = [None] + [2 * L @ torch.randn(12, dtype=D, generator=g) for _ in range(2)]
    for x0 in starts:  # every start reaches the same optimum: it is the MAP
        torch.testing.assert_close(model.utility, _scipy_map(model, K, x0), atol=1e-6, rtol=0)
    assert model.laplace_state().result.converged


def test_custom_link_on_contradicting_data_reaches_a_local_map_through_damped_steps(make_link):
    # Random labels and preferences: the Cauchy posterior is multimodal here and its
    # curvature negative at the zero start, so the first Newton steps are damped.
    X, idx, labels, pairs = _data()
    model = _model(X, idx, labels, pairs, link=make_link("cauchy"))
    from roial_torch.models.laplace import likelihood_derivatives

    _, _, W0 = likelihood_derivatives(torch.zeros(12, dtype=D), model.feedback, model.ordinal_likelihood, model.preference_likelihood)
    assert torch.diagonal(W0).min() < 0
    assert model.laplace_state().result.converged
    grad, hess = _dense_objective_derivatives(model, model.utility)
    assert grad.abs().max() < 1e-8
    assert torch.linalg.eigvalsh(hess).min() > 0  # a strict local minimum
    torch.testing.assert_close(model.laplace_state().W, -torch.autograd.functional.hessian(
        lambda t: -_neg_log_posterior(model, torch.zeros(12, 12, dtype=D), t), model.utility), atol=1e-8, rtol=1e-8)


def test_custom_link_posterior_equals_dense_laplace(make_link):
    X, idx, labels, pairs = _consistent_data(n=8, n_o=8, m=6)
    model = _model(X, idx, labels, pairs, link=make_link("cauchy"), utility_noise=0.05)
    X_test = torch.tensor([[0.1, 0.9], [0.5, 0.5], [0.95, 0.05], [0.3, 0.2]], dtype=D)
    mean_ref, cov_ref = _dense_laplace(model, X_test)
    post = model.posterior(X_test)
    torch.testing.assert_close(post.mean.squeeze(-1), mean_ref, atol=1e-6, rtol=0)
    torch.testing.assert_close(post.distribution.covariance_matrix, cov_ref, atol=1e-6, rtol=0)
    mean, var = model.predict(X_test)
    torch.testing.assert_close(var, torch.diagonal(cov_ref), atol=1e-6, rtol=0)


class _NoDerivativesOrdinal(torch.nn.Module):
    """The protocol's minimum: num_categories and log_likelihood (derivatives by autograd)."""

    def __init__(self, inner):
        super().__init__()
        self.inner = inner
        self.num_categories = inner.num_categories

    def log_likelihood(self, f, labels):
        return self.inner.log_likelihood(f, labels)


class _NoDerivativesPreference(torch.nn.Module):
    def __init__(self, inner):
        super().__init__()
        self.inner = inner

    def log_likelihood(self, difference):
        return self.inner.log_likelihood(difference)


@pytest.mark.parametrize("link", ["logit", "probit"])
def test_likelihoods_without_derivatives_agree_with_the_closed_form_built_ins(link):
    from roial_torch.mlls import LaplaceMarginalLogLikelihood

    X, idx, labels, pairs = _data(n=12)
    built_in = _model(X, idx, labels, pairs, link=link)
    generic = OrdinalPreferenceGP(
        X, idx, labels, pairs,
        ordinal_likelihood=_NoDerivativesOrdinal(built_in.ordinal_likelihood),
        preference_likelihood=_NoDerivativesPreference(built_in.preference_likelihood),
        utility_noise=1e-2,
    )
    # both solves stop within the Newton tolerance (1e-9 in whitened coordinates) of the MAP
    torch.testing.assert_close(generic.utility, built_in.utility, atol=1e-8, rtol=0)
    Xt = torch.rand(5, 2, dtype=D, generator=torch.Generator().manual_seed(1))
    for a, b in zip(generic.predict(Xt), built_in.predict(Xt)):
        torch.testing.assert_close(a, b, atol=1e-8, rtol=0)
    # the evidence and its gradient (the autograd fallback stays differentiable)
    values = []
    for model in (built_in, generic):
        model.covar_module.base_kernel.raw_lengthscale.grad = None
        evidence = LaplaceMarginalLogLikelihood(model).log_evidence()
        evidence.backward()
        values.append((evidence.detach(), model.covar_module.base_kernel.raw_lengthscale.grad.clone()))
    torch.testing.assert_close(values[0][0], values[1][0], atol=1e-8, rtol=0)
    torch.testing.assert_close(values[0][1], values[1][1], atol=1e-7, rtol=1e-7)


def test_likelihood_protocol_violations_are_named():
    X = torch.rand(3, 2, dtype=D)
    with pytest.raises(TypeError, match="torch.nn.Module"):
        OrdinalPreferenceGP(X, ordinal_likelihood=object())
    with pytest.raises(TypeError, match="no log_likelihood"):
        OrdinalPreferenceGP(X, preference_likelihood=torch.nn.Linear(1, 1))
    nameless = _NoDerivativesOrdinal(OrdinalLikelihood([-0.5, 0.5], 0.1))
    nameless.num_categories = 1
    with pytest.raises(TypeError, match="num_categories >= 2"):
        OrdinalPreferenceGP(X, ordinal_likelihood=nameless)
    minimal = OrdinalPreferenceGP(X, [0], [2], ordinal_likelihood=_NoDerivativesOrdinal(OrdinalLikelihood([-0.5, 0.5], 0.1)))
    with pytest.raises(ValueError, match="0..2"):
        minimal.condition_on_feedback(ordinal_indices=[1], ordinal_labels=[3])  # default label check
    with pytest.raises(ValueError, match="observation_noise"):
        minimal.fantasize(torch.rand(2, 1, 2, dtype=D), sampler=None)


def test_information_gain_refuses_a_custom_link_by_name(make_link):
    from roial_torch.acquisition import ROIInformationGain

    X, idx, labels, pairs = _data()
    model = _model(X, idx, labels, pairs, link=make_link("cauchy"))
    # refused when it is built, naming the link and what to use instead
    with pytest.raises(ValueError, match="support the links .*CauchyLink.*ROIUncertaintySampling"):
        ROIInformationGain(model, previous_X=X[:1])


# ---------------------------------------------------------------------------- incremental updates
def _sequential_data(n, d=3, seed=0):
    """A loop's data: one label per datapoint, a comparison of each with the previous one."""
    g = torch.Generator().manual_seed(seed)
    X = torch.rand(n, d, dtype=D, generator=g)
    f = torch.sin(4 * X[:, 0]) + X[:, 1] - 0.5 * X[:, -1]
    labels = torch.bucketize(f + 0.1 * torch.randn(n, dtype=D, generator=g), torch.tensor([-0.5, 0.0, 0.5], dtype=D))
    i = torch.arange(n - 1)
    better = f[1:] + 0.05 * torch.randn(n - 1, dtype=D, generator=g) > f[:-1]
    pairs = torch.stack([torch.where(better, i + 1, i), torch.where(better, i, i + 1)], -1)
    return X, labels, pairs


def _assert_same_posterior(model, fresh, X_test, atol=1e-8):
    a, b = model.laplace_state(), fresh.laplace_state()
    torch.testing.assert_close(a.L, b.L, atol=1e-10, rtol=1e-10)
    torch.testing.assert_close(a.f, b.f, atol=atol, rtol=0)
    scale = b.M.abs().max()
    torch.testing.assert_close(a.M / scale, b.M / scale, atol=atol, rtol=0)
    for x, y in zip(model.predict(X_test), fresh.predict(X_test)):
        torch.testing.assert_close(x, y, atol=atol, rtol=0)


@pytest.mark.parametrize("link", ["logit", "probit", "cauchy"])
def test_sequential_updates_reuse_the_parent_and_equal_fresh_solves(link, make_link, monkeypatch):
    import roial_torch.models.ordinal_preference_gp as opg

    X, labels, pairs = _sequential_data(150)
    n0 = 135  # above CHORD_MIN_DATAPOINTS: chord steps too
    model = _model(X[:n0], torch.arange(n0), labels[:n0], pairs[: n0 - 1], link=make_link(link), utility_noise=1e-4)
    model.laplace_state()
    fresh_factor = opg.prior_factor
    calls = []
    monkeypatch.setattr(opg, "prior_factor", lambda K: calls.append(1) or fresh_factor(K))
    for n in range(n0, 150):  # 15 trials, one datapoint, its label and a comparison each
        model = model.condition_on_feedback(X[n : n + 1], [n], labels[n : n + 1], pairs[n - 1 : n])
        model.laplace_state()
    assert calls == []  # no fresh Cholesky of K: every update extended the parent's
    monkeypatch.setattr(opg, "prior_factor", fresh_factor)
    fresh = _model(X, torch.arange(150), labels, pairs, link=make_link(link), utility_noise=1e-4)
    _assert_same_posterior(model, fresh, torch.rand(20, 3, dtype=D, generator=torch.Generator().manual_seed(5)))
    assert model.laplace_state().result.factorizations < fresh.laplace_state().result.factorizations


def test_updates_of_every_kind_equal_fresh_solves():
    X, labels, pairs = _sequential_data(14, d=2)
    base = _model(X[:10], torch.arange(10), labels[:10], pairs[:9])
    Xt = torch.rand(6, 2, dtype=D, generator=torch.Generator().manual_seed(2))
    cases = {
        "labels on existing datapoints": (None, [0, 4], [3, 0], None, X[:10], [0, 4], [3, 0], None),
        "a comparison of existing datapoints": (None, None, None, [[2, 7]], X[:10], None, None, [[2, 7]]),
        "several new datapoints": (X[10:13], [10, 12, 1], [1, 2, 0], [[11, 10], [12, 3]], X[:13], [10, 12, 1], [1, 2, 0], [[11, 10], [12, 3]]),
        "a new datapoint without feedback": (X[10:11], None, None, None, X[:11], None, None, None),
    }
    for name, (x_new, idx, lab, comps, X_all, idx_all, lab_all, comps_all) in cases.items():
        new = base.condition_on_feedback(x_new, idx, lab, comps)
        cat = lambda a, b: a if b is None else torch.cat([a, torch.as_tensor(b)])  # noqa: E731
        fresh = _model(X_all, cat(torch.arange(10), idx_all), cat(labels[:10], lab_all), cat(pairs[:9], comps_all))
        _assert_same_posterior(new, fresh, Xt)
        assert new._parent is None  # released once solved
    empty = _model(torch.zeros(0, 2, dtype=D), None, None, None)
    first = empty.condition_on_feedback(X[:2], [0, 1], labels[:2], [[1, 0]])
    _assert_same_posterior(first, _model(X[:2], [0, 1], labels[:2], [[1, 0]]), Xt)


def test_update_after_a_hyperparameter_change_solves_afresh():
    X, labels, pairs = _sequential_data(12, d=2)
    model = _model(X[:11], torch.arange(11), labels[:11], pairs[:10])
    new = model.condition_on_feedback(X[11:], [11], labels[11:], pairs[10:])
    new.ordinal_likelihood.noise = 0.2  # the parent's factors no longer apply
    fresh = _model(X, torch.arange(12), labels, pairs)
    fresh.ordinal_likelihood.noise = 0.2
    _assert_same_posterior(new, fresh, torch.rand(5, 2, dtype=D))
    # an input transform that learns its bounds from the data changes the old inputs too
    from botorch.models.transforms.input import Normalize

    scaled = _model(3 * X[:11], torch.arange(11), labels[:11], pairs[:10], input_transform=Normalize(d=2))
    new = scaled.condition_on_feedback(3 * X[11:] + 1, [11], labels[11:], pairs[10:])
    fresh = _model(torch.cat([3 * X[:11], 3 * X[11:] + 1]), torch.arange(12), labels, pairs, input_transform=Normalize(d=2))
    _assert_same_posterior(new, fresh, torch.rand(5, 2, dtype=D))


def test_float32_updates_equal_fresh_float32_solves():
    X, labels, pairs = _sequential_data(150)
    model = _model32(X[:140], torch.arange(140), labels[:140], pairs[:139])
    for n in range(140, 150):
        model = model.condition_on_feedback(X[n : n + 1].float(), [n], labels[n : n + 1], pairs[n - 1 : n])
    fresh = _model32(X, torch.arange(150), labels, pairs)
    assert model.laplace_state().result.converged
    Xt = torch.rand(8, 3)
    for x, y in zip(model.predict(Xt), fresh.predict(Xt)):
        torch.testing.assert_close(x, y, atol=5e-3, rtol=0)  # the float32 Newton tolerance is 1e-3


def test_condition_on_feedback_copies_hyperparameters_and_shares_priors_and_constraints():
    X, labels, pairs = _sequential_data(8, d=2)
    model = _model(X[:7], torch.arange(7), labels[:7], pairs[:6])
    new = model.condition_on_feedback(X[7:], [7], labels[7:])
    assert new.ordinal_likelihood is not model.ordinal_likelihood
    assert new.covar_module.base_kernel.raw_lengthscale is not model.covar_module.base_kernel.raw_lengthscale
    assert new.ordinal_likelihood.noise_prior is model.ordinal_likelihood.noise_prior
    assert new.ordinal_likelihood.raw_noise_constraint is model.ordinal_likelihood.raw_noise_constraint
    with torch.no_grad():
        new.covar_module.base_kernel.raw_lengthscale.add_(1.0)
    assert not torch.equal(new.covar_module.base_kernel.lengthscale, model.covar_module.base_kernel.lengthscale)


def test_the_models_literal_defaults_are_the_librarys():
    """The model writes its defaults out (as BoTorch does); they must equal presets.DEFAULT."""
    import inspect

    from roial_torch.models import ordinal_preference_gp as gp
    from roial_torch.presets import DEFAULT

    assert gp.DEFAULT_THRESHOLDS == DEFAULT.thresholds
    assert (gp.DEFAULT_ORDINAL_NOISE, gp.DEFAULT_PREFERENCE_NOISE) == (DEFAULT.ordinal_noise, DEFAULT.preference_noise)
    assert (gp.DEFAULT_LENGTHSCALE, gp.DEFAULT_OUTPUTSCALE) == (DEFAULT.lengthscales, DEFAULT.outputscale)
    assert gp.DEFAULT_UTILITY_NOISE == DEFAULT.utility_noise
    assert inspect.signature(gp.OrdinalPreferenceGP).parameters["utility_noise"].default == DEFAULT.utility_noise
    model = gp.OrdinalPreferenceGP(torch.rand(3, 2, dtype=torch.float64), torch.tensor([0]), torch.tensor([1]))
    assert model.ordinal_likelihood.thresholds.tolist() == pytest.approx(DEFAULT.thresholds)
    assert model.ordinal_likelihood.noise.item() == pytest.approx(DEFAULT.ordinal_noise)
    assert model.preference_likelihood.noise.item() == pytest.approx(DEFAULT.preference_noise)
    assert model.utility_noise.item() == pytest.approx(DEFAULT.utility_noise)
    kernel = model.covar_module
    assert kernel.base_kernel.lengthscale.reshape(-1).tolist() == pytest.approx([DEFAULT.lengthscales] * 2)
    assert kernel.outputscale.item() == pytest.approx(DEFAULT.outputscale)


def test_hyperparameter_sites_name_every_hyperparameter_its_raw_parameter_and_its_prior():
    from roial_torch.models import hyperparameter_sites
    from roial_torch.vocabulary import HYPERPARAMETERS

    model = OrdinalPreferenceGP(torch.rand(4, 2, dtype=D), [0, 1], [0, 3], [[1, 0]])
    sites = hyperparameter_sites(model)
    assert tuple(sites) == HYPERPARAMETERS
    for name, site in sites.items():
        if name == "population_share":  # a population's kernel only (tests/population)
            assert not hasattr(site.module, site.raw)
            continue
        assert isinstance(getattr(site.module, site.raw), torch.nn.Parameter), name
        assert site.prior in site.module._priors, name
    # the same parameter objects as the model's own attributes
    assert sites["ordinal_noise"].module.raw_noise is model.ordinal_likelihood.raw_noise
    assert sites["lengthscales"].module.raw_lengthscale is model.covar_module.base_kernel.raw_lengthscale


def test_botorch_conditioning_and_subsetting_point_to_what_works():
    from botorch.models.transforms.outcome import Standardize

    X = torch.rand(4, 2, dtype=torch.float64)
    model = OrdinalPreferenceGP(X, [0, 1], [0, 3], [[2, 3]])
    with pytest.raises(NotImplementedError, match=r"real-valued observations Y.*ordinal labels and pairwise preferences.*condition_on_feedback\("):
        model.condition_on_observations(torch.rand(1, 2, dtype=torch.float64), torch.rand(1, 1, dtype=torch.float64))
    with pytest.raises(NotImplementedError, match=r"one output.*num_outputs = 1.*\[0\].*condition_on_feedback"):
        model.subset_output([0])
    for transform in (Standardize(m=1), "standardize"):
        with pytest.raises(TypeError, match="no outcome_transform.*ordinal labels.*fix the utility.s location and scale"):
            OrdinalPreferenceGP(X, [0, 1], [0, 3], outcome_transform=transform)
    # what the messages point to works, and None (BoTorch's "no transform") is accepted
    plain = OrdinalPreferenceGP(X, [0, 1], [0, 3], [[2, 3]], outcome_transform=None)
    new = plain.condition_on_feedback(torch.rand(1, 2, dtype=torch.float64), [4], [2])
    refit = OrdinalPreferenceGP(torch.cat([X, new.datapoints[4:]]), [0, 1, 4], [0, 3, 2], [[2, 3]])
    Xt = torch.rand(3, 2, dtype=torch.float64)
    torch.testing.assert_close(new.predict(Xt)[0], refit.predict(Xt)[0], rtol=0, atol=1e-8)


# ---------------------------------------------------------------------------- a prior mean
class _LinearMean(torch.nn.Module):
    """``m(x) = w . x + c`` (a gpytorch-style mean: ``... x d -> ...``), learnable ``c``."""

    def __init__(self, w, c):
        super().__init__()
        self.register_buffer("w", torch.as_tensor(w, dtype=D))
        self.c = torch.nn.Parameter(torch.tensor(float(c), dtype=D))

    def forward(self, x):
        return x @ self.w.to(x) + self.c.to(x)


def test_a_constant_prior_mean_is_a_shift_of_every_threshold():
    # P(y | c + r; b) = P(y | r; b - c) and preferences see differences only: the model with
    # prior mean c is the zero-mean model with thresholds b - c, its utilities shifted by c.
    from gpytorch.means import ConstantMean

    X, idx, labels, pairs = _data()
    c = 0.3
    mean = ConstantMean().to(D)
    mean.constant.data.fill_(c)
    shifted = _model(X, idx, labels, pairs, mean_module=mean)
    plain = _model(X, idx, labels, pairs)
    plain.ordinal_likelihood.thresholds = shifted.ordinal_likelihood.thresholds.detach() - c
    torch.testing.assert_close(shifted.utility, plain.utility + c, atol=1e-8, rtol=0)
    Xt = torch.rand(7, 2, dtype=D)
    (m1, v1), (m0, v0) = shifted.predict(Xt), plain.predict(Xt)
    torch.testing.assert_close(m1, m0 + c, atol=1e-8, rtol=0)
    torch.testing.assert_close(v1, v0, atol=1e-10, rtol=0)
    (r1, c1), (r0, c0) = shifted.predict_with_reference(Xt, Xt[0]), plain.predict_with_reference(Xt, Xt[0])
    torch.testing.assert_close(r1, r0 + c, atol=1e-8, rtol=0)
    torch.testing.assert_close(c1, c0, atol=1e-10, rtol=0)
    from roial_torch.mlls import LaplaceMarginalLogLikelihood

    e1 = LaplaceMarginalLogLikelihood(shifted).log_evidence()
    e0 = LaplaceMarginalLogLikelihood(plain).log_evidence()
    torch.testing.assert_close(e1, e0, atol=1e-8, rtol=0)
    shifted.train()
    torch.testing.assert_close(shifted(Xt).mean, torch.full((7,), c, dtype=D))  # the prior in train mode


def test_a_prior_mean_map_equals_independent_optimisation_and_updates_equal_fresh_solves():
    X, labels, pairs = _sequential_data(14, d=2)
    mean = _LinearMean([0.8, -0.5], 0.1)
    model = _model(X, torch.arange(14), labels, pairs[:13], mean_module=mean)
    with torch.no_grad():
        K, m = model.prior_covariance(), model.prior_mean()
    K_inv = torch.linalg.inv(K)
    # the independent objective in the deviation r = f - m
    plain = _model(X, torch.arange(14), labels, pairs[:13])

    def fun(x):
        r = torch.tensor(x, dtype=D, requires_grad=True)
        f = m + r
        val = 0.5 * r @ K_inv @ r - plain.ordinal_likelihood.log_likelihood(f, labels).sum() \
            - plain.preference_likelihood.log_likelihood(f[pairs[:13, 0]] - f[pairs[:13, 1]]).sum()
        (g,) = torch.autograd.grad(val, r)
        return val.item(), g.numpy()

    res = minimize(fun, np.zeros(14), jac=True, method="L-BFGS-B", options={"gtol": 1e-12, "ftol": 1e-15})
    torch.testing.assert_close(model.utility, m + torch.tensor(res.x, dtype=D), atol=1e-5, rtol=0)
    base = _model(X[:10], torch.arange(10), labels[:10], pairs[:9], mean_module=_LinearMean([0.8, -0.5], 0.1))
    new = base.condition_on_feedback(X[10:], torch.arange(10, 14), labels[10:], pairs[9:13])
    _assert_same_posterior(new, model, torch.rand(6, 2, dtype=D))


def test_evidence_gradient_through_a_prior_mean_matches_finite_differences():
    from roial_torch.mlls import LaplaceMarginalLogLikelihood

    X, labels, pairs = _sequential_data(12, d=2)
    mean = _LinearMean([0.8, -0.5], 0.1)
    model = _model(X, torch.arange(12), labels, pairs, mean_module=mean)
    mll = LaplaceMarginalLogLikelihood(model)
    (grad,) = torch.autograd.grad(mll.log_evidence(), mean.c)
    h, values = 1e-5, []
    for step in (h, -h):
        with torch.no_grad():
            mean.c += step
            values.append(mll.log_evidence().item())
            mean.c -= step
    torch.testing.assert_close(grad.item(), (values[0] - values[1]) / (2 * h), atol=1e-6, rtol=1e-5)


def test_a_model_without_datapoints_has_the_priors_gradients_in_x():
    """Before any answer (a population-informed participant's first trial is optimised on the
    prior), the posterior is the prior, and so are its gradients in ``X``: finite, and those of the
    prior mean and kernel evaluated directly (GPyTorch's distance to no points would give NaN)."""
    from gpytorch.kernels import LinearKernel

    from roial_torch.models.fully_bayesian import members

    kernel = (ScaleKernel(RBFKernel(ard_num_dims=2)) + LinearKernel()).to(D)  # a variance that depends on x
    empty = _model(torch.zeros(0, 2, dtype=D), None, None, None, mean_module=_LinearMean([0.8, -0.5], 0.1),
                   covar_module=kernel)
    X = torch.rand(5, 2, dtype=D, generator=torch.Generator().manual_seed(3))

    def grad(fn):
        x = X.clone().requires_grad_(True)
        (g,) = torch.autograd.grad(fn(x).sum(), x)
        return g

    want_mean = grad(lambda x: empty.mean_module(x))
    want_var = grad(lambda x: empty.covar_module(x, diag=True))
    torch.testing.assert_close(grad(lambda x: empty.predict(x)[0]), want_mean)
    torch.testing.assert_close(grad(lambda x: empty.predict(x)[1]), want_var)
    torch.testing.assert_close(grad(lambda x: empty.posterior(x.unsqueeze(-2)).mean), want_mean)
    torch.testing.assert_close(grad(lambda x: empty.posterior(x.unsqueeze(-2)).variance), want_var)
    R = torch.rand(3, 2, dtype=D, generator=torch.Generator().manual_seed(4))
    want_cross = grad(lambda x: empty.covar_module(x, R).to_dense())
    torch.testing.assert_close(grad(lambda x: members(empty).cross_covariance(x, R)), want_cross)
    assert bool(torch.isfinite(want_var).all()) and bool((want_var != 0).any())
