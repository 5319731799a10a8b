import math

import pytest
import torch

from roial_torch.loop import ROIAL
from roial_torch.loop.validation import roi_block
from roial_torch.models import OrdinalPreferenceGP
from roial_torch.simulation import GaussianBumpLandscape, SimulatedUser
from roial_torch.simulation.metrics import (
    confusion_matrix,
    cumulative_roa_visits,
    evaluate,
    evaluate_predictions,
    label_error,
    paper_error,
    posterior_mean,
    preference_error,
    random_pairs,
    roi_accuracy,
    to_model_scale,
)
from roial_torch.spaces import unit_grid


def test_label_error_by_hand():
    pred, true = torch.tensor([0, 2, 4, 1]), torch.tensor([0, 2, 2, 3])
    assert label_error(pred, true) == pytest.approx((0 + 0 + 2 + 2) / 4)
    assert label_error(pred, true, true > 0) == pytest.approx(4 / 3)  # the ROI: labels 2, 2, 3
    assert math.isnan(label_error(pred, true, torch.zeros(4, dtype=torch.bool)))


def test_preference_error_by_hand():
    mean = torch.tensor([0.0, 1.0, 1.0, 3.0])
    f = torch.tensor([0.0, 2.0, 1.0, 1.0])
    # (0,1): right; (1,2): predicted tie -> 1/2; (2,0): right; (3,0): right; (1,3): wrong;
    # (2,3): a true tie, left out
    pairs = torch.tensor([[0, 1], [1, 2], [2, 0], [3, 0], [1, 3], [2, 3]])
    assert preference_error(mean, f, pairs) == pytest.approx((0 + 0.5 + 0 + 0 + 1) / 5)
    assert preference_error(torch.zeros(4), f, pairs) == pytest.approx(0.5)  # the prior: coin flips
    assert math.isnan(preference_error(mean, f, pairs[5:]))


def test_random_pairs_are_distinct_reproducible_and_cover_the_indices():
    idx = torch.tensor([3, 7, 11, 20])
    P = random_pairs(idx, 4000, torch.Generator().manual_seed(1))
    assert P.shape == (4000, 2) and bool((P[:, 0] != P[:, 1]).all())
    assert set(P.flatten().tolist()) == {3, 7, 11, 20}
    assert torch.equal(P, random_pairs(idx, 4000, torch.Generator().manual_seed(1)))
    # every ordered pair of distinct entries about equally often (12 of them)
    counts = torch.bincount((P[:, 0] * 32 + P[:, 1]), minlength=32 * 32)
    counts = counts[counts > 0].double()
    assert counts.numel() == 12 and float(counts.min()) > 250 and float(counts.max()) < 420
    assert random_pairs(torch.tensor([5]), 10, torch.Generator()).shape == (0, 2)


def test_confusion_matrix_roi_block_and_accuracy_by_hand():
    true = torch.tensor([0, 0, 0, 0, 1, 1, 2, 2, 2, 2])
    pred = torch.tensor([0, 0, 0, 1, 0, 1, 1, 2, 2, 0])
    C = confusion_matrix(true, pred, 3)
    assert C.tolist() == [[3, 1, 0], [1, 1, 0], [1, 1, 2]]
    # ROI block [[3, 1], [2, 4]]: 7 of 10 actions are on the right side of b_1
    assert roi_block(C).tolist() == [[3, 1], [2, 4]]
    assert roi_accuracy(C) == pytest.approx(0.7)
    with pytest.raises(ValueError, match="r x r with r >= 2"):
        roi_block(torch.ones(2, 3))
    with pytest.raises(ValueError, match="labels"):
        confusion_matrix(torch.tensor([3]), torch.tensor([0]), 3)


def test_model_scale_is_the_label_preserving_piecewise_linear_map():
    tb, mb = torch.tensor([1.0, 2.0, 4.0]), torch.tensor([-0.5, -0.1, 0.3])
    f = torch.tensor([0.0, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0])
    # slopes 0.4 on [1, 2] (and below), 0.2 on [2, 4] (and above)
    expected = [-0.9, -0.5, -0.3, -0.1, 0.1, 0.3, 0.7]
    torch.testing.assert_close(to_model_scale(f, tb, mb), torch.tensor(expected, dtype=torch.float64))
    g = torch.linspace(-2, 7, 401, dtype=torch.float64)
    assert torch.equal(torch.bucketize(to_model_scale(g, tb, mb), mb, right=True), torch.bucketize(g, tb.double(), right=True))
    torch.testing.assert_close(to_model_scale(f, tb[:1], mb[:1]), f.double() - 1.5)  # one threshold: a shift


