"""The maximisers against brute force, with and without a region of interest (and its fallback),
block by block against the maximiser of the materialised candidates, and on a box."""

from __future__ import annotations

import math

import pytest
import torch
from botorch.acquisition import AcquisitionFunction, PosteriorMean, UpperConfidenceBound

from roial_torch.acquisition import ROIInformationGain, ROIUncertaintySampling, RegionOfInterest, region_of_interest
from roial_torch.models import OrdinalPreferenceGP
from roial_torch.optim import maximize_discrete, maximize_discrete_blocks, maximize_on_box, score_candidates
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
def test_roi_filter_for_botorch_acquisitions(chunk):
    model, X = _model(), unit_grid(2, 15).candidates()
    inside = region_of_interest(model, X, -0.45)
    assert inside.any() and not inside.all()
    for acq in (UpperConfidenceBound(model, beta=4.0), PosteriorMean(model)):
        c = maximize_discrete(acq, X, roi=RegionOfInterest(-0.45), chunk_size=chunk)
        assert not c.roi_fallback
        assert (c.index, c.value) == pytest.approx(_brute(acq, X, inside))
        assert c.num_in_roi == c.num_scored == int(inside.sum())
        free = maximize_discrete(acq, X, chunk_size=chunk)
        assert (free.index, free.value) == pytest.approx(_brute(acq, X)) and free.num_in_roi is None
        assert free.num_scored == X.shape[0]


def test_the_roi_and_the_fast_protocol_agree_with_brute_force():
    model, X = _model(), unit_grid(2, 15).candidates()
    inside = region_of_interest(model, X, -0.45)
    roi = RegionOfInterest(-0.45)
    for acq in (ROIUncertaintySampling(model), ROIInformationGain(model, model.datapoints[:1])):
        c = maximize_discrete(acq, X, roi=roi)
        best, value = _brute(acq, X, inside)
        assert c.index == best and c.value == pytest.approx(value, abs=1e-12) and c.num_in_roi == int(inside.sum())
        assert c.num_scored == int(inside.sum()) and not c.roi_fallback
    # No candidate inside: all candidates are scored, and the choice says so.
    for acq in (ROIUncertaintySampling(model), ROIInformationGain(model, model.datapoints[:1]),
                UpperConfidenceBound(model, beta=1.0)):
        nothing = maximize_discrete(acq, X, roi=RegionOfInterest(-50.0))
        best, value = _brute(acq, X)
        assert nothing.roi_fallback and nothing.num_in_roi == 0 and nothing.num_scored == X.shape[0]
        assert nothing.index == best and nothing.value == pytest.approx(value, abs=1e-12)
    # ... by the fallback acquisition when one is given (built only then)
    built = []
    fallback = maximize_discrete(UpperConfidenceBound(model, beta=1.0), X, roi=RegionOfInterest(-50.0),
                                 fallback_acquisition=lambda: built.append(1) or PosteriorMean(model))
    assert fallback.index == _brute(PosteriorMean(model), X)[0] and built == [1]
    maximize_discrete(UpperConfidenceBound(model, beta=1.0), X, roi=roi,
                      fallback_acquisition=lambda: built.append(2) or PosteriorMean(model))
    assert built == [1]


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
    modelless = PosteriorMean(model)
    modelless.model = None
    with pytest.raises(ValueError, match="needs the model"):
        maximize_discrete(modelless, X, roi=RegionOfInterest(0.0))
    with pytest.raises(TypeError, match="roi must be a RegionOfInterest"):
        maximize_discrete(PosteriorMean(model), X, roi=0.0)


def _model_3d(n=40, seed=2):
    g = torch.Generator().manual_seed(seed)
    X = torch.rand(n, 3, generator=g, dtype=D)
    labels = torch.randint(0, 5, (n,), generator=g)
    pairs = torch.stack([torch.arange(1, n), torch.arange(0, n - 1)], -1)
    return OrdinalPreferenceGP(X, ordinal_indices=torch.arange(n), ordinal_labels=labels, comparisons=pairs)


class _Recording:
    """The rows the blocks asked for, and the largest candidate set the acquisition was given."""

    def __init__(self, X):
        self.X, self.rows = X, []

    def __call__(self, rows):
        self.rows.append(rows.clone())
        return self.X[rows]


class _RecordedInformationGain(ROIInformationGain):
    largest = 0
    incumbents: list = []

    def discrete_argmax(self, X, *, roi=None, chunk_size=8192, incumbent=-math.inf):
        type(self).largest = max(type(self).largest, X.shape[0])
        type(self).incumbents.append(incumbent)
        return super().discrete_argmax(X, roi=roi, chunk_size=chunk_size, incumbent=incumbent)


def _same_choice(blocks, whole, acq, X):
    """The same maximiser (or an exact tie with it), value, and counts."""
    assert blocks.num_scored == whole.num_scored and blocks.num_in_roi == whole.num_in_roi
    assert blocks.roi_fallback == whole.roi_fallback
    assert (blocks.index is None) == (whole.index is None)
    if whole.index is None:
        return
    assert blocks.value == pytest.approx(whole.value, abs=1e-12)
    if blocks.index != whole.index:
        with torch.no_grad():
            a, b = acq(X[[blocks.index, whole.index]].unsqueeze(-2))
        assert float(a) == pytest.approx(float(b), abs=1e-12)


