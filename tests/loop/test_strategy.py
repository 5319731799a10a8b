"""Generation strategies and refit policies: the order of the loop is explicit and replaceable."""

from __future__ import annotations

import pytest
import torch

from roial_torch.loop import (
    ROIAL,
    AcquisitionStep,
    GenerationStrategy,
    RandomStep,
    RefitPolicy,
    ValidationStep,
    roial_strategy,
)
from roial_torch.simulation import GPPriorLandscape, SimulatedUser
from roial_torch.spaces import unit_grid
from roial_torch.vocabulary import Suggestion


def _run(loop, user, trials):
    previous, out = None, []
    for _ in range(trials):
        s = loop.suggest()
        label, pref = user.answer(s.as_tensor(), previous)
        loop.observe(s.action, ordinal=label, preference=pref)
        out.append(s)
        previous = s.as_tensor()
    return out


def test_steps_run_in_order_and_the_last_goes_on():
    space = unit_grid(2, 8)
    user = SimulatedUser(GPPriorLandscape(2, seed=1), space=space, seed=1)
    strategy = GenerationStrategy([RandomStep(3), AcquisitionStep("roi-uncertainty", num_trials=2),
                                   AcquisitionStep("roial")])
    out = _run(ROIAL(space, strategy=strategy, seed=1), user, 8)
    assert [s.kind for s in out] == ["random"] * 3 + ["acquisition"] * 5
    assert [s.acquisition for s in out[3:]] == ["roi-uncertainty"] * 2 + ["roial"] * 3
    assert strategy.training_trials is None and strategy.phase_of(100) == "training"
    assert [strategy.step_at(i)[1] for i in (0, 2, 3, 4, 5, 50)] == [0, 0, 3, 3, 5, 5]


def test_the_default_strategy_is_the_papers_order():
    s = roial_strategy(training_trials=5, validation_trials=2)
    assert [type(x).__name__ for x in s.steps] == ["RandomStep", "AcquisitionStep", "ValidationStep"]
    assert [x.num_trials for x in s.steps] == [1, 4, 2] and s.training_trials == 5
    assert [s.phase_of(i) for i in range(8)] == ["training"] * 5 + ["validation"] * 3
    with pytest.raises(ValueError, match="training_trials must be a positive integer"):
        roial_strategy(training_trials=0)
    with pytest.raises(ValueError, match="smaller than initial_random"):
        roial_strategy(training_trials=2, initial_random=3)


def test_strategies_are_validated():
    with pytest.raises(ValueError, match="num_trials=None but is not the last step"):
        GenerationStrategy([AcquisitionStep(), RandomStep(1)])
    with pytest.raises(ValueError, match="training steps cannot follow a validation step"):
        GenerationStrategy([RandomStep(1), ValidationStep(2), AcquisitionStep()])
    with pytest.raises(TypeError, match="not a generation step"):
        GenerationStrategy([RandomStep(1), object()])
    with pytest.raises(ValueError, match="at least one step"):
        GenerationStrategy([])
    with pytest.raises(TypeError, match="either acquisition= or strategy="):
        ROIAL(unit_grid(1, 4), acquisition="random", strategy=[RandomStep(None)])
    with pytest.raises(ValueError, match="num_trials must be a non-negative integer"):
        RandomStep(-1)


class EveryOther:
    """A user-written step: alternately the lowest and highest action of a 1-D grid."""

    phase = "training"
    num_trials = None

    def generate(self, context):
        X = context.space.candidates()
        i = 0 if context.trial_index % 2 == 0 else X.shape[0] - 1
        return Suggestion(context.trial_index, X[i], kind="acquisition", acquisition="every-other", index=i)


