"""The loop learns the participant: hyperparameter policies, lazy refreshes, the mixture's rules."""

from __future__ import annotations

import pytest
import torch

from roial_torch.loop import ROIAL, RefitPolicy
from roial_torch.loop.learning import HyperparameterLearner
from roial_torch.loop.validation import predict_labels
from roial_torch.presets import (
    DEFAULT,
    HYPERPARAMETER_POLICIES,
    HyperparameterPolicy,
    SettingError,
    get_hyperparameter_policy,
)
from roial_torch.simulation import GPPriorLandscape, SimulatedUser
from roial_torch.simulation.runner import run_trials
from roial_torch.spaces import unit_grid

SPACE = unit_grid(2, 8)


def _run(loop, n, *, seed=4, touch=False):
    user = SimulatedUser(GPPriorLandscape(2, seed=seed), space=loop.space, seed=seed)
    prev = loop.trials[-1].as_tensor() if loop.trials else None
    for _ in range(n):
        s = loop.suggest()
        x = s.as_tensor()
        label, pref = user.answer(x, prev)
        loop.observe(x, ordinal=label, preference=pref, trial_index=s.trial_index)
        prev = x
        if touch:
            loop.model  # what a live page does after every answer
    return loop


# ---------------------------------------------------------------------- the policy value
def test_policy_names_schedule_and_errors():
    assert set(HYPERPARAMETER_POLICIES) == {"fixed", "map", "posterior", "map-queries", "learn-all"}
    everything = get_hyperparameter_policy("learn-all")
    assert (everything.mode, everything.queries, everything.fixed_or_learned) == ("posterior", "fixed", ("lengthscales",))
    assert everything.names == ("ordinal_noise", "threshold_gaps", "preference_noise", "lengthscales")
    p = get_hyperparameter_policy("posterior")
    assert p.mode == "posterior" and p.queries == "fixed" and p.name == "posterior"
    assert p.names == ("ordinal_noise", "threshold_gaps", "preference_noise")
    assert [n for n in range(1, 46) if p.due(n)] == [10, 20, 30, 40]
    assert [p.last_due(n) for n in (9, 10, 19, 20)] == [None, 10, 10, 20]
    assert not get_hyperparameter_policy("fixed").due(10) and get_hyperparameter_policy(None).name == "fixed"
    custom = get_hyperparameter_policy({"name": "map", "every": 3})
    assert custom.mode == "map" and custom.every == 3 and custom.name == "custom"
    assert HyperparameterPolicy.from_dict(custom.to_dict()) == custom
    with pytest.raises(SettingError, match="hyperparameters mode"):
        HyperparameterPolicy(mode="maximum")
    with pytest.raises(SettingError, match="'learned' queries need a learning mode"):
        HyperparameterPolicy(mode="fixed", queries="learned")
    assert HyperparameterPolicy(mode="posterior", queries="learned").queries == "learned"
    with pytest.raises(SettingError, match="unknown key"):
        get_hyperparameter_policy({"mode": "map", "evry": 3})
    with pytest.raises(SettingError, match="must be one of"):
        get_hyperparameter_policy("maps")
    with pytest.raises(ValueError, match="unknown hyperparameter"):
        HyperparameterPolicy(mode="map", learn=("lengthscale",))


def test_a_refit_policy_is_a_hyperparameter_policy_and_presets_carry_one():
    refit = RefitPolicy(every=4, start_after=8, learn=("ordinal_noise",), fit_options={"max_attempts": 2})
    p = get_hyperparameter_policy(refit)
    assert (p.mode, p.queries, p.every, p.start_after, p.learn, dict(p.fit_options)) == (
        "map", "learned", 4, 8, ("ordinal_noise",), {"max_attempts": 2})
    assert [n for n in range(1, 20) if p.due(n)] == [n for n in range(1, 20) if refit.due(n)]
    assert DEFAULT.policy.name == "learn-all"  # the default learns what the user sees, the lengthscales too
    assert DEFAULT.replace(refit=refit).policy == p  # the refit policy given replaces it
    assert DEFAULT.replace(refit=refit).replace(hyperparameters="posterior").refit is None
    with pytest.raises(SettingError, match="not both"):
        DEFAULT.replace(refit=refit, hyperparameters="map")
    preset = DEFAULT.replace(hyperparameters={"mode": "posterior", "num_samples": 4})
    assert preset.policy.num_samples == 4
    again = DEFAULT.replace(**{k: v for k, v in preset.to_dict().items() if k in ("hyperparameters",)})
    assert again.policy == preset.policy
    assert DEFAULT.replace(hyperparameters="map").to_dict()["hyperparameters"] == "map"
    with pytest.raises(TypeError, match="not both"):
        ROIAL(SPACE, refit=refit, hyperparameters="map")


