import importlib
import math

import pytest
import torch

from roial_torch.acquisition import region_of_interest
from roial_torch.acquisition import region_of_interest as roi_module_function
from roial_torch.acquisition.region_of_interest import (
    ROIAcquisitionFunction,
    ROIPenalizedAcquisitionFunction,
    ROIPenalty,
    ROIRestrictedAcquisitionFunction,
    RegionOfInterest,
    roi_margin,
)
from roial_torch.likelihoods import OrdinalLikelihood, PreferenceLikelihood
from roial_torch.models import OrdinalPreferenceGP

D = torch.float64
THRESHOLDS = (-0.5, -0.1, 0.3, 0.7)


def _model(d=1, dtype=D):
    """High labels near x=0, low labels near x=0.5, nothing near x=1 (prior there)."""
    if d == 1:
        X = torch.tensor([[0.0], [0.05], [0.45], [0.5]], dtype=dtype)
    else:
        g = torch.Generator().manual_seed(3)
        X = torch.rand(4, d, generator=g, dtype=dtype)
    ordinal = OrdinalLikelihood(torch.tensor(THRESHOLDS, dtype=dtype), torch.tensor(0.1, dtype=dtype))
    pref = PreferenceLikelihood(torch.tensor(0.02, dtype=dtype))
    return OrdinalPreferenceGP(
        X, [0, 1, 2, 3, 3], [4, 4, 0, 0, 0], [[0, 3]], ordinal_likelihood=ordinal, preference_likelihood=pref
    )


def _expected(model, X, lam, b1):
    mean, var = model.predict(X.reshape(-1, X.shape[-1]))
    return (mean + lam * var.sqrt() > b1).reshape(X.shape[:-1])


@pytest.mark.parametrize("lam", [-0.45, 0.0, 0.45, 2.0])
def test_mask_matches_predict_n_x_d(lam):
    model = _model()
    grid = torch.linspace(0, 1, 201, dtype=D).unsqueeze(-1)
    mask = region_of_interest(model, grid, lam)
    assert mask.dtype == torch.bool and mask.shape == (201,)
    assert torch.equal(mask, _expected(model, grid, lam, THRESHOLDS[0]))


def test_mask_semantics_on_the_hand_made_posterior():
    model = _model()
    grid = torch.linspace(0, 1, 201, dtype=D).unsqueeze(-1)
    mean, var = model.predict(grid)
    # High labels near 0: inside for any lambda; low labels near 0.5: outside unless very optimistic.
    for lam in (-0.45, 0.45):
        mask = region_of_interest(model, grid, lam)
        assert mask[:5].all()
        assert not mask[95:105].any()
    # Far from the data (prior mean 0, sd ~1): inside when optimistic, outside when lambda = -1.
    assert region_of_interest(model, grid, 0.45)[-20:].all()
    assert not region_of_interest(model, grid, -1.0)[-20:].any()
    # Larger lambda can only add actions where the posterior is uncertain.
    assert (region_of_interest(model, grid, -0.45) <= region_of_interest(model, grid, 0.45)).all()
    assert var.min() >= 0 and torch.isfinite(mean).all()


def test_mask_batch_q_d_matches_n_x_d():
    model = _model(d=2)
    X = torch.rand(5, 3, 2, dtype=D)
    mask = region_of_interest(model, X, -0.45)
    assert mask.shape == (5, 3)
    assert torch.equal(mask, region_of_interest(model, X.reshape(-1, 2), -0.45).reshape(5, 3))
    assert torch.equal(mask, _expected(model, X, -0.45, THRESHOLDS[0]))
    X4 = torch.rand(2, 4, 1, 2, dtype=D)
    assert region_of_interest(model, X4, 0.3).shape == (2, 4, 1)


def test_threshold_override():
    model = _model()
    grid = torch.linspace(0, 1, 101, dtype=D).unsqueeze(-1)
    for b in (-2.0, 0.3, 0.9):
        assert torch.equal(region_of_interest(model, grid, -0.45, threshold=b), _expected(model, grid, -0.45, b))
    assert region_of_interest(model, grid, 0.0, threshold=-10.0).all()
    assert not region_of_interest(model, grid, 0.0, threshold=10.0).any()
    # Tensor arguments are accepted too.
    assert torch.equal(
        region_of_interest(model, grid, torch.tensor(-0.45), threshold=torch.tensor(0.3)),
        region_of_interest(model, grid, -0.45, threshold=0.3),
    )


