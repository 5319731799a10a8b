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