@pytest.mark.parametrize("block_size", [500, 3001, 8000, 10**6])
def test_blocks_give_the_maximiser_of_the_materialised_candidates(block_size):
    """unit_grid(3, 20) by blocks of its index range, against maximize_discrete on the listed grid."""
    space = unit_grid(3, 20)
    model, X = _model_3d(), space.normalize(space.candidates())
    prev = model.datapoints[-1:]
    cases = [
        (_RecordedInformationGain(model, prev), -0.45),  # its own ROI restriction, pruned by the incumbent
        (_RecordedInformationGain(model, prev), None),  # no ROI
        (_RecordedInformationGain(model, None), 0.45),  # first trial: ordinal term only
        (ROIUncertaintySampling(model), -0.45),  # scored, the candidates filtered by the maximiser
        (UpperConfidenceBound(model, beta=4.0), -0.45),  # a BoTorch acquisition, filtered likewise
    ]
    for acq, lam in cases:
        roi = None if lam is None else RegionOfInterest(lam)
        whole = maximize_discrete(acq, X, roi=roi)
        _RecordedInformationGain.largest, _RecordedInformationGain.incumbents = 0, []
        points = _Recording(X)
        blocks = maximize_discrete_blocks(acq, points, X.shape[0], block_size=block_size, roi=roi)
        _same_choice(blocks, whole, acq, X)
        # memory bound, structurally: contiguous blocks of at most block_size rows, each row once
        assert all(r.numel() <= block_size for r in points.rows)
        assert torch.equal(torch.cat(points.rows), torch.arange(X.shape[0])) and not blocks.roi_fallback
        assert _RecordedInformationGain.largest <= block_size
        if isinstance(acq, _RecordedInformationGain) and block_size < X.shape[0]:  # later blocks get the best so far
            incumbents = _RecordedInformationGain.incumbents
            assert incumbents[0] == -math.inf and incumbents == sorted(incumbents) and incumbents[-1] > -math.inf
    inside = region_of_interest(model, X, -0.45)
    assert inside.any() and not inside.all()


def test_blocks_keep_the_first_of_tied_maxima_and_report_no_candidate_in_the_roi():
    class Periodic(AcquisitionFunction):  # the same values in every block of 100 rows
        def forward(self, X):
            return torch.cos(2 * math.pi * 7 * X[..., 0, 0])

    model = _model_3d()
    X = torch.arange(1000, dtype=D).remainder(100).div(100).unsqueeze(-1).expand(1000, 3).contiguous()
    acq = Periodic(model)
    whole = maximize_discrete(acq, X)
    for block_size in (100, 37, 1000):
        c = maximize_discrete_blocks(acq, lambda rows: X[rows], 1000, block_size=block_size)
        assert c.index == whole.index == 0 and c.value == whole.value and c.num_scored == 1000
    for acq in (ROIUncertaintySampling(model), UpperConfidenceBound(model, beta=1.0),
                ROIInformationGain(model, model.datapoints[-1:])):
        none = maximize_discrete_blocks(acq, lambda rows: X[rows], 1000, block_size=64, roi=RegionOfInterest(-50.0))
        everything = maximize_discrete(acq, X)
        assert none.roi_fallback and none.num_in_roi == 0 and none.num_scored == 1000
        # the same action (X repeats every 100 rows, so the row of a tie may differ) and value
        assert torch.equal(X[none.index], X[everything.index])
        assert none.value == pytest.approx(everything.value, abs=1e-12)


def test_block_arguments_are_validated():
    model = _model_3d()
    X = unit_grid(3, 4).candidates()
    acq = PosteriorMean(model)
    for bad in (0, -1, 2.5, True, None):
        with pytest.raises(ValueError, match="block_size must be a positive integer"):
            maximize_discrete_blocks(acq, lambda rows: X[rows], X.shape[0], block_size=bad)
    with pytest.raises(ValueError, match="num_candidates must be a positive integer"):
        maximize_discrete_blocks(acq, lambda rows: X[rows], 0, block_size=8)
    with pytest.raises(ValueError, match=r"must return a 8 x d tensor for 8 rows, got \(7, 3\)"):
        maximize_discrete_blocks(acq, lambda rows: X[rows][:-1], X.shape[0], block_size=8)
    modelless = PosteriorMean(model)
    modelless.model = None
    with pytest.raises(ValueError, match="needs the model"):
        maximize_discrete_blocks(modelless, lambda rows: X[rows], X.shape[0], block_size=8, roi=RegionOfInterest(0.0))


def test_box_keeps_the_polished_point_only_inside_the_roi_and_better():
    model = _model()
    g = torch.Generator().manual_seed(3)
    U = torch.rand(64, 2, generator=g, dtype=D)
    bounds = torch.tensor([[0.0, 0.0], [1.0, 1.0]], dtype=D)
    acq = UpperConfidenceBound(model, beta=4.0)
    roi = RegionOfInterest(-0.45)
    inside = region_of_interest(model, U, -0.45)
    assert inside.any() and not inside.all()
    unpolished = maximize_on_box(acq, U, bounds=bounds, roi=roi, num_polish_starts=0)
    best, value = _brute(acq, U, inside)
    assert torch.equal(unpolished.x, U[best]) and unpolished.value == pytest.approx(value, abs=1e-12)
    assert unpolished.num_in_roi == unpolished.num_scored == int(inside.sum()) and not unpolished.roi_fallback
    polished = maximize_on_box(acq, U, bounds=bounds, roi=roi)
    assert polished.polish_error is None and polished.value >= unpolished.value
    assert bool(region_of_interest(model, polished.x.unsqueeze(0), -0.45)[0])
    with torch.no_grad():
        assert polished.value == pytest.approx(float(acq(polished.x.reshape(1, 1, -1))[0]), abs=1e-12)
    # no random candidate inside: the best of all of them, polished without a penalty, reported
    none = maximize_on_box(acq, U, bounds=bounds, roi=RegionOfInterest(-50.0), num_polish_starts=0)
    assert none.roi_fallback and none.num_in_roi == 0 and none.num_scored == 64
    assert torch.equal(none.x, U[_brute(acq, U)[0]])