def test_chunking_gives_the_same_mask(monkeypatch):
    # The package attribute ``region_of_interest`` is the function; get the module itself.
    mod = importlib.import_module("roial_torch.acquisition.region_of_interest")

    model = _model()
    grid = torch.rand(1000, 1, dtype=D)
    full = region_of_interest(model, grid, -0.45)
    monkeypatch.setattr(mod, "ROI_CHUNK_SIZE", 7)
    calls = []
    predict = model.predict
    monkeypatch.setattr(model, "predict", lambda X: calls.append(X.shape[0]) or predict(X))
    assert torch.equal(region_of_interest(model, grid, -0.45), full)
    assert max(calls) == 7 and sum(calls) == 1000


def test_edge_cases():
    model = _model()
    assert region_of_interest(model, torch.zeros(0, 1, dtype=D), 0.0).shape == (0,)
    assert region_of_interest(model, torch.zeros(3, 0, 1, dtype=D), 0.0).shape == (3, 0)
    # The mask never carries autograd history, even for inputs requiring grad.
    X = torch.rand(4, 1, dtype=D, requires_grad=True)
    assert not region_of_interest(model, X, 0.0).requires_grad
    # float32 inputs to a float32 model.
    model32 = _model(dtype=torch.float32)
    grid = torch.linspace(0, 1, 51).unsqueeze(-1)
    assert torch.equal(region_of_interest(model32, grid, -0.45), _expected(model32, grid, -0.45, THRESHOLDS[0]))
    # Strict inequality: an action exactly on the boundary is outside.
    mean, _ = model.predict(grid.to(D)[:1])
    assert not region_of_interest(model, grid.to(D)[:1], 0.0, threshold=mean.item())[0]


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        ({"roi_lambda": math.inf}, ValueError, "roi_lambda must be finite"),
        ({"roi_lambda": math.nan}, ValueError, "roi_lambda must be finite"),
        ({"roi_lambda": "big"}, TypeError, "roi_lambda must be a real number"),
        ({"roi_lambda": True}, TypeError, "roi_lambda must be a real number"),
        ({"roi_lambda": torch.ones(2)}, ValueError, "roi_lambda must be a scalar"),
        ({"roi_lambda": 0.0, "threshold": math.inf}, ValueError, "threshold must be finite"),
    ],
)
def test_validation_of_parameters(kwargs, error, match):
    with pytest.raises(error, match=match):
        region_of_interest(_model(), torch.rand(3, 1, dtype=D), **kwargs)


def test_validation_of_X():
    model = _model()
    with pytest.raises(ValueError, match=r"n x d or batch_shape x q x d.*unsqueeze"):
        region_of_interest(model, torch.rand(5, dtype=D), 0.0)
    with pytest.raises(ValueError, match="d = 1 columns"):
        region_of_interest(model, torch.rand(5, 2, dtype=D), 0.0)
    with pytest.raises(ValueError, match="floating-point"):
        region_of_interest(model, torch.ones(5, 1, dtype=torch.long), 0.0)
    with pytest.raises(TypeError, match="must be a tensor"):
        region_of_interest(model, [[0.1]], 0.0)


def test_roi_margin_has_finite_gradient_at_zero_variance():
    mean = torch.tensor([0.0, 1.0], dtype=D, requires_grad=True)
    var = torch.tensor([0.0, 0.25], dtype=D, requires_grad=True)
    m = roi_margin(mean, var, -0.45, -0.5)
    assert torch.allclose(m, torch.tensor([0.5, 1.0 - 0.45 * 0.5 + 0.5], dtype=D), atol=1e-5)
    m.sum().backward()
    assert torch.isfinite(mean.grad).all() and torch.isfinite(var.grad).all()


class _Variance(ROIAcquisitionFunction):
    def forward(self, X):
        return self.model.predict(X[..., 0, :])[1]


