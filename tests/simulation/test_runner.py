import math

import pytest
import torch

from roial_torch.simulation import SimulatedStudy, get_benchmark, run_study
from roial_torch.simulation.metrics import evaluate
from roial_torch.simulation.runner import COLUMNS, TIMING_COLUMNS, comparable, function_truth, loop_for, run_trials, user_for

TINY = "tests.extension_benchmarks:TINY"


def test_study_table_rows_and_columns():
    table = run_study(benchmark=TINY, function=1, trials=8, checkpoints=(0, 4, 8), seed=3)
    assert list(table.columns) == list(COLUMNS)
    assert table["trial"].tolist() == [0, 4, 8]
    row = table.iloc[0]
    # resolved study: the benchmark's lambda and M, the user's default noise
    assert (row["benchmark"], row["function"], row["seed"], row["roi_lambda"], row["subset_size"]) == (
        "tiny-bump", 1, 3, -0.45, "all")
    assert (row["ordinal_noise"], row["preference_noise"]) == (0.1, 0.02)
    conf = table[[c for c in COLUMNS if c.startswith("confusion_")]].to_numpy()
    assert (conf.sum(1) == 25).all()  # every action of the space, every checkpoint
    assert table["roa_visits"].is_monotonic_increasing and table["roa_visits"].iloc[-1] <= 8
    assert row["roa_visits"] == 0 and math.isnan(row["seconds_per_trial"]) and row["elapsed"] == 0
    assert (table["seconds_per_trial"].iloc[1:] > 0).all()


def test_prior_row_by_hand():
    # Before any trial the mean is 0: label 2 everywhere (b = -0.5, -0.1, 0.3, 0.7), every
    # preference a coin flip, and Error(N) the ROI sum of |f| in the model's units.
    table = run_study(benchmark=TINY, function=0, trials=1, checkpoints=(0,))
    truth = function_truth(get_benchmark(TINY), 0)
    row = table.iloc[0]
    assert row["label_error"] == pytest.approx((truth.labels - 2).abs().double().mean().item())
    roi = truth.labels > 0
    assert row["label_error_roi"] == pytest.approx((truth.labels[roi] - 2).abs().double().mean().item())
    assert row["preference_error"] == 0.5 and row["preference_error_roi"] == 0.5
    assert row["roi_fraction"] == 1.0  # 0 - 0.45 * 1 > b_1 = -0.5 everywhere
    assert row[f"confusion_{0}{2}"] == int((~roi).sum())


def test_study_is_deterministic_and_matches_evaluate():
    study = SimulatedStudy(benchmark=TINY, function=2, trials=10, checkpoints=(5, 10), seed=1)
    a, b = run_study(study), run_study(study)
    assert comparable(a).equals(comparable(b)) and set(a.columns) - set(comparable(a).columns) == set(TIMING_COLUMNS)
    # The same trials replayed by hand with the public pieces give the same numbers.
    bench = get_benchmark(TINY)
    s = study.resolved()
    loop, user = loop_for(s, bench), user_for(s, bench)
    records = list(run_trials(loop, user, 10))
    m = evaluate(loop, user, bench.space.candidates())
    last = a.iloc[-1]
    assert last["label_error"] == pytest.approx(m["label_error"])
    assert last["paper_error"] == pytest.approx(m["paper_error"])
    assert last["roa_visits"] == sum(r.true_label == 0 for r in records)


def test_study_fields_are_checked_and_keyed():
    with pytest.raises(ValueError, match="checkpoints"):
        SimulatedStudy(benchmark=TINY, trials=5, checkpoints=(3, 6))
    with pytest.raises(ValueError, match="roi_lambda"):
        SimulatedStudy(benchmark=TINY).with_settings(roi_lambda=float("nan"))
    with pytest.raises(ValueError, match="trials must be a positive integer"):
        SimulatedStudy(benchmark=TINY, trials=True)
    s = SimulatedStudy(benchmark=TINY, options={"b": 1, "a": [2, 3]})
    assert s.options == (("a", (2, 3)), ("b", 1))
    assert s.key == SimulatedStudy(benchmark=TINY, options={"a": [2, 3], "b": 1}).key
    assert s.key != SimulatedStudy(benchmark=TINY, seed=1).key
    with pytest.raises(ValueError, match="has 3 function"):
        run_study(benchmark=TINY, function=3, trials=1, checkpoints=(1,))


def test_no_roi_and_noiseless_user():
    study = SimulatedStudy(benchmark=TINY, function=0, trials=6, checkpoints=(6,), ordinal_noise=0.0)
    table = run_study(study.with_settings(roi_lambda=None))
    row = table.iloc[0]
    assert row["roi_lambda"] == math.inf and row["roi_fraction"] == 1.0 and row["ordinal_noise"] == 0.0
    assert row["roi_fallbacks"] == 0
    assert torch.isfinite(torch.tensor(row["label_error"]))