def test_a_user_step_replaces_the_model_based_step():
    space = unit_grid(1, 5)
    loop = ROIAL(space, strategy=[RandomStep(1), EveryOther()], seed=0)
    s0 = loop.suggest()
    loop.observe(s0.action, ordinal=1)
    actions = []
    for k in range(4):
        s = loop.suggest()
        actions.append(s.action)
        loop.observe(s.action, ordinal=k % 5, preference="better" if s.ask_preference else None)
    assert actions == [(1.0,), (0.0,), (1.0,), (0.0,)] and loop.model.num_datapoints <= 3


def test_refit_policy_schedule_and_learned_hyperparameters():
    policy = RefitPolicy(every=3, start_after=6)
    assert [n for n in range(1, 16) if policy.due(n)] == [6, 9, 12, 15]
    with pytest.raises(ValueError, match="unknown hyperparameter"):
        RefitPolicy(every=2, learn=("ordinal_noise", "lengthscale"))
    with pytest.raises(ValueError, match="every must be a positive integer"):
        RefitPolicy(every=0)
    space = unit_grid(2, 8)
    user = SimulatedUser(GPPriorLandscape(2, seed=2), space=space, seed=2)
    loop = ROIAL(space, seed=2, refit=RefitPolicy(every=6, learn=("ordinal_noise",)))
    lik = loop._setup.ordinal_likelihood
    gaps_before = lik.threshold_gaps.detach().clone()
    _run(loop, user, 6)
    (entry,) = loop.refits
    model = loop.model
    assert entry["after_trial"] == 5
    # only c_o moved; the other hyperparameters kept their values and their learnable flags
    assert entry["values"]["ordinal_noise"] != pytest.approx(0.1)
    torch.testing.assert_close(model.ordinal_likelihood.threshold_gaps.detach(), gaps_before)
    assert model.covar_module.base_kernel.lengthscale.detach().reshape(-1).tolist() == pytest.approx([0.2, 0.2])
    assert model.preference_likelihood.noise.item() == pytest.approx(0.02)
    assert model.ordinal_likelihood.raw_threshold_gaps.requires_grad  # flags restored after the fit


def test_scoring_by_blocks_makes_the_suggestions_of_one_pass():
    """Every action of unit_grid(3, 20) by blocks of 1,000 (max_candidates=None) against the default
    one pass over the listed grid, both loops given the same answers."""
    space = unit_grid(3, 20)
    user = SimulatedUser(GPPriorLandscape(3, lengthscale=0.15, seed=3), space=space, seed=3)
    one = ROIAL(space, seed=3, acquisition="roial", subset_size="all")
    blocks = ROIAL(space, seed=3, subset_size="all", strategy=roial_strategy(max_candidates=None, block_size=1000))
    previous = None
    for k in range(8):
        a, b = one.suggest(), blocks.suggest()
        assert (a.kind, a.num_candidates, a.num_in_roi, a.roi_fallback) == (
            b.kind, b.num_candidates, b.num_in_roi, b.roi_fallback), k
        if a.kind == "acquisition":
            assert b.acquisition_value == pytest.approx(a.acquisition_value, abs=1e-12), k
            if a.index != b.index:  # an exact tie, broken by rounding
                with torch.no_grad():
                    u = space.normalize(torch.stack([a.as_tensor(), b.as_tensor()]))
                    mean, var = one.model.predict(u)
                assert torch.allclose(mean[0], mean[1], atol=1e-12) and torch.allclose(var[0], var[1], atol=1e-12)
        else:
            assert a.action == b.action
        assert b.index == space.index(b.as_tensor()) and b.action == tuple(space.candidates()[b.index].tolist())
        label, pref = user.answer(a.as_tensor(), previous)
        one.observe(a.action, ordinal=label, preference=pref)
        blocks.observe(a.action, ordinal=label, preference=pref)
        previous = a.as_tensor()