# ---------------------------------------------------------------------- queries and laziness
def test_policies_with_fixed_queries_choose_the_fixed_loops_actions():
    fixed = _run(ROIAL(SPACE, seed=3, hyperparameters="fixed"), 14, touch=True)
    for name in ("map", "posterior"):
        loop = _run(ROIAL(SPACE, seed=3, hyperparameters=name), 14, touch=True)
        assert [t.action for t in loop.trials] == [t.action for t in fixed.trials], name
        assert torch.equal(loop.query_model.utility, fixed.model.utility)
        assert not torch.equal(loop.predict(SPACE.candidates())[0], fixed.predict(SPACE.candidates())[0])


def test_observe_never_refreshes_and_the_next_need_does(monkeypatch):
    import roial_torch.mlls as mlls

    calls = []
    real = mlls.fit_hyperparameters

    def counting(model, **kwargs):
        calls.append(model.num_datapoints)
        return real(model, **kwargs)

    monkeypatch.setattr(mlls, "fit_hyperparameters", counting)
    loop = ROIAL(SPACE, seed=1, hyperparameters=HyperparameterPolicy(mode="map", every=4, start_after=4))
    _run(loop, 8)  # refreshes due after trials 4 and 8: none computed (nobody asked for predictions)
    assert calls == [] and loop.hyperparameter_report()["pending"]
    loop.predict_labels(SPACE.candidates())
    assert calls == [8]  # only the last due refresh: the one after trial 4 was superseded unseen
    loop.roi_mask(), loop.model, loop.thresholds
    assert calls == [8]  # computed once
    report = loop.hyperparameter_report()
    assert report["refreshes"] == 1 and not report["pending"] and report["last"]["after_trial"] == 8
    assert report["last"]["values"]["ordinal_noise"] == pytest.approx(float(loop.model.ordinal_likelihood.noise.detach()))
    assert report["query"]["ordinal_noise"] == pytest.approx(DEFAULT.ordinal_noise)


@pytest.mark.parametrize("name", ["map", "posterior"])
def test_a_refresh_depends_on_its_trials_alone(name):
    """Asked after every answer, or once at the end, or replayed: the same prediction model."""
    policy = HyperparameterPolicy(mode=name, every=4, start_after=4, num_samples=4)
    eager = _run(ROIAL(SPACE, seed=2, hyperparameters=policy), 10, touch=True)
    lazy = _run(ROIAL(SPACE, seed=2, hyperparameters=policy), 10)
    replayed = ROIAL(SPACE, seed=2, hyperparameters=policy).replay(eager.trials)
    X = SPACE.candidates()
    reference = eager.predict(X)
    for other in (lazy, replayed):
        torch.testing.assert_close(other.predict(X), reference, rtol=0, atol=1e-9)
    assert eager.hyperparameter_report()["refreshes"] == 2 and lazy.hyperparameter_report()["refreshes"] == 1


def test_the_map_prediction_model_is_an_independent_fit_on_the_same_answers():
    from roial_torch.mlls import fit_hyperparameters, hyperparameter_values

    loop = _run(ROIAL(SPACE, seed=5, hyperparameters=HyperparameterPolicy(mode="map", every=12, start_after=12)), 12)
    shown = loop.model
    fresh = loop.query_model._copy()  # the same answers, the preset's values
    fit_hyperparameters(fresh, learn=("ordinal_noise", "threshold_gaps", "preference_noise"))
    got, want = hyperparameter_values(shown), hyperparameter_values(fresh)
    for key in ("ordinal_noise", "thresholds", "preference_noise", "lengthscales"):
        assert got[key] == pytest.approx(want[key], rel=1e-6), key
    assert got["lengthscales"] == pytest.approx([0.2, 0.2])  # not learned by default
    torch.testing.assert_close(loop.predict(SPACE.candidates()), fresh.predict(SPACE.candidates()))


