"""Parameter importances against closed forms, and posterior samples against the posterior."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from botorch.models.deterministic import GenericDeterministicModel

from roial_torch.analysis import (
    DEFAULT_HYPERPARAMETER_SAMPLES,
    permutation_importance,
    posterior_samples,
    sobol_indices,
    with_hyperparameters,
)
from roial_torch.likelihoods.ordinal import noiseless_labels
from roial_torch.loop import ROIAL, RefitPolicy
from roial_torch.mlls.hyperparameter_posterior import sample_hyperparameters
from roial_torch.models import OrdinalPreferenceGP, load_hyperparameter_samples
from roial_torch.simulation import SimulatedUser
from roial_torch.simulation.landscapes import Landscape
from roial_torch.spaces import BoxSpace, FiniteSpace, Parameter, unit_grid

D = torch.float64


def _deterministic(f):
    return GenericDeterministicModel(lambda X: f(X).unsqueeze(-1), num_outputs=1)


def test_posterior_samples_have_the_laplace_posteriors_mean_and_covariance():
    g = torch.Generator().manual_seed(0)
    X = torch.rand(6, 2, generator=g, dtype=D)
    model = OrdinalPreferenceGP(X, ordinal_indices=[0, 1, 2, 3, 4], ordinal_labels=[0, 2, 4, 1, 3],
                                comparisons=[[2, 0], [5, 3]])
    T = torch.cat([torch.rand(4, 2, generator=g, dtype=D), X[:2]])  # new points and two datapoints
    with torch.no_grad():
        post = model.posterior(T.unsqueeze(0)).distribution
    S = 40_000
    f = posterior_samples(model, T, S, generator=torch.Generator().manual_seed(1))
    cov = torch.cov(f.T)
    sd = post.covariance_matrix[0].diagonal().sqrt()
    # Monte Carlo tolerances: 5 standard errors of a mean and of a covariance estimate
    torch.testing.assert_close(f.mean(0), post.mean[0], atol=float(5 * sd.max() / S**0.5), rtol=0)
    outer = sd.unsqueeze(0) * sd.unsqueeze(1)
    assert bool(((cov - post.covariance_matrix[0]).abs() <= 5 * outer * (2 / S) ** 0.5 + 1e-12).all())


def test_one_parameter_landscape_gets_all_the_importance_exactly():
    space = unit_grid(3, 6)
    model = _deterministic(lambda U: torch.sin(3 * U[..., 0]))
    b = torch.tensor([-0.5, 0.0, 0.5], dtype=D)
    perm = permutation_importance(model, space, thresholds=b, num_samples=3)
    assert perm.value[0] > 0.3 and perm.value[1:].abs().max() == 0
    assert perm.samples.shape == (3, 3) and (perm.samples[:, 1:] == 0).all()
    sob = sobol_indices(model, space)
    torch.testing.assert_close(sob.value, torch.tensor([1.0, 0.0, 0.0], dtype=D), atol=1e-12, rtol=0)
    torch.testing.assert_close(sob.total, torch.tensor([1.0, 0.0, 0.0], dtype=D), atol=1e-12, rtol=0)


def _additive(U):
    return 2 * U[..., 0] + torch.sin(4 * U[..., 1]) + 0.3 * U[..., 2] ** 2


def test_sobol_indices_of_an_additive_landscape_equal_the_hand_computed_variances():
    space = unit_grid(3, 7)
    v = torch.linspace(0, 1, 7, dtype=D)
    parts = torch.stack([(2 * v).var(unbiased=False), torch.sin(4 * v).var(unbiased=False),
                         (0.3 * v**2).var(unbiased=False)])
    expected = parts / parts.sum()
    sob = sobol_indices(_deterministic(_additive), space)
    torch.testing.assert_close(sob.value, expected, atol=1e-12, rtol=0)
    torch.testing.assert_close(sob.total, expected, atol=1e-12, rtol=0)  # no interactions
    # On a box, the Monte Carlo estimators approach the continuous values.
    box = BoxSpace([Parameter(n, 0.0, 1.0) for n in ("a", "b", "c")])
    w = torch.linspace(0, 1, 200_001, dtype=D)
    cont = torch.stack([(2 * w).var(), torch.sin(4 * w).var(), (0.3 * w**2).var()])
    mc = sobol_indices(_deterministic(_additive), box, num_points=40_000, seed=2)
    torch.testing.assert_close(mc.value, cont / cont.sum(), atol=0.03, rtol=0)
    torch.testing.assert_close(mc.total, cont / cont.sum(), atol=0.03, rtol=0)
    perm = permutation_importance(_deterministic(_additive), space, thresholds=torch.tensor([0.5, 1.0, 1.5, 2.0]))
    assert perm.ranking() == sob.ranking() == ["x1", "x2", "x3"]


class FirstParameterOnly(Landscape):
    dim = 3

    def forward(self, X):
        return torch.sin(2 * math.pi * X[..., 0])


def test_a_learned_landscape_that_depends_on_one_parameter():
    space = unit_grid(3, 8)
    user = SimulatedUser(FirstParameterOnly(), space=space, seed=0)
    # learning the lengthscales (ARD) is how the model finds that x2 and x3 do not matter
    loop = ROIAL(space, seed=0, lengthscales=0.25, roi_lambda=None, acquisition="random",
                 refit=RefitPolicy(every=20, learn=("lengthscales",)))
    previous = None
    for _ in range(60):
        x = loop.suggest().as_tensor()
        label, pref = user.answer(x, previous)
        loop.observe(x, ordinal=label, preference=pref)
        previous = x
    perm = permutation_importance(loop, num_samples=16, max_actions=256, num_permutations=2)
    sob = sobol_indices(loop, num_samples=16)
    assert perm.value[0] / perm.value.sum() > 0.8 and sob.value[0] > 0.8 and sob.total[0] > 0.8
    assert perm.ranking()[0] == sob.ranking()[0] == "x1"
    lo, hi = perm.interval(0.9)
    assert bool((lo <= hi).all()) and float(lo[0]) > float(hi[1:].max())
    assert sob.samples.shape == (16, 3) and bool(torch.isfinite(sob.samples).all())


def test_bad_sources_are_refused():
    with pytest.raises(ValueError, match="needs the space"):
        sobol_indices(_deterministic(_additive))
    with pytest.raises(TypeError, match="cannot analyse"):
        sobol_indices(object(), unit_grid(1, 3))
    with pytest.raises(ValueError, match="no data yet"):
        permutation_importance(ROIAL(unit_grid(2, 4)))


def test_a_simulated_users_truth_and_default_sizes_with_samples():
    space = unit_grid(4, 5)
    user = SimulatedUser(FirstParameterOnly4(), space=space, seed=0)
    truth = permutation_importance(user, num_samples=2)
    assert truth.value[0] > 0 and truth.value[1:].abs().max() == 0 and torch.equal(truth.samples[0], truth.value)
    sob = sobol_indices(user)
    torch.testing.assert_close(sob.value, torch.tensor([1.0, 0, 0, 0], dtype=D), atol=1e-12, rtol=0)
    # with posterior samples the default number of actions fits one joint sample
    loop = ROIAL(space, seed=0, acquisition="random", roi_lambda=None)
    previous = None
    for _ in range(12):
        x = loop.suggest().as_tensor()
        label, pref = user.answer(x, previous)
        loop.observe(x, ordinal=label, preference=pref)
        previous = x
    imp = permutation_importance(loop, num_samples=4)
    assert imp.samples.shape == (4, 4) and bool(torch.isfinite(imp.samples).all())


class FirstParameterOnly4(Landscape):
    dim = 4

    def forward(self, X):
        return torch.sin(2 * math.pi * X[..., 0])


def _small_model(seed=0, n=10, d=2):
    g = torch.Generator().manual_seed(seed)
    X = torch.rand(n, d, generator=g, dtype=D)
    labels = torch.randint(0, 5, (n - 2,), generator=g)
    return OrdinalPreferenceGP(X, ordinal_indices=torch.arange(n - 2), ordinal_labels=labels,
                               comparisons=[[1, 0], [3, 2], [n - 1, n - 3]])


def _members(model, **values):
    """A fully Bayesian model of ``model`` with one member per row of the given hyperparameters."""
    return load_hyperparameter_samples(model, {k: torch.as_tensor(v, dtype=D) for k, v in values.items()})


def _singles(model, **values):
    """The same members built alone, as single models (the independent reference)."""
    from roial_torch.models.fully_bayesian import set_hyperparameters

    K = len(next(iter(values.values())))
    out = []
    for k in range(K):
        single = model._copy()
        set_hyperparameters(single, {name: torch.as_tensor(v, dtype=D)[k] for name, v in values.items()})
        out.append(single.eval())
    return out


def test_one_member_fully_bayesian_analyses_equal_the_single_models_exactly():
    model = _small_model()
    fb = _members(model, ordinal_noise=[[model.ordinal_likelihood.noise.item()]])
    space = unit_grid(2, 6)
    for kw in ({}, {"num_permutations": 2}):
        a = permutation_importance(model, space, num_samples=6, seed=3, hyperparameters="fixed", **kw)
        b = permutation_importance(fb, space, num_samples=6, seed=3, **kw)
        assert torch.equal(a.value, b.value) and torch.equal(a.samples, b.samples)
    a = sobol_indices(model, space, num_samples=5, seed=1, hyperparameters="fixed")
    b = sobol_indices(fb, space, num_samples=5, seed=1)
    assert torch.equal(a.value, b.value) and torch.equal(a.total_samples, b.total_samples)


def test_fully_bayesian_samples_have_the_mixtures_mean_and_covariance():
    model = _small_model(1)
    values = dict(lengthscales=[[0.1, 0.3], [0.6, 0.2], [0.3, 1.5]], ordinal_noise=[[0.05], [0.1], [0.3]])
    fb = _members(model, **values)
    T = torch.rand(4, 2, generator=torch.Generator().manual_seed(5), dtype=D)
    S = 30_000
    f = posterior_samples(fb, T, S, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        means, variances = [], []
        for m in _singles(model, **values):
            p = m.posterior(T.unsqueeze(0)).distribution
            means.append(p.mean[0])
            variances.append(p.covariance_matrix[0])
    mu = torch.stack(means).mean(0)
    cov = sum(c + torch.outer(m, m) for c, m in zip(variances, means)) / len(means) - torch.outer(mu, mu)
    # Monte Carlo tolerance: 5 standard errors, estimated from the samples themselves
    se_mean = f.std(0) / S**0.5
    assert bool(((f.mean(0) - mu).abs() <= 5 * se_mean).all())
    c = f - f.mean(0)
    prods = c.unsqueeze(-1) * c.unsqueeze(-2)
    se_cov = prods.std(0) / S**0.5
    assert bool(((prods.mean(0) - cov).abs() <= 5 * se_cov + 1e-12).all())
    # the mixture differs from each member: the test could tell them apart
    assert all(float((cov - v).abs().max()) > 10 * float(se_cov.max()) for v in variances)


def test_each_sample_is_labelled_with_its_own_members_thresholds():
    model = _small_model(2)
    fb = _members(model, threshold_gaps=[[0.01, 0.01, 0.01], [0.3, 0.6, 0.9]])
    singles = _singles(model, threshold_gaps=[[0.01, 0.01, 0.01], [0.3, 0.6, 0.9]])
    space = unit_grid(2, 5)
    S, P = 6, 2
    imp = permutation_importance(fb, space, num_samples=S, num_permutations=P, seed=4)
    # independent computation: the same design and draws, each member's labels by its thresholds
    g = torch.Generator().manual_seed(4)
    X = space.candidates().to(D)
    N = X.shape[0]
    perms = [[torch.randperm(N, generator=g) for _ in range(P)] for _ in range(2)]
    blocks = [X]
    for j in range(2):
        for p in perms[j]:
            Y = X.clone()
            Y[:, j] = X[p, j]
            blocks.append(Y)
    f = posterior_samples(fb, space.normalize(torch.cat(blocks)).to(D), S, generator=g)
    expected, wrong = [], []
    for s in range(S):
        for b, out in ((singles[s // 3].ordinal_likelihood.thresholds, expected),
                       (singles[0].ordinal_likelihood.thresholds, wrong)):
            y = noiseless_labels(f[s], b)
            rest = y[N:].reshape(2, P, N)
            out.append((rest - y[:N]).abs().double().mean((-1, -2)))
    torch.testing.assert_close(imp.samples, torch.stack(expected), atol=0, rtol=0)
    assert not torch.equal(imp.samples, torch.stack(wrong))
    # the point value: the mixture's mean under the members' mean thresholds
    with torch.no_grad():
        mean = fb.predict(space.normalize(torch.cat(blocks)).to(D))[0]
    b = torch.stack([m.ordinal_likelihood.thresholds for m in singles]).mean(0)
    y = noiseless_labels(mean, b)
    of_mean = (y[N:].reshape(2, P, N) - y[:N]).abs().double().mean((-1, -2))
    torch.testing.assert_close(imp.of_posterior_mean, of_mean)
    # the value: the samples' posterior median
    torch.testing.assert_close(imp.value, torch.from_numpy(np.quantile(torch.stack(expected).numpy(), 0.5, axis=0)))


def test_hyperparameters_posterior_analyses_the_mixture_of_laplace_samples():
    model = _small_model(3)
    space = unit_grid(2, 5)
    fb = load_hyperparameter_samples(model, sample_hyperparameters(model, 2, generator=7))
    a = sobol_indices(model, space, num_samples=4, hyperparameters=2, seed=7)
    b = sobol_indices(fb, space, num_samples=4, seed=7)
    assert torch.equal(a.value, b.value) and torch.equal(a.samples, b.samples)
    assert with_hyperparameters(model, "posterior").num_mcmc_samples == DEFAULT_HYPERPARAMETER_SAMPLES
    assert with_hyperparameters(model, "fixed") is model and with_hyperparameters(fb, 3) is fb
    with pytest.raises(ValueError, match="'fixed', 'posterior' or an integer"):
        permutation_importance(model, space, hyperparameters="map")
    other = _deterministic(_additive)  # no hyperparameter posterior: analysed as it is
    assert with_hyperparameters(other, "posterior") is other


def test_sobol_samples_on_a_large_finite_space_fit_one_joint_sample():
    g = torch.Generator().manual_seed(0)
    space = FiniteSpace(torch.rand(5000, 3, generator=g, dtype=D), names=["a", "b", "c"])
    model = _small_model(4, d=3)
    sob = sobol_indices(model, space, num_samples=32, hyperparameters="fixed")
    assert sob.samples.shape == sob.total_samples.shape == (32, 3)
    assert bool(torch.isfinite(sob.samples).all() and torch.isfinite(sob.total_samples).all())
    # a grid beyond one joint sample: the Monte Carlo design over its axis values
    big = unit_grid(3, 17)
    mc = sobol_indices(_deterministic(_additive), big, num_points=40_000, seed=1)
    exact = sobol_indices(_deterministic(_additive), big)
    assert sobol_indices(model, big, num_samples=4, hyperparameters="fixed").samples.shape == (4, 3)
    torch.testing.assert_close(mc.total, exact.total, atol=0.03, rtol=0)



def test_the_default_integrates_the_hyperparameters_only_when_samples_are_drawn():
    model = _small_model(3)
    space = unit_grid(2, 5)
    # no samples: the point value of the model as it is (no hyperparameter sampling)
    for analyse in (permutation_importance, sobol_indices):
        assert torch.equal(analyse(model, space, seed=2).value,
                           analyse(model, space, seed=2, hyperparameters="fixed").value)
    # samples: the mixture of the default number of hyperparameter samples
    a = sobol_indices(model, space, num_samples=4, seed=7)
    b = sobol_indices(model, space, num_samples=4, seed=7, hyperparameters="posterior")
    c = sobol_indices(model, space, num_samples=4, seed=7, hyperparameters="fixed")
    assert torch.equal(a.samples, b.samples) and not torch.equal(a.samples, c.samples)


def _loop_after(space, user, trials, seed=0):
    loop = ROIAL(space, seed=seed, acquisition="random", roi_lambda=None)
    previous = None
    for _ in range(trials):
        x = loop.suggest().as_tensor()
        label, pref = user.answer(x, previous)
        loop.observe(x, ordinal=label, preference=pref)
        previous = x
    return loop


def test_an_importances_value_lies_within_its_own_interval_and_the_mean_functions_is_kept_apart():
    space = unit_grid(3, 6)
    user = SimulatedUser(FirstParameterOnly3(), space=space, seed=1)
    loop = _loop_after(space, user, 14)
    outside = 0
    for analyse, kw in ((permutation_importance, {"num_permutations": 2}), (sobol_indices, {})):
        imp = analyse(loop, num_samples=24, hyperparameters=2, seed=5, **kw)
        assert imp.summary == "posterior median"
        for values, samples in ((imp.value, imp.samples), (imp.total, imp.total_samples)):
            if values is None:
                continue
            median = torch.from_numpy(np.median(samples.numpy(), axis=0))  # an independent median
            torch.testing.assert_close(values, median, rtol=0, atol=1e-12)
            for level in (0.5, 0.9):
                q = np.quantile(samples.numpy(), [(1 - level) / 2, (1 + level) / 2], axis=0)
                assert bool(((values.numpy() >= q[0]) & (values.numpy() <= q[1])).all()), (analyse, level)
        lo, hi = imp.interval(0.9)
        assert bool(((imp.value >= lo) & (imp.value <= hi)).all())
        outside += int(((imp.of_posterior_mean < lo) | (imp.of_posterior_mean > hi)).sum())
        # the posterior mean's importance is what the same analysis gives without samples
        point = analyse(loop, num_samples=0, hyperparameters=2, seed=5, **kw)
        assert point.summary == "posterior mean function" and torch.equal(point.value, point.of_posterior_mean)
        if analyse is sobol_indices:  # the same design on a grid: the same mean function's indices
            torch.testing.assert_close(imp.of_posterior_mean, point.value, rtol=0, atol=1e-12)
            torch.testing.assert_close(imp.total_of_posterior_mean, point.total, rtol=0, atol=1e-12)
    assert outside > 0  # the case the value had: the mean function's importance outside the interval


class FirstParameterOnly3(Landscape):
    dim = 3

    def forward(self, X):
        return torch.sin(2 * math.pi * X[..., 0])


def test_an_importance_records_whether_it_integrated_the_hyperparameter_posterior():
    model = _small_model(3)
    space = unit_grid(2, 5)
    fb = _members(model, ordinal_noise=[[0.05], [0.1], [0.3]])
    for analyse in (permutation_importance, sobol_indices):
        cases = (
            (dict(num_samples=3), DEFAULT_HYPERPARAMETER_SAMPLES),  # the default with samples
            (dict(num_samples=3, hyperparameters=2), 2),
            (dict(num_samples=3, hyperparameters="fixed"), 0),
            (dict(), 0),  # the default without samples: the model as it is
            (dict(hyperparameters="posterior"), DEFAULT_HYPERPARAMETER_SAMPLES),
        )
        for kw, K in cases:
            imp = analyse(model, space, seed=1, **kw)
            assert imp.hyperparameter_samples == K and imp.integrates_hyperparameters == (K > 0), (analyse, kw)
        imp = analyse(fb, space, num_samples=3, seed=1)
        assert imp.hyperparameter_samples == 3 and imp.integrates_hyperparameters
        truth = analyse(SimulatedUser(FirstParameterOnly4(), space=unit_grid(4, 3), seed=0))
        assert truth.hyperparameter_samples == 0 and not truth.integrates_hyperparameters


def test_a_simulated_user_without_a_space_is_analysed_on_the_unit_cube_of_its_utility():
    user = SimulatedUser(FirstParameterOnly3(), seed=0, reference_points=torch.rand(500, 3, dtype=D))
    assert user.space is None
    perm = permutation_importance(user, seed=2)
    assert perm.names == ("x1", "x2", "x3")
    cube = BoxSpace([Parameter(f"x{k}", 0.0, 1.0) for k in (1, 2, 3)])
    assert torch.equal(perm.value, permutation_importance(user, cube, seed=2).value)
    assert perm.value[0] > 0.5 and perm.value[1:].abs().max() == 0
    sob = sobol_indices(user, num_points=20_000, seed=2)
    # only x1 matters: S_1 = T_1 = 1, the others 0 (Monte Carlo error of the Saltelli/Jansen estimators)
    torch.testing.assert_close(sob.total, torch.tensor([1.0, 0, 0], dtype=D), atol=0.05, rtol=0)
    torch.testing.assert_close(sob.value, torch.tensor([1.0, 0, 0], dtype=D), atol=0.05, rtol=0)

    class NoDim:
        def __call__(self, X):
            return X[..., 0]

    with pytest.raises(ValueError, match="without a space, whose utility has no dim, needs the space"):
        permutation_importance(SimulatedUser(NoDim(), thresholds=[0.2, 0.5], num_categories=3))


# ---------------------------------------------------------------------- many participants
def test_a_gaussian_components_samples_have_its_mean_and_covariance():
    from roial_torch.analysis import GaussianComponent

    g = torch.Generator().manual_seed(3)
    A = torch.rand(5, 5, generator=g, dtype=D)
    cov, mean = A @ A.T + 0.1 * torch.eye(5, dtype=D), torch.randn(5, generator=g, dtype=D)
    component = GaussianComponent(lambda U, full_covariance=False: (mean, cov if full_covariance else cov.diagonal()))
    f = posterior_samples(component, torch.rand(5, 1, dtype=D), 20_000, generator=g)
    torch.testing.assert_close(f.mean(0), mean, atol=0.05, rtol=0)
    torch.testing.assert_close(torch.cov(f.T), cov, atol=0.06, rtol=0.03)


def _population_of(users, space, trials, *, fitted=True, seed=0):
    """The population of ``users`` who each answered ``trials`` random trials: fitted, or built
    with every share 0 (``fitted=False``)."""
    from roial_torch.population import Population
    from roial_torch.simulation.runner import run_trials

    loops = []
    for k, user in enumerate(users):
        loop = ROIAL(space, seed=seed + k, hyperparameters="fixed", acquisition="random")
        for _ in run_trials(loop, user, trials):
            pass
        loops.append(loop)
    return Population.fit(loops, progress=False, max_iterations=100) if fitted else Population.build(loops, shares=0.0)


def test_a_deviation_of_a_participant_who_shares_nothing_is_the_single_models_posterior():
    # the single-participant case: one participant with share 0, whose deviation is the utility
    # the single model learns with the personal kernel and their likelihoods
    from roial_torch.analysis import pooled_sobol_indices

    space = unit_grid(2, 7)
    user = SimulatedUser(_Additive(), space=space, seed=1, reference_points=space.candidates())
    population = _population_of([user], space, 12, fitted=False)
    pm = population.model
    single = OrdinalPreferenceGP(
        pm.datapoints[:, :-1], pm.ordinal_indices, pm.ordinal_labels, pm.comparisons,
        ordinal_likelihood=pm.participant_ordinal.participant(0),
        preference_likelihood=pm.participant_preference.participant(0),
        covar_module=pm.covar_module.personal_kernel, utility_noise=pm.utility_noise.item())
    pooled = pooled_sobol_indices(population, num_samples=400, seed=1)
    alone = sobol_indices(single, space, num_samples=400, hyperparameters="fixed", seed=2)
    mine = pooled.personal[population.names[0]]
    torch.testing.assert_close(mine.of_posterior_mean, alone.of_posterior_mean, atol=1e-8, rtol=0)
    torch.testing.assert_close(mine.total_of_posterior_mean, alone.total_of_posterior_mean, atol=1e-8, rtol=0)
    # the same posterior sampled two ways (dense joint samples, Matheron's rule): the same distribution
    torch.testing.assert_close(mine.total_samples.mean(0), alone.total_samples.mean(0), atol=0.03, rtol=0)
    assert pooled.shares[population.names[0]] == 0.0


class _Additive(Landscape):
    dim = 2

    def forward(self, X):
        return torch.sin(4 * X[..., 0]) + 0.5 * X[..., 1]


def test_pooled_importances_separate_a_shared_parameter_from_a_personal_one():
    # the acceptance of docs/population.md in small: everyone's shared landscape depends on x1
    # only, each one's own deviation on x2 only; the 90% intervals separate the two
    from roial_torch.analysis import pooled_permutation_importance, pooled_sobol_indices
    from roial_torch.simulation import GPPriorLandscape
    from roial_torch.simulation.population import MixedLandscape

    space = unit_grid(2, 10)
    shared = GPPriorLandscape(2, lengthscale=[0.25, 1e3], seed=1)
    users = [SimulatedUser(MixedLandscape(shared, GPPriorLandscape(2, lengthscale=[1e3, 0.25], seed=10 + k), 0.6),
                           space=space, seed=k, reference_points=space.candidates()) for k in range(5)]
    population = _population_of(users, space, 20)
    sobol = pooled_sobol_indices(population, num_samples=128)
    lo, hi = sobol.shared.total_samples.quantile(torch.tensor([0.05, 0.95], dtype=D), dim=0)
    assert lo[0] > hi[1]  # x1 matters to everyone, x2 does not
    for name, imp in sobol.personal.items():
        lo, hi = imp.total_samples.quantile(torch.tensor([0.05, 0.95], dtype=D), dim=0)
        assert lo[1] > hi[0], name  # x2 matters to each one, x1 less
    rows = sobol.rows()
    assert len(rows) == 2 * 6 and rows[0]["component"] == "shared" and rows[0]["lower"] <= rows[0]["value"]
    perm = pooled_permutation_importance(population, num_samples=64, participants=[0, 1])
    lo, hi = perm.shared.interval(0.9)
    assert lo[0] > hi[1] and list(perm.personal) == population.names[:2]
    assert "shared" in str(perm) and "share" in sobol.table(total=False)
    with pytest.raises(ValueError, match="no participant named"):
        pooled_sobol_indices(population, participants=["nobody"])
    with pytest.raises(TypeError, match="Population"):
        pooled_sobol_indices(object())


def test_permutation_importance_of_the_utility_is_zero_for_a_parameter_it_ignores():
    space = unit_grid(2, 6)
    user = SimulatedUser(_OneParameter(), space=space, seed=0, reference_points=space.candidates())
    imp = permutation_importance(user, on="utility")
    assert imp.value[1].item() == 0.0 and imp.value[0].item() > 0.1
    with pytest.raises(ValueError, match="on must be"):
        permutation_importance(user, on="both")


class _OneParameter(Landscape):
    dim = 2

    def forward(self, X):
        return torch.cos(3 * X[..., 0])
