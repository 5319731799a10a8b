"""The discrete maximiser against brute force, for acquisitions with and without their own ROI."""

from __future__ import annotations

import math

import pytest
import torch
from botorch.acquisition import PosteriorMean, UpperConfidenceBound

from roial_torch.acquisition import ROIInformationGain, ROIUncertaintySampling, region_of_interest
from roial_torch.models import OrdinalPreferenceGP
from roial_torch.optim import maximize_discrete, score_candidates
from roial_torch.spaces import unit_grid

D = torch.float64


def _model():
    g = torch.Generator().manual_seed(1)
    X = torch.rand(7, 2, generator=g, dtype=D)
    return OrdinalPreferenceGP(X, ordinal_indices=list(range(7)), ordinal_labels=[0, 0, 4, 1, 3, 0, 2],
                               comparisons=[[2, 1], [4, 3]])


def _brute(acq, X, inside=None):
    with torch.no_grad():
        v = torch.stack([acq(x.reshape(1, 1, -1))[0] for x in X])
    if inside is not None:
        v = torch.where(inside, v, torch.full_like(v, -math.inf))
    return int(v.argmax()), float(v.max())


@pytest.mark.parametrize("chunk", [7, 4096])
def test_roi_filter_for_acquisitions_without_their_own(chunk):
    model, X = _model(), unit_grid(2, 15).candidates()
    inside = region_of_interest(model, X, -0.45)
    assert inside.any() and not inside.all()
    for acq in (UpperConfidenceBound(model, beta=4.0), PosteriorMean(model)):
        c = maximize_discrete(acq, X, model=model, roi_lambda=-0.45, chunk_size=chunk)
        assert (c.index, c.value) == pytest.approx(_brute(acq, X, inside))
        assert c.num_in_roi == c.num_scored == int(inside.sum())
        free = maximize_discrete(acq, X, chunk_size=chunk)
        assert (free.index, free.value) == pytest.approx(_brute(acq, X)) and free.num_in_roi is None
        assert free.num_scored == X.shape[0]


def test_own_roi_and_the_fast_protocol_agree_with_brute_force():
    model, X = _model(), unit_grid(2, 15).candidates()
    inside = region_of_interest(model, X, -0.45)
    for acq in (ROIUncertaintySampling(model, roi_lambda=-0.45),
                ROIInformationGain(model, model.datapoints[:1], roi_lambda=-0.45)):
        c = maximize_discrete(acq, X, model=model, roi_lambda=-0.45)
        best, value = _brute(acq, X)
        assert c.index == best and c.value == pytest.approx(value, abs=1e-12) and c.num_in_roi == int(inside.sum())
    nothing = maximize_discrete(ROIUncertaintySampling(model, roi_lambda=-50.0), X, model=model, roi_lambda=-50.0)
    assert nothing.index is None and nothing.value == -math.inf and nothing.num_in_roi == 0
    plain = maximize_discrete(UpperConfidenceBound(model, beta=1.0), X, model=model, roi_lambda=-50.0)
    assert plain.index is None and plain.num_in_roi == 0


def test_bad_candidates_and_nan_values_are_errors():
    model = _model()
    X = unit_grid(2, 5).candidates()
    with pytest.raises(ValueError, match="N x d"):
        maximize_discrete(PosteriorMean(model), X[0])
    bad = X.clone()
    bad[3, 1] = math.nan
    with pytest.raises(ValueError, match=r"NaN or inf .*\[3\]"):
        maximize_discrete(PosteriorMean(model), bad)

    class NaNAtOne(PosteriorMean):
        def forward(self, X):
            v = super().forward(X)
            return torch.where((X[..., 0, 0] == 0.5) & (X[..., 0, 1] == 0.0), torch.full_like(v, math.nan), v)

    row = int(((X[:, 0] == 0.5) & (X[:, 1] == 0.0)).nonzero())
    with pytest.raises(ValueError, match=rf"returned NaN at 1 candidate\(s\) \(rows \[{row}\]\)"):
        score_candidates(NaNAtOne(model), X)
    with pytest.raises(ValueError, match="needs the model"):
        maximize_discrete(PosteriorMean(model), X, roi_lambda=0.0)