def test_a_failed_refresh_warns_keeps_the_fixed_values_and_the_study_goes_on(monkeypatch):
    from botorch.exceptions.errors import ModelFittingError

    import roial_torch.mlls as mlls

    def failing(model, **kwargs):
        raise ModelFittingError("no luck")

    monkeypatch.setattr(mlls, "fit_hyperparameters", failing)
    loop = _run(ROIAL(SPACE, seed=2, hyperparameters=HyperparameterPolicy(mode="map", every=3, start_after=3)), 3)
    with pytest.warns(RuntimeWarning, match="after trial 3 failed"):
        model = loop.model
    assert model is loop.query_model
    assert loop.hyperparameter_report()["failed"] == 1
    _run(loop, 1)
    assert loop.num_trials == 4


def test_the_learner_in_a_benchmark_matches_the_loop():
    """``benchmarks/learning_policies.py`` feeds learners from a fixed loop: the same model."""
    policy = HyperparameterPolicy(mode="posterior", every=5, start_after=5, num_samples=3)
    loop = _run(ROIAL(SPACE, seed=6, hyperparameters=policy), 11)
    fixed = ROIAL(SPACE, seed=6, hyperparameters="fixed")
    learner = HyperparameterLearner(policy, 6)
    user = SimulatedUser(GPPriorLandscape(2, seed=4), space=SPACE, seed=4)
    for _ in run_trials(fixed, user, 11):
        learner.note(fixed.num_training_trials, fixed.query_model, trial_index=fixed.num_trials - 1)
    X = SPACE.normalize(SPACE.candidates())
    torch.testing.assert_close(learner.prediction_model(fixed.query_model).predict(X), loop.model.predict(X))


# ---------------------------------------------------------------------- the mixture's rules
@pytest.fixture(scope="module")
def mixture_loop():
    policy = HyperparameterPolicy(mode="posterior", every=12, start_after=12, num_samples=6)
    return _run(ROIAL(SPACE, seed=7, hyperparameters=policy), 12, seed=9)


def _monte_carlo(model, U, draws=40000, seed=0):
    """Draws of the utility from the mixture: a member uniformly, then its Laplace marginal."""
    g = torch.Generator().manual_seed(seed)
    means, variances = model.predict_members(U)  # K x m
    k = torch.randint(means.shape[0], (draws,), generator=g)
    f = means[k] + variances[k].sqrt() * torch.randn(draws, U.shape[0], generator=g, dtype=U.dtype)
    return k, f


def test_the_mixtures_mean_variance_and_noiseless_labels_against_monte_carlo(mixture_loop):
    model = mixture_loop.model
    assert type(model).__name__ == "FullyBayesianOrdinalPreferenceGP" and model.num_mcmc_samples == 6
    b = model.thresholds
    assert not torch.allclose(b[0], b[1]) and torch.allclose(b[:, 0], b[0, 0].expand(6))  # gauge: b_1 shared
    U = SPACE.normalize(SPACE.candidates()[::5])
    k, f = _monte_carlo(model, U)
    mean, var = model.predict(U)
    se = (var / f.shape[0]).sqrt()
    assert ((f.mean(0) - mean).abs() < 5 * se).all()
    torch.testing.assert_close(f.var(0), var, rtol=0.05, atol=1e-4)
    labels = (f.unsqueeze(-1) >= b[k].unsqueeze(1)).sum(-1)  # each draw's noiseless label, its member's thresholds
    probs = torch.stack([(labels == j).double().mean(0) for j in range(5)], -1)
    torch.testing.assert_close(model.noiseless_label_probabilities(U), probs, rtol=0, atol=0.012)
    median = (probs.cumsum(-1) < 0.5).sum(-1)
    predicted = predict_labels(model, U)
    close = (probs.cumsum(-1) - 0.5).abs().min(-1).values < 0.02  # Monte Carlo cannot decide these
    assert torch.equal(predicted[~close], median[~close])
    assert torch.equal(mixture_loop.predict_labels(SPACE.candidates()[::5]), predicted)


