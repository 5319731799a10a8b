"""Tests of the ROIAL ask/tell loop (roial_torch/loop/roial.py)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from roial_torch.acquisition import ROIInformationGain, region_of_interest
from roial_torch.loop import ROIAL, RefitPolicy
from roial_torch.simulation import GPPriorLandscape, SimulatedUser
from roial_torch.spaces import BoxSpace, FiniteSpace, GridSpace, Parameter, unit_grid
from roial_torch.studies import StudyConfig, StudyStore
from roial_torch.vocabulary import Suggestion, TrialConflictError

PAPER = dict(  # the paper's simulation model and method, every action scored
    acquisition="roial",
    subset_size="all",
    thresholds=(-0.5, -0.1, 0.3, 0.7),
    ordinal_noise=0.1,
    preference_noise=0.02,
    lengthscales=0.15,
    utility_noise=0.01,
    roi_lambda=-0.45,
)


def _user(space, seed, **kw):
    return SimulatedUser(
        GPPriorLandscape(space.dim, lengthscale=0.15, seed=seed),
        num_categories=5,
        ordinal_noise=0.1,
        preference_noise=0.02,
        seed=seed,
        space=space,
        **kw,
    )


def _run(loop: ROIAL, user: SimulatedUser, trials: int) -> list[Suggestion]:
    out, prev = [], None
    for _ in range(trials):
        s = loop.suggest()
        y, p = user.answer(s.as_tensor(), prev)
        loop.observe(s.action, ordinal=y, preference=p)
        out.append(s)
        prev = s.as_tensor()
    return out


def _label_error(loop: ROIAL, user: SimulatedUser, seed: int) -> float:
    g = torch.Generator().manual_seed(1000 + seed)
    X = torch.rand(1000, loop.space.dim, generator=g, dtype=torch.float64)
    return (loop.predict_labels(X) - user.true_label(X)).abs().double().mean().item()


def test_roial_beats_random_on_gp_prior_landscapes():
    """60 trials on a 20x20 grid, 4 seeds: lower held-out label error, fewer ROA visits."""
    space = unit_grid(2, 20)
    err = {"roial": [], "random": []}
    visits = {"roial": [], "random": []}
    for seed in range(4):
        for method in ("roial", "random"):
            user = _user(space, seed)
            loop = ROIAL(space, seed=seed, **{**PAPER, "acquisition": method})
            sugg = _run(loop, user, 60)
            X = torch.tensor([s.action for s in sugg], dtype=torch.float64)
            visits[method].append(int(user.in_region_of_avoidance(X).sum()))
            err[method].append(_label_error(loop, user, seed))
            if method == "roial":
                assert all(s.kind == "acquisition" for s in sugg[1:])
                assert all(s.num_candidates > 0 for s in sugg[1:])
    mean_err = {m: sum(v) / len(v) for m, v in err.items()}
    mean_visits = {m: sum(v) / len(v) for m, v in visits.items()}
    print("label error", err, "ROA visits", visits)
    assert mean_err["roial"] < mean_err["random"]
    assert mean_visits["roial"] < mean_visits["random"]


def _scripted(loop: ROIAL, answers, trials):
    """Run with pre-drawn answers: same answers for every loop (label and preference by trial)."""
    actions = []
    for i in range(trials):
        s = loop.suggest()
        y, p = answers[i]
        loop.observe(s.action, ordinal=y, preference=None if i == 0 else p)
        actions.append(s.action)
    return torch.tensor(actions, dtype=torch.float64)


def test_reproducible_from_seed():
    space = unit_grid(2, 15)
    answers = [(i % 5, "better" if i % 3 else "worse") for i in range(8)]
    a = _scripted(ROIAL(space, seed=3, **PAPER), answers, 8)
    b = _scripted(ROIAL(space, seed=3, **PAPER), answers, 8)
    assert torch.equal(a, b)
    c = _scripted(ROIAL(space, seed=4, **PAPER), answers, 8)
    assert not torch.equal(a, c)
    # suggest() is pure: asking twice gives the same action
    loop = ROIAL(space, seed=3, **PAPER)
    _scripted(loop, answers, 5)
    assert loop.suggest() == loop.suggest()


def test_first_suggestion_is_random_and_later_ones_maximise_information():
    space = unit_grid(2, 10)
    loop = ROIAL(space, seed=0, **PAPER)
    s = loop.suggest()
    assert s.kind == "random" and s.acquisition_value is None and s.trial_index == 0
    assert space.contains(s.action)
    loop.observe(s.action, ordinal=2)
    s2 = loop.suggest()
    assert s2.kind == "acquisition" and s2.acquisition_value > 0
    assert s2.num_candidates == s2.num_in_roi <= 100 and not s2.roi_fallback
    assert torch.equal(s2.as_tensor(), space.candidates()[s2.index])
    meta = s2.to_metadata()
    assert meta["kind"] == "acquisition" and meta["num_candidates"] == s2.num_candidates
    assert meta["acquisition"] == "roial" and s2.ask_preference


def test_subset_of_candidates():
    space = unit_grid(2, 20)
    loop = ROIAL(space, seed=0, subset_size=30, roi_lambda=None)
    _scripted(loop, [(2, "better")] * 5, 5)
    s = loop.suggest()
    # M unsampled actions plus the sampled ones (5 distinct or fewer)
    assert 30 < s.num_candidates <= 35 and s.num_in_roi is None


def test_roi_fallback_is_reported():
    space = FiniteSpace([[0.0], [0.5], [1.0]], names=["x"])
    loop = ROIAL(space, seed=0, lengthscales=0.5, roi_lambda=-3.0)
    for x in ([0.0], [0.5], [1.0], [0.0], [0.5], [1.0]):
        loop.observe(x, ordinal=0)
    assert not bool(loop.roi_mask().any())
    s = loop.suggest()
    assert s.roi_fallback and s.num_in_roi == 0 and s.num_candidates == 3
    assert s.acquisition_value is not None


def test_declined_answers_add_nothing():
    space = unit_grid(2, 10)
    loop = ROIAL(space, seed=0, **PAPER)
    X = space.candidates()
    loop.observe(X[0], ordinal=1)
    loop.observe(X[1], ordinal=None, preference=None)
    m = loop.model
    assert m.comparisons.shape == (0, 2)
    assert m.ordinal_indices.tolist() == [0]
    loop.observe(X[2], ordinal=3, preference="better")
    loop.observe(X[3], preference="worse")
    m = loop.model
    # "better": X[2] beats X[1]; "worse": X[2] (previous) beats X[3]
    assert m.comparisons.tolist() == [[2, 1], [2, 3]]
    assert m.ordinal_indices.tolist() == [0, 2] and m.ordinal_labels.tolist() == [1, 3]
    assert [t.label for t in loop.trials] == [1, None, 3, None]
    assert [t.preference for t in loop.trials] == [None, None, "better", "worse"]


def test_repeated_actions_reuse_the_datapoint():
    space = unit_grid(2, 10)
    loop = ROIAL(space, seed=0, **PAPER)
    X = space.candidates()
    loop.observe(X[5], ordinal=2)
    loop.observe(X[7], ordinal=3, preference="better")
    loop.observe(X[5] + 1e-9, ordinal=1, preference="worse")  # same grid action
    with pytest.raises(ValueError, match="repeats the action of the previous trial"):  # a preference against itself
        loop.observe(X[5], ordinal=2, preference="better")
    assert loop.num_trials == 3
    loop.observe(X[5], ordinal=2)
    m = loop.model
    assert m.num_datapoints == 2
    assert m.ordinal_indices.tolist() == [0, 1, 0, 0]
    assert m.comparisons.tolist() == [[1, 0], [1, 0]]
    assert [t.datapoint for t in loop.trials] == [0, 1, 0, 0]
    # a candidate equal to the previous action is still scored (ordinal term only)
    s = loop.suggest()
    assert s.acquisition_value is not None


class _AlwaysTheCentre:
    """An acquisition factory whose acquisition scores the centre of the cube highest, every trial."""

    def __call__(self, model, context):
        from botorch.acquisition import AcquisitionFunction

        class Centre(AcquisitionFunction):
            def forward(self, X):
                return -(X[..., 0, :] - 0.5).pow(2).sum(-1)

        return Centre(model)


def test_a_preference_for_a_repeated_action_is_refused_not_dropped():
    # An acquisition that proposes the same action three times in a row: every answer the loop
    # keeps in its trials is in the model, and a preference it cannot use is refused by name.
    space = unit_grid(2, 5)
    loop = ROIAL(space, acquisition=_AlwaysTheCentre(), seed=0, subset_size="all")
    loop.observe(space.candidates()[0], ordinal=1)
    asked = []
    for _ in range(3):
        s = loop.suggest()
        assert s.action == (0.5, 0.5)
        asked.append(s.ask_preference)
        if s.ask_preference:
            loop.observe(s.action, ordinal=2, preference="better", trial_index=s.trial_index)
        else:
            repeats = f"trial_index {s.trial_index} \\(trial {s.trial_index + 1}\\) repeats the action"
            with pytest.raises(ValueError, match=repeats):
                loop.observe(s.action, ordinal=2, preference="better", trial_index=s.trial_index)
            loop.observe(s.action, ordinal=2, trial_index=s.trial_index)
    assert asked == [True, False, False]
    assert [t.preference for t in loop.trials] == [None, "better", None, None]
    assert loop.model.comparisons.tolist() == [[1, 0]]  # one preference kept, one in the model
    assert loop.model.ordinal_indices.tolist() == [0, 1, 1, 1]


def test_observe_with_a_trial_index_checks_the_answer_belongs_to_the_pending_suggestion():
    space = unit_grid(2, 6)
    loop = ROIAL(space, seed=0, **PAPER)
    s = loop.suggest()
    with pytest.raises(TrialConflictError, match=r"the answer is for trial_index 1 \(trial 2\), which has not been suggested yet; the pending trial is trial_index 0"):
        loop.observe(s.action, ordinal=1, trial_index=1)
    other = next(x for x in space.candidates().tolist() if tuple(x) != s.action)
    with pytest.raises(TrialConflictError, match="trial 0 was suggested the action"):
        loop.observe(other, ordinal=1, trial_index=0)
    with pytest.raises(TypeError, match="trial_index must be an integer"):
        loop.observe(s.action, ordinal=1, trial_index=True)
    assert loop.num_trials == 0
    t = loop.observe(s.action, ordinal=1, trial_index=s.trial_index)
    assert t.index == 0
    with pytest.raises(TrialConflictError, match=r"trial_index 0 \(trial 1\), which is already recorded"):
        loop.observe(s.action, ordinal=1, trial_index=0)
    loop.observe(other, ordinal=2)  # without trial_index: any action, for the pending trial
    assert loop.num_trials == 2


def test_category_names_and_bad_answers():
    space = unit_grid(1, 5)
    loop = ROIAL(space, thresholds=(-0.5, 0.0, 0.5), category_names=("very bad", "bad", "neutral", "good"))
    with pytest.raises(ValueError, match="first trial"):
        loop.observe([0.0], ordinal=1, preference="better")
    with pytest.raises(ValueError, match="not a category"):
        loop.observe([0.0], ordinal="terrible")
    with pytest.raises(ValueError, match="0..3"):
        loop.observe([0.0], ordinal=4)
    with pytest.raises(ValueError, match="^ordinal must be an integer 0..3 or a category name, got 2.5: not a whole"):
        loop.observe([0.0], ordinal=2.5)  # one rule everywhere: a mistyped 2.5 is never a label
    with pytest.raises(ValueError, match="^ordinal 4 is out of range"):
        loop.observe([0.0], ordinal=4.0)  # the messages name the keyword given, ordinal=
    with pytest.raises(ValueError):
        loop.observe([0.1], ordinal=1)  # not a grid action
    assert loop.num_trials == 0
    loop.observe([0.0], ordinal=" Good ")  # names match ignoring case and surrounding space
    with pytest.raises(ValueError, match="preference"):
        loop.observe([0.25], ordinal=1, preference="maybe")
    assert loop.trials[0].label == 3 and loop.num_trials == 1


def test_a_whole_float_label_is_the_label_the_model_takes():
    # the model takes ordinal_labels=[2.0]; the loop takes ordinal=2.0 (and NumPy's, torch's) as 2
    space = unit_grid(1, 5)
    loops = [ROIAL(space, seed=0) for _ in range(4)]
    for loop, label in zip(loops, (2, 2.0, np.float64(2.0), torch.tensor(2.0))):
        s = loop.suggest()
        loop.observe(s.action, ordinal=label)
        s = loop.suggest()
        loop.observe(s.action, ordinal=label, preference="worse" if s.ask_preference else None)
    assert all(t.label == 2 and type(t.label) is int for loop in loops for t in loop.trials)
    X = space.candidates()
    for loop in loops[1:]:
        assert torch.equal(loop.predict(X)[0], loops[0].predict(X)[0])


def test_numpy_and_torch_integers_are_settings_like_ints():
    space = unit_grid(2, 6)
    given = ROIAL(space, seed=np.int64(3), subset_size=np.int64(20), training_trials=np.int64(4),
                  validation_trials=np.int32(1))
    plain = ROIAL(space, seed=3, subset_size=20, training_trials=4, validation_trials=1)
    assert type(given.seed) is int and type(given.settings.subset_size) is int
    assert type(given.settings.training_trials) is int and given.training_trials == 4
    assert given.settings == plain.settings
    json.dumps(given.settings.to_dict())  # plain numbers, not NumPy's
    for loop in (given, plain):
        for k in range(3):
            s = loop.suggest()
            loop.observe(s.action, ordinal=k % 5, preference="better" if s.ask_preference else None)
    assert [t.action for t in given.trials] == [t.action for t in plain.trials]
    with pytest.raises(TypeError, match="seed must be an integer, got 3.5"):
        ROIAL(space, seed=3.5)
    with pytest.raises(ValueError, match="subset_size must be 'all' or a positive integer, got np.float64"):
        ROIAL(space, subset_size=np.float64(50.0))
    with pytest.raises(ValueError, match="training_trials must be a positive integer or None, got np.True_"):
        ROIAL(space, training_trials=np.bool_(True))


def test_nested_thresholds_get_a_shape_message():
    for bad in ([[-0.5, 0.0, 0.5, 1.0]], torch.tensor([[-0.5, 0.0, 0.5, 1.0]])):
        with pytest.raises(ValueError, match=r"^thresholds must be one flat list .* got 2 dimensions, shape \(1, 4\)"):
            ROIAL(unit_grid(2, 5), thresholds=bad)


def test_replay_reproduces_the_model_and_the_next_suggestion(tmp_path):
    space = unit_grid(2, 12)
    user = _user(space, 5)
    loop = ROIAL(space, seed=5, **PAPER)
    _run(loop, user, 15)
    again = ROIAL(space, seed=5, **PAPER).replay(loop.trials)
    assert torch.equal(again.model.utility, loop.model.utility)
    assert torch.equal(again.model.datapoints, loop.model.datapoints)
    assert again.suggest().action == loop.suggest().action
    # through a study store (actions as JSON floats, labels, preferences)
    config = StudyConfig(
        name="replay", space=space, categories=[(f"c{i}", "") for i in range(5)],
        lengthscales=(0.15, 0.15), thresholds=PAPER["thresholds"], ordinal_noise=0.1, preference_noise=0.02,
        utility_noise=0.01, roi_lambda=-0.45, subset_size="all", seed=5, training_trials=40,
        hyperparameters=loop.settings.hyperparameters,  # the loop's policy (the default's: "learn-all")
    )
    assert loop.policy.name == "learn-all" and loop.hyperparameter_report()["refreshes"] == 1
    with StudyStore.create(tmp_path / "s.db", config) as store:
        for t in loop.trials:
            store.append_trial(t.action, label=t.label, preference=t.preference)
        stored = store.trials()
    from_store = ROIAL.from_config(config).replay(stored)
    assert torch.equal(from_store.model.utility, loop.model.utility)
    assert torch.equal(from_store.query_model.utility, loop.query_model.utility)
    assert from_store.suggest().action == loop.suggest().action


def test_refit_every_k_trials_and_replay():
    mlls = pytest.importorskip("roial_torch.mlls")
    if not hasattr(mlls, "fit_hyperparameters"):
        pytest.skip("roial_torch.mlls.fit_hyperparameters is not available yet")
    space = unit_grid(2, 10)
    user = _user(space, 1)
    loop = ROIAL(space, seed=1, refit=RefitPolicy(every=4), **PAPER)
    _run(loop, user, 9)
    assert [r["after_trial"] for r in loop.refits] == [3, 7]
    again = ROIAL(space, seed=1, refit=RefitPolicy(every=4), **PAPER).replay(loop.trials)
    assert len(again.refits) == 2
    assert torch.equal(again.model.utility, loop.model.utility)
    assert torch.equal(again.thresholds, loop.thresholds)


def test_validation_phase_and_confusion_matrix():
    space = unit_grid(2, 15)
    user = _user(space, 2)
    loop = ROIAL(space, seed=2, training_trials=20, validation_trials=8, **PAPER)
    _run(loop, user, 20)
    trained = {int(space.index(t.as_tensor())) for t in loop.trials}
    plan = loop.suggest_validation()
    assert len(plan) == 8
    assert all(s.kind == "validation" and s.index not in trained for s in plan)
    assert len({s.index for s in plan}) == 8
    predicted = [s.predicted_label for s in plan]
    assert all(p > 0 for p in predicted)  # nothing predicted in the region of avoidance
    assert torch.equal(loop.predict_labels(torch.tensor([s.action for s in plan])), torch.tensor(predicted))
    counts = torch.bincount(loop.predict_labels(space.candidates()), minlength=5)
    for c in range(1, 5):  # at least 2 per non-avoided category, where the model predicts one
        if counts[c] >= 2:
            assert predicted.count(c) >= 2 or sum(predicted.count(k) for k in range(1, 5)) == 8
    utility = loop.model.utility.clone()
    reported = []
    for k in range(8):
        s = loop.suggest()
        assert s.kind == "validation" and s.action == plan[k].action and s.phase == "validation"
        y = user.label(s.as_tensor())
        reported.append(y)
        loop.observe(s.action, ordinal=y if k != 3 else None, preference="better")
    assert torch.equal(loop.model.utility, utility)  # validation answers do not train the model
    rep = loop.validation_report()
    assert rep.confusion.shape == (5, 5) and int(rep.confusion.sum()) == rep.num_trials == 7
    pairs = [(reported[k], predicted[k]) for k in range(8) if k != 3]
    for y, p in pairs:
        assert rep.confusion[y, p] >= 1
    assert rep.accuracy == pytest.approx(sum(y == p for y, p in pairs) / 7)
    assert rep.mean_absolute_error == pytest.approx(sum(abs(y - p) for y, p in pairs) / 7)
    assert "accuracy" in rep.format()
    # predictive-argmax labels are also available
    assert loop.predict_labels(space.candidates()[:5], method="predictive").shape == (5,)


def test_box_space_suggestions_stay_in_bounds():
    space = BoxSpace([Parameter("a", 0.0, 2.0, units="m"), Parameter("b", -1.0, 1.0)])
    loop = ROIAL(space, seed=0, subset_size=256, lengthscales=(0.4, 0.4))
    prev = None
    for i in range(4):
        s = loop.suggest()
        assert space.contains(s.action)
        loop.observe(s.action, ordinal=i % 5, preference=None if prev is None else "better")
        prev = s.action
        assert s.kind == "random" or not s.notes.get("polish_error")
    assert loop.model.num_datapoints == 4


def test_from_config_converts_lengthscales_to_the_unit_cube():
    space = GridSpace([Parameter("len", 0.1, 0.2, num_values=5, units="m"), Parameter("t", 1.0, 3.0, num_values=3)])
    config = StudyConfig(
        name="c", space=space, categories=[("bad", ""), ("ok", ""), ("good", "")], lengthscales=(0.02, 1.0),
        outputscale=2.0, thresholds=(-0.5, 0.5), roi_lambda=0.45, seed=7,
    )
    loop = ROIAL.from_config(config)
    loop.observe(space.candidates()[0], ordinal="ok")
    k = loop.model.covar_module
    assert torch.allclose(k.base_kernel.lengthscale.detach(), torch.tensor([[0.2, 0.5]], dtype=torch.float64))
    assert float(k.outputscale) == pytest.approx(2.0)
    assert loop.thresholds.tolist() == pytest.approx([-0.5, 0.5])
    assert loop.roi_lambda == 0.45 and loop.seed == 7 and loop.trials[0].label == 1


def test_suggestion_maximises_the_information_gain_over_the_roi():
    space = unit_grid(2, 8)
    user = _user(space, 0)
    loop = ROIAL(space, seed=0, **PAPER)
    _run(loop, user, 6)
    suggestion = loop.suggest()
    # independent: score every candidate with the acquisition and apply the ROI by hand
    U = space.normalize(space.candidates())
    prev = space.normalize(loop.trials[-1].as_tensor()).unsqueeze(0)
    acq = ROIInformationGain(loop.model, prev)
    with torch.no_grad():
        values = acq(U.unsqueeze(-2))
    inside = region_of_interest(loop.model, U, loop.roi_lambda)
    assert suggestion.num_in_roi == int(inside.sum())
    best = int(torch.where(inside, values, torch.full_like(values, -math.inf)).argmax())
    assert suggestion.index == best
    assert suggestion.acquisition_value == pytest.approx(float(values[best]), abs=1e-12)


def test_nonpositive_utility_noise_is_refused_not_replaced():
    with pytest.raises(ValueError, match="utility_noise must be a finite number > 0"):
        ROIAL(unit_grid(1, 5), utility_noise=0.0)


def test_a_failed_scheduled_refit_warns_and_the_study_goes_on(monkeypatch):
    from botorch.exceptions.errors import ModelFittingError

    import roial_torch.mlls as mlls

    def failing(model, **kwargs):
        raise ModelFittingError("no luck")

    monkeypatch.setattr(mlls, "fit_hyperparameters", failing)  # the refit policy looks it up at refit time
    space = unit_grid(2, 6)
    user = _user(space, 2)
    loop = ROIAL(space, seed=2, refit=RefitPolicy(every=2), **PAPER)
    with pytest.warns(RuntimeWarning, match="refit after trial 2 failed"):
        _run(loop, user, 3)
    assert loop.num_trials == 3 and loop.refits[0]["failed"] == "no luck"
    assert loop.suggest().kind == "acquisition"


def test_label_estimators_and_the_losses_they_minimise():
    """'mean' is the median of the noiseless label's posterior; 'median' equals it for a symmetric link
    (one model's posterior: the MAP policy)."""
    space = unit_grid(2, 15)
    user = _user(space, 4)
    loop = ROIAL(space, seed=4, hyperparameters="map", **PAPER)
    _run(loop, user, 12)
    X = space.candidates()
    mean_labels = loop.predict_labels(X)
    median_labels = loop.predict_labels(X, method="median")
    mu, var = loop.predict(X)
    b = loop.thresholds
    near_tie = ((mu.unsqueeze(-1) - b).abs() < 1e-9).any(-1)
    assert torch.equal(mean_labels[~near_tie], median_labels[~near_tie])
    # Independent check of the loss: by Monte Carlo over the Laplace posterior, the category of the
    # mean has the smallest expected absolute error against the noiseless label at every action.
    g = torch.Generator().manual_seed(0)
    f = mu + var.sqrt() * torch.randn(65536, mu.numel(), generator=g, dtype=mu.dtype)
    y = torch.bucketize(f.contiguous(), b.contiguous(), right=True)  # 65536 x N noiseless labels
    risk = torch.stack([(y - k).abs().double().mean(0) for k in range(5)])  # 5 x N
    chosen = risk.gather(0, mean_labels.unsqueeze(0))[0]
    # adjacent risks differ by 2 P(y <= k) - 1, whose MC error is at most 2 * 0.5 / 256 = 0.0039: 5 sigma
    assert bool((chosen <= risk.min(0).values + 0.02).all())
    with pytest.raises(ValueError, match="method must be one of"):
        loop.predict_labels(X, method="mode")