def test_paper_error_and_roa_visits_by_hand():
    assert paper_error(torch.tensor([1.0, 2.0, 3.0]), torch.tensor([0.5, 2.5, 0.0]),
                       torch.tensor([True, True, False])) == pytest.approx(1.0)
    assert cumulative_roa_visits([0, 2, 0, 1, 0]).tolist() == [1, 1, 2, 2, 3]


def test_evaluate_predictions_by_hand():
    mean = torch.tensor([-1.0, 0.0, 0.5, 1.0])       # model labels with b = (-0.5, 0.25): 0, 1, 2, 2
    utility = torch.tensor([0.0, 3.0, 1.0, 2.0])
    true = torch.tensor([0, 2, 1, 2])                 # user thresholds (0.5, 1.5)
    m = evaluate_predictions(
        mean, torch.tensor([-0.5, 0.25]), utility, true,
        pairs=torch.tensor([[0, 1], [1, 2], [2, 3]]), roi_pairs=torch.tensor([[1, 2], [2, 3]]),
        model_utility=to_model_scale(utility, torch.tensor([0.5, 1.5]), torch.tensor([-0.5, 0.25])),
    )
    assert m["label_error"] == pytest.approx((0 + 1 + 1 + 0) / 4)
    assert m["label_error_roi"] == pytest.approx(2 / 3)
    assert m["preference_error"] == pytest.approx(1 / 3)  # (0, 1) right, (1, 2) wrong, (2, 3) right
    assert m["preference_error_roi"] == pytest.approx(1 / 2)
    # model units: slope 0.75; f -> -0.875, 1.375, -0.125, 0.625; ROI rows 1..3
    assert m["paper_error"] == pytest.approx(abs(1.375 - 0.0) + abs(-0.125 - 0.5) + abs(0.625 - 1.0))
    assert m["utility_error_roi"] == pytest.approx(m["paper_error"] / 3)
    assert m["confusion"].tolist() == [[1, 0, 0], [0, 0, 1], [0, 1, 1]]
    assert m["roi_accuracy"] == pytest.approx(1.0)


def test_evaluate_a_loop_and_a_model_against_a_user():
    space = unit_grid(1, 41)
    user = SimulatedUser(GaussianBumpLandscape((0.6,), width=0.2), space=space, seed=0)
    X = space.candidates()
    loop = ROIAL(space, preset="paper-simulation", seed=0)
    prior = evaluate(loop, user, X)  # before any trial: mean 0, label 2 everywhere (b = -0.5, -0.1, 0.3, 0.7)
    true = user.true_label(X)
    assert prior["label_error"] == pytest.approx((true - 2).abs().double().mean().item())
    assert prior["preference_error"] == pytest.approx(0.5)
    for x, y in ((0.6, 4), (0.0, 0), (0.3, 1)):
        loop.observe([x], ordinal=y)
    after = evaluate(loop, user, X)
    mean, _ = loop.predict(X)
    pred = torch.bucketize(mean, loop.thresholds, right=True)
    assert after["label_error"] == pytest.approx((pred - true).abs().double().mean().item())
    assert after["label_error"] < prior["label_error"]
    # the model itself (unit-cube inputs, which are the user units here) gives the same numbers
    by_model = evaluate(loop.model, user, X)
    assert by_model["label_error"] == after["label_error"] and by_model["paper_error"] == after["paper_error"]


def test_posterior_mean_equals_predict():
    X = torch.rand(7, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    model = OrdinalPreferenceGP(X, ordinal_indices=[0, 1, 2, 3], ordinal_labels=[0, 2, 4, 3],
                                comparisons=[[2, 1], [3, 0], [4, 5]])
    U = torch.rand(300, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    torch.testing.assert_close(posterior_mean(model, U), model.predict(U)[0])


def test_roi_accuracy_is_the_float64_quotient_of_the_counts():
    # 7,189 of 8,000 right: 0.898625 exactly in float64 (float32 would give 0.8986250162...)
    C = torch.zeros(5, 5, dtype=torch.long)
    C[0, 0], C[1, 1], C[0, 1], C[1, 0] = 189, 7000, 500, 311
    assert roi_accuracy(C) == 7189 / 8000
    assert roi_accuracy(C.numpy()) == 7189 / 8000