def test_the_mixtures_region_of_interest_and_reported_label_probabilities(mixture_loop):
    model = mixture_loop.model
    X = SPACE.candidates()
    U = SPACE.normalize(X)
    mean, var = model.predict(U)
    lam = mixture_loop.roi_lambda
    want = mean + lam * var.sqrt() > model.first_threshold
    assert torch.equal(mixture_loop.roi_mask(X), want) and 0 < int(want.sum()) < want.numel()
    # a reported label's probability: each member's likelihood (its c_o, its thresholds), averaged
    k, f = _monte_carlo(model, U[::7], draws=20000, seed=1)
    # the batched likelihood on draws x 1 x m: every draw under every member's likelihood (draws x K x m x r)
    stacked = model.ordinal_likelihood(f.unsqueeze(-2)).probs
    mc = stacked[torch.arange(k.numel()), k].mean(0)
    torch.testing.assert_close(model.label_probabilities(U[::7]), mc, rtol=0, atol=0.01)


def test_one_member_reduces_to_the_single_model():
    from roial_torch.models.fully_bayesian import load_hyperparameter_samples

    loop = _run(ROIAL(SPACE, seed=8), 9)
    single = loop.model
    one = load_hyperparameter_samples(single, {"ordinal_noise": single.ordinal_likelihood.noise.detach().reshape(1, 1)})
    U = SPACE.normalize(SPACE.candidates())
    assert torch.equal(predict_labels(one, U), predict_labels(single, U))


def test_the_noise_report_of_a_posterior_loop_is_its_mixture_and_a_refit_is_asked_for(mixture_loop):
    from roial_torch.mlls import noise_report

    in_force = mixture_loop.hyperparameters_in_force()
    assert (in_force.source, in_force.after_trial, in_force.trial_index, in_force.num_samples) == ("refresh", 12, 11, 6)
    report = noise_report(mixture_loop)
    assert report.samples is in_force.samples  # the mixture's members, not new draws
    assert (report.source, report.mixture, report.num_samples, report.policy) == ("refresh", True, 6, "custom")
    c_o = in_force.samples.values["ordinal_noise"][:, 0]
    q = torch.quantile(c_o, torch.tensor([0.5, 0.05, 0.95], dtype=c_o.dtype)).tolist()
    assert report.quantities["c_o"] == pytest.approx(tuple(q))
    last = mixture_loop.hyperparameter_report()["last"]["values"]["ordinal_noise"]
    assert report.in_force["c_o"] == pytest.approx(last["median"][0]) == pytest.approx(in_force.values["ordinal_noise"])
    assert in_force.intervals["ordinal_noise"][0] == pytest.approx(last["interval"][0])
    assert "the mixture's members, 6 samples" in str(report) and "fitted on the answers up to trial #12" in str(report)
    with pytest.raises(ValueError, match="num_samples: the values in force are the mixture of the policy's 6 posterior "
                                         "samples, reported as they are; .* refit=True"):
        noise_report(mixture_loop, num_samples=16)
    fresh = noise_report(mixture_loop, refit=True, num_samples=16, generator=3)
    direct = noise_report(mixture_loop.query_model, num_samples=16, generator=3)
    assert type(mixture_loop.model).__name__ == "FullyBayesianOrdinalPreferenceGP"
    assert fresh.quantities == direct.quantities and fresh.map_values == direct.map_values
    assert (fresh.source, direct.source) == ("fresh", "model") and (fresh.num_labels, fresh.num_comparisons) == (12, 11)
    assert str(fresh).startswith("A fresh posterior of every answer (refit=True), not the values the user's model uses: "
                                 "policy custom: c_o ")


