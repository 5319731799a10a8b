"""Predictions of many actions: in blocks and from the cached cross-covariance, the same numbers as
one dense computation written here (``k_*^T alpha``, ``k(x, x) - k_*^T M k_*``), for a single model,
a mixture sharing its kernel and one with its members' own lengthscales."""

import copy
import pickle

import pytest
import torch

import roial_torch.models.ordinal_preference_gp as gp_module
from roial_torch.models import OrdinalPreferenceGP, load_hyperparameter_samples
from roial_torch.models.fully_bayesian import members

D = torch.float64
SAMPLES = {
    "ordinal_noise": torch.tensor([[0.05], [0.1], [0.3]], dtype=D),
    "lengthscales": torch.tensor([[0.2, 0.2], [0.1, 0.5], [0.6, 0.3]], dtype=D),
}
NOISES = {"ordinal_noise": SAMPLES["ordinal_noise"]}


def _model(n=12, seed=0):
    g = torch.Generator().manual_seed(seed)
    X = torch.rand(n, 2, generator=g, dtype=D)
    labels = torch.randint(0, 5, (n,), generator=g)
    comps = torch.stack([torch.arange(1, n), torch.arange(n - 1)], -1)
    return OrdinalPreferenceGP(X, torch.arange(n), labels, comps).eval()


def _models():
    single = _model()
    return {
        "single": single,
        "shared-kernel": load_hyperparameter_samples(single, NOISES),
        "own-lengthscales": load_hyperparameter_samples(single, SAMPLES),
    }


MODELS = pytest.mark.parametrize("name", ["single", "shared-kernel", "own-lengthscales"])


def _dense(model, X):
    """Each member's mean and variance at ``N x d`` inputs by one dense product per member."""
    state = model.laplace_state()
    K = max(model.batch_shape.numel(), 1)
    alpha = state.alpha.reshape(K, -1)
    M = state.M.reshape(K, *state.M.shape[-2:])
    cross = model.covar_module(model.transformed_datapoints, X).to_dense()
    cross = cross.expand(K, *cross.shape[-2:])
    prior = model.covar_module(X, diag=True).expand(K, X.shape[0])
    means = torch.stack([cross[k].T @ alpha[k] for k in range(K)])
    variances = torch.stack([prior[k] - (cross[k] * (M[k] @ cross[k])).sum(0) for k in range(K)])
    return means, variances


def _predicted(model, X):
    return members(model).predict(X)


def _inputs(N=3000, seed=1):
    return torch.rand(N, 2, generator=torch.Generator().manual_seed(seed), dtype=D)


@MODELS
def test_blocks_give_the_dense_numbers(name, monkeypatch):
    model = _models()[name]
    X = _inputs()
    monkeypatch.setattr(gp_module, "CROSS_CACHE_MIN_INPUTS", 10**9)  # no cache: the blocks alone
    monkeypatch.setattr(gp_module, "MARGINALS_BLOCK_ELEMENTS", 7 * 12 * 3)  # blocks of 7 or 21 inputs
    mean, var = _predicted(model, X)
    ref_mean, ref_var = _dense(model, X)
    torch.testing.assert_close(mean, ref_mean, rtol=0, atol=1e-12)
    torch.testing.assert_close(var, ref_var.clamp_min(0), rtol=0, atol=1e-12)
    if name != "single":  # the mixture's moments through the blocks
        m, v = model.predict(X)
        torch.testing.assert_close(m, ref_mean.mean(0), rtol=0, atol=1e-12)
        total = ref_var.clamp_min(0).mean(0) + ((ref_mean - ref_mean.mean(0)) ** 2).mean(0)
        torch.testing.assert_close(v, total, rtol=0, atol=1e-12)


@MODELS
def test_gradients_in_X_through_blocks_equal_one_block(name, monkeypatch):
    model = _models()[name]
    X = _inputs(200).requires_grad_(True)

    def gradient(block):
        monkeypatch.setattr(gp_module, "MARGINALS_BLOCK_ELEMENTS", block)
        mean, var = _predicted(model, X)
        (g,) = torch.autograd.grad((mean.sin() + var).sum(), X)
        return g

    torch.testing.assert_close(gradient(5 * 12 * 3), gradient(2**30), rtol=0, atol=1e-12)


@MODELS
def test_a_conditioned_model_computes_the_kernel_at_its_new_datapoints_only(name, monkeypatch):
    model = _models()[name]
    X = _inputs()
    _predicted(model, X)  # caches the cross-covariance to X
    rows = []
    original = OrdinalPreferenceGP._cross_covariance_rows

    def spy(self, new, flat):
        rows.append(new.shape[0])
        return original(self, new, flat)

    monkeypatch.setattr(OrdinalPreferenceGP, "_cross_covariance_rows", spy)
    new_x = torch.tensor([[0.3, 0.7], [0.9, 0.1]], dtype=D)
    n = model.num_datapoints
    child = model.condition_on_feedback(new_x, torch.tensor([n, n + 1]), torch.tensor([1, 4]),
                                        torch.tensor([[n, 0]]))
    mean, var = _predicted(child, X)
    assert rows == [2]  # the two new datapoints' rows, nothing else
    ref_mean, ref_var = _dense(child, X)
    torch.testing.assert_close(mean, ref_mean, rtol=0, atol=1e-12)
    torch.testing.assert_close(var, ref_var.clamp_min(0), rtol=0, atol=1e-12)


@MODELS
def test_a_changed_kernel_or_other_inputs_are_never_served_from_the_cache(name):
    model = _models()[name]
    X = _inputs()
    _predicted(model, X)
    base = model.covar_module.base_kernel
    with torch.no_grad():  # an in-place change of the lengthscales (as a refit does)
        base.raw_lengthscale.add_(0.3)
    torch.testing.assert_close(_predicted(model, X)[1], _dense(model, X)[1].clamp_min(0), rtol=0, atol=1e-12)
    Y = X.flip(0)  # other inputs of the same shape
    torch.testing.assert_close(_predicted(model, Y)[0], _dense(model, Y)[0], rtol=0, atol=1e-12)


def test_entries_of_a_model_on_other_datapoints_are_not_used():
    model, other = _model(), _model(seed=5)  # the same kernel state, other datapoints
    X = _inputs()
    model.predict(X)
    other._cross_cache = model._cross_cache
    torch.testing.assert_close(other.predict(X)[0], _dense(other, X)[0][0], rtol=0, atol=1e-12)


def test_the_cache_keeps_the_two_latest_input_sets_and_is_neither_pickled_nor_copied():
    model = _model()
    A, B, C = _inputs(seed=1), _inputs(seed=2), _inputs(seed=3)
    for X in (A, B, A, C):
        model.predict(X)
    assert len(model._cross_cache) == gp_module.CROSS_CACHE_ENTRIES == 2
    assert [torch.equal(e.inputs, X) for e, X in zip(model._cross_cache, (C, A))] == [True, True]
    assert copy.deepcopy(model)._cross_cache == ()
    assert pickle.loads(pickle.dumps(model))._cross_cache == ()
    assert model._copy()._cross_cache == ()


def test_small_input_sets_and_gradients_bypass_the_cache():
    model = _model()
    model.predict(_inputs(gp_module.CROSS_CACHE_MIN_INPUTS - 1))
    model.predict(_inputs(2000).requires_grad_(True))
    assert model._cross_cache == ()
