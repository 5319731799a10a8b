"""Parameter importances against closed forms, and posterior samples against the posterior."""

from __future__ import annotations

import math

import pytest
import torch
from botorch.models.deterministic import GenericDeterministicModel

from roial_torch.analysis import permutation_importance, posterior_samples, sobol_indices
from roial_torch.loop import ROIAL, RefitPolicy
from roial_torch.models import OrdinalPreferenceGP
from roial_torch.simulation import SimulatedUser
from roial_torch.simulation.landscapes import Landscape
from roial_torch.spaces import BoxSpace, Parameter, unit_grid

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