# ---------------------------------------------------------------------- queries on the mixture
def test_learned_queries_under_a_posterior_are_chosen_on_the_mixture():
    """issue 29: with ``queries="learned"`` and ``mode="posterior"`` the acquisitions (a built-in one,
    a user's factory, BoTorch's UCB) take the mixture the user sees."""
    from botorch.acquisition import UpperConfidenceBound
    from botorch.utils.transforms import is_fully_bayesian

    policy = HyperparameterPolicy(mode="posterior", queries="learned", every=5, start_after=5, num_samples=3)
    seen = []

    def factory(model, context):  # a user's acquisition: BoTorch's UCB, which averages over the members
        seen.append(model)
        return UpperConfidenceBound(model, beta=4.0)

    loop = _run(ROIAL(SPACE, seed=11, hyperparameters=policy, acquisition=factory), 9)
    assert not is_fully_bayesian(seen[0]) and is_fully_bayesian(seen[-1]) and seen[-1].num_mcmc_samples == 3
    # from the first refresh on (after trial 5), the queries' model is the model the user sees
    assert loop.query_model is loop.model and is_fully_bayesian(loop.model)
    assert seen[-1].num_datapoints == loop.model.num_datapoints - 1  # the last query saw trials 0..7
    fixed = _run(ROIAL(SPACE, seed=11, hyperparameters="posterior", acquisition=factory), 9)
    assert [t.action for t in loop.trials[:5]] == [t.action for t in fixed.trials[:5]]  # before the first refresh
    assert [t.action for t in loop.trials] != [t.action for t in fixed.trials]
    # a replay of the answers reproduces the next query
    again = ROIAL(SPACE, seed=11, hyperparameters=policy, acquisition=factory).replay(loop.trials)
    assert again.suggest().action == loop.suggest().action
    report = loop.hyperparameter_report()
    assert report["queries"] == "learned" and len(report["query"]["ordinal_noise"]) == 3  # the members'
    # the built-in default (ROI variance reduction) and the paper's rule run on the mixture too
    for name in ("roi-variance", "roial"):
        other = _run(ROIAL(SPACE, seed=12, hyperparameters=policy, acquisition=name), 7)
        assert is_fully_bayesian(other.query_model) and other.suggest().acquisition_value is not None


@pytest.fixture(scope="module")
def map_loop():
    return _run(ROIAL(SPACE, seed=3, hyperparameters="map"), 13, seed=5)  # a MAP refresh after training trial 10


def test_the_values_in_force_are_those_of_the_model_shown(map_loop):
    in_force = map_loop.hyperparameters_in_force()
    last = map_loop.hyperparameter_report()["last"]
    assert (in_force.policy, in_force.source, in_force.after_trial, in_force.trial_index) == ("map", "refresh", 10, 9)
    assert in_force.next_refresh == 20 and in_force.learned == ("ordinal_noise", "threshold_gaps", "preference_noise")
    shown = map_loop.model.ordinal_likelihood
    assert in_force.values["ordinal_noise"] == last["values"]["ordinal_noise"] == shown.noise.item()
    assert in_force.values["thresholds"] == pytest.approx(shown.thresholds.tolist())
    assert in_force.values["threshold_gaps"] == pytest.approx(shown.thresholds.diff().tolist())
    assert in_force.model.num_datapoints <= 10 and in_force.model.feedback.ordinal_indices.numel() == 10
    assert in_force.describe() == (f"policy map: c_o {shown.noise.item():.3g}, c_p "
                                   f"{map_loop.model.preference_likelihood.noise.item():.3g}, gaps "
                                   + " / ".join(f"{g:.3g}" for g in shown.thresholds.diff().tolist())
                                   + " (MAP, fitted on the answers up to trial #10)")
    import json

    assert json.loads(json.dumps(in_force.to_dict()))["values"]["ordinal_noise"] == shown.noise.item()