def test_a_random_subset_larger_than_a_block_is_scored_by_blocks_of_it():
    space = unit_grid(2, 300)  # 90,000 actions, 5,000 random ones per trial
    user = SimulatedUser(GPPriorLandscape(2, seed=8), thresholds=[-0.5, -0.1, 0.3, 0.7], seed=8)
    one = ROIAL(space, seed=8, strategy=[RandomStep(1), AcquisitionStep(subset_size=5000)])
    blocks = ROIAL(space, seed=8, strategy=[RandomStep(1), AcquisitionStep(subset_size=5000, block_size=700)])
    previous = None
    for k in range(5):
        a, b = one.suggest(), blocks.suggest()
        assert (a.num_candidates, a.num_in_roi) == (b.num_candidates, b.num_in_roi), k
        assert a.index == b.index and (a.acquisition_value is None or
                                       b.acquisition_value == pytest.approx(a.acquisition_value, abs=1e-12)), k
        label, pref = user.answer(a.as_tensor(), previous)
        one.observe(a.action, ordinal=label, preference=pref)
        blocks.observe(a.action, ordinal=label, preference=pref)
        previous = a.as_tensor()


def _listing_forbidden(monkeypatch):
    """Fail if a grid is listed; record the sizes of the index blocks turned into actions."""
    from roial_torch.spaces import GridSpace

    sizes = []
    at = GridSpace.candidates_at
    monkeypatch.setattr(GridSpace, "candidates", lambda self: pytest.fail("the grid was listed"))
    monkeypatch.setattr(GridSpace, "candidates_at", lambda self, index: sizes.append(len(index)) or at(self, index))
    return sizes


def test_every_action_of_a_grid_is_scored_without_listing_it(monkeypatch):
    space = unit_grid(4, 12)  # 20,736 actions
    sizes = _listing_forbidden(monkeypatch)
    user = SimulatedUser(GPPriorLandscape(4, seed=5), thresholds=[-0.5, -0.1, 0.3, 0.7], seed=5)
    loop = ROIAL(space, seed=5, subset_size="all", strategy=roial_strategy(max_candidates=None, block_size=4096))
    out = _run(loop, user, 5)
    assert [s.kind for s in out] == ["random"] + ["acquisition"] * 4
    assert all(s.num_candidates == (space.size if s.num_in_roi is None else s.num_in_roi) for s in out[1:])
    assert all(0 < s.num_in_roi <= space.size for s in out[1:])
    assert max(sizes) == 4096 and sum(s == 4096 for s in sizes) >= 4 * (space.size // 4096)


def test_a_space_above_the_cap_is_sampled_and_validated_without_listing_it(monkeypatch):
    space = unit_grid(2, 300)  # 90,000 actions: 50,000 random ones per trial, plus the tried ones
    sizes = _listing_forbidden(monkeypatch)
    user = SimulatedUser(GPPriorLandscape(2, seed=6), thresholds=[-0.5, -0.1, 0.3, 0.7], seed=6)
    loop = ROIAL(space, seed=6, training_trials=3, validation_trials=4)
    out = _run(loop, user, 3)
    assert all(s.num_candidates <= 50_003 for s in out[1:]) and max(sizes) <= 50_003
    plan = loop.suggest_validation()
    assert len(plan) == 4 and max(sizes) <= 65_536
    for s in plan:
        assert s.index == space.index(s.as_tensor()) and s.index not in {t.index for t in out}
        assert s.predicted_label == int(loop.predict_labels(s.as_tensor().unsqueeze(0))[0])


def test_candidate_settings_are_validated():
    for bad in (0, -3, 1.5, True, "all"):
        with pytest.raises(ValueError, match="max_candidates must be a positive integer or None"):
            AcquisitionStep(max_candidates=bad)
    for bad in (0, None, 2.0, False):
        with pytest.raises(ValueError, match="block_size must be a positive integer"):
            AcquisitionStep(block_size=bad)
    with pytest.raises(ValueError, match="block_size must be a positive integer"):
        roial_strategy(block_size=0)
    step = roial_strategy(max_candidates=None, block_size=10).steps[1]
    assert step.max_candidates is None and step.block_size == 10