def test_region_value_validation():
    with pytest.raises(ValueError, match="penalty must be one of"):
        RegionOfInterest(0.0, penalty="medium")
    with pytest.raises(ValueError, match="temperature must be positive"):
        RegionOfInterest(0.0, temperature=0.0)
    with pytest.raises(ValueError, match="roi_lambda must be finite"):
        RegionOfInterest(-math.inf)
    with pytest.raises(ValueError, match="threshold must be finite"):
        RegionOfInterest(0.0, threshold=math.nan)
    roi = RegionOfInterest(torch.tensor(-0.45, dtype=D), threshold=torch.tensor(0.3, dtype=D))
    assert roi == RegionOfInterest(-0.45, threshold=0.3) and isinstance(roi.roi_lambda, float)
    assert roi.soft(0.5) == RegionOfInterest(-0.45, threshold=0.3, penalty="soft", temperature=0.5)
    assert roi.soft().hard() == roi and not roi.is_soft and roi.soft().is_soft
    assert roi_module_function is region_of_interest
    model = _model()
    grid = torch.linspace(0, 1, 41, dtype=D).unsqueeze(-1)
    assert torch.equal(roi.mask(model, grid), region_of_interest(model, grid, -0.45, threshold=0.3))
    with pytest.raises(TypeError, match="roi must be a RegionOfInterest"):
        ROIRestrictedAcquisitionFunction(_Variance(model), -0.45)


def test_hard_restriction_and_soft_penalty_by_hand():
    model = _model()
    X = torch.linspace(0, 1, 41, dtype=D).reshape(41, 1, 1)
    mean, var = model.predict(X[..., 0, :])
    margin = mean + 0.45 * var.sqrt() - THRESHOLDS[0]
    inside = region_of_interest(model, X, 0.45)[..., 0]
    assert inside.any() and not inside.all()
    roi = RegionOfInterest(0.45)
    hard = ROIRestrictedAcquisitionFunction(_Variance(model), roi)(X)
    assert torch.allclose(hard[inside], var[inside])
    assert (hard[~inside] == -math.inf).all()
    # Soft: variance + log sigmoid(margin / c_o), and + log sigmoid(margin / tau) for a given tau.
    soft = ROIPenalizedAcquisitionFunction(_Variance(model), roi.soft())(X)
    assert torch.allclose(soft, var + torch.nn.functional.logsigmoid(margin / 0.1), atol=1e-6)
    soft2 = ROIPenalizedAcquisitionFunction(_Variance(model), roi.soft(0.5))(X)
    assert torch.allclose(soft2, var + torch.nn.functional.logsigmoid(margin / 0.5), atol=1e-6)
    # A small temperature approaches the hard rule.
    sharp = ROIPenalizedAcquisitionFunction(_Variance(model), roi.soft(1e-6))(X)
    far = margin.abs() > 1e-3
    assert torch.allclose(sharp[inside & far], var[inside & far], atol=1e-6)
    assert (sharp[~inside & far] < -100).all()
    # The penalty is BoTorch's: raw value minus ROIPenalty, which is -log sigmoid(margin / c_o) >= 0.
    penalty = ROIPenalty(model, roi)(X)
    assert torch.allclose(penalty, -torch.nn.functional.logsigmoid(margin / 0.1), atol=1e-6) and (penalty >= 0).all()
    # A threshold override moves the boundary.
    everything = ROIRestrictedAcquisitionFunction(_Variance(model), RegionOfInterest(0.0, threshold=-100.0))(X)
    assert torch.allclose(everything, var)


def test_the_penalised_acquisition_has_gradients_and_the_restricted_one_refuses_them():
    model = _model()
    X = torch.tensor([[[0.3]], [[0.9]]], dtype=D, requires_grad=True)
    soft = ROIPenalizedAcquisitionFunction(_Variance(model), RegionOfInterest(-0.45, penalty="soft"))
    soft(X).sum().backward()
    assert torch.isfinite(X.grad).all() and (X.grad != 0).all()
    hard = ROIRestrictedAcquisitionFunction(_Variance(model), RegionOfInterest(-0.45))
    with pytest.raises(ValueError, match=r"no gradient .* ROIPenalizedAcquisitionFunction"):
        hard(X)
    with pytest.raises(ValueError, match="penalty='soft'"):
        ROIPenalizedAcquisitionFunction(_Variance(model), RegionOfInterest(-0.45))
    with pytest.raises(ValueError, match="a soft region is a penalty"):
        ROIRestrictedAcquisitionFunction(_Variance(model), RegionOfInterest(-0.45, penalty="soft"))