def test_the_values_in_force_before_a_refresh_and_after_a_manual_refit():
    loop = _run(ROIAL(SPACE, seed=3), 4, seed=5)
    before = loop.hyperparameters_in_force()
    assert (before.source, before.after_trial, before.next_refresh, before.learned) == ("preset", None, 10, ())
    assert before.values["ordinal_noise"] == pytest.approx(DEFAULT.ordinal_noise) and before.model is loop.query_model
    assert "nothing learned yet: the first refresh comes after training trial 10" in before.describe()
    assert ROIAL(SPACE).hyperparameters_in_force().values["preference_noise"] == pytest.approx(DEFAULT.preference_noise)
    fixed = _run(ROIAL(SPACE, seed=3, hyperparameters="fixed"), 4, seed=5)
    assert "the policy learns nothing" in fixed.hyperparameters_in_force().describe()
    fixed.refit()
    refit = fixed.hyperparameters_in_force()
    assert (refit.source, refit.trial_index, refit.after_trial) == ("refit", 3, 4)
    assert refit.values["ordinal_noise"] == fixed.model.ordinal_likelihood.noise.item() != DEFAULT.ordinal_noise


# ---------------------------------------------------------------------- a guess kept or replaced by evidence
def test_fixed_or_learned_is_validated_and_round_trips():
    ls = ("ordinal_noise", "threshold_gaps", "preference_noise", "lengthscales")
    p = HyperparameterPolicy(mode="posterior", learn=ls, fixed_or_learned=["lengthscales"])
    assert p.fixed_or_learned == ("lengthscales",)
    assert HyperparameterPolicy.from_dict(p.to_dict()) == p and p.to_dict()["fixed_or_learned"] == ["lengthscales"]
    assert "fixed_or_learned" not in HyperparameterPolicy(mode="map").to_dict()  # older records unchanged
    with pytest.raises(SettingError, match="needs mode 'posterior'"):
        HyperparameterPolicy(mode="map", learn=ls, fixed_or_learned=["lengthscales"])
    with pytest.raises(SettingError, match="must be some of the learned names"):
        HyperparameterPolicy(mode="posterior", fixed_or_learned=["lengthscales"])
    with pytest.raises(SettingError, match="must be a list of hyperparameter names"):
        HyperparameterPolicy(mode="posterior", learn=ls, fixed_or_learned="lengthscales")


def test_a_model_average_refresh_keeps_the_preset_in_some_members_and_replays():
    ls = ("ordinal_noise", "threshold_gaps", "preference_noise", "lengthscales")
    policy = HyperparameterPolicy(mode="posterior", learn=ls, fixed_or_learned=["lengthscales"], every=6,
                                  start_after=6, num_samples=4)
    eager = _run(ROIAL(SPACE, seed=2, hyperparameters=policy), 12, touch=True)
    replayed = ROIAL(SPACE, seed=2, hyperparameters=policy).replay(eager.trials)
    X = SPACE.candidates()
    torch.testing.assert_close(replayed.predict(X), eager.predict(X), rtol=0, atol=1e-9)
    last = eager.hyperparameter_report()["last"]
    k1 = round(4 * last["values"]["fixed_probability"])
    members = eager.model.models if hasattr(eager.model, "models") else None
    lengthscales = (torch.stack([m.covar_module.base_kernel.lengthscale.detach().reshape(-1) for m in members])
                    if members is not None else eager.model.covar_module.base_kernel.lengthscale.detach().reshape(4, -1))
    preset = torch.full((SPACE.dim,), DEFAULT.lengthscales, dtype=lengthscales.dtype)
    assert torch.allclose(lengthscales[:k1], preset.expand(k1, -1))
    assert not torch.isclose(lengthscales[k1:], preset).all(-1).any()
    # the values in force say how likely the preset's lengthscales are, and which lengthscales are shown
    record = eager.hyperparameters_in_force().to_dict()
    assert record["fixed_probability"] == pytest.approx(last["values"]["fixed_probability"])
    median = torch.quantile(lengthscales.double(), 0.5, dim=0)
    assert record["values"]["lengthscales"] == pytest.approx(median.tolist())
    shown = " / ".join(f"{x:.3g}" for x in median.tolist())
    assert (f"lengthscales {shown}, the preset's kept with probability {record['fixed_probability']:.2f} (the medians"
            in eager.hyperparameters_in_force().describe())
