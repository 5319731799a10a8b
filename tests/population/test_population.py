import json
import pickle
import warnings

import pytest
import torch

from roial_torch.loop import ROIAL
from roial_torch.population import ParticipantData, Population
from roial_torch.simulation import GPPriorLandscape, SimulatedUser
from roial_torch.simulation.population import MixedLandscape
from roial_torch.simulation.runner import run_trials
from roial_torch.spaces import unit_grid

SPACE = unit_grid(2, 8)


def _user(k, share=0.8, seed=0):
    shared = GPPriorLandscape(2, lengthscale=0.3, seed=100 + seed)
    return SimulatedUser(MixedLandscape(shared, GPPriorLandscape(2, lengthscale=0.3, seed=200 + 10 * seed + k), share),
                         space=SPACE, seed=k, reference_points=SPACE.candidates())


def _loops(count=3, trials=10, **kw):
    loops = []
    for k in range(count):
        loop = ROIAL(SPACE, seed=k, hyperparameters="fixed", **kw)
        for _ in run_trials(loop, _user(k), trials):
            pass
        loops.append(loop)
    return loops


@pytest.fixture(scope="module")
def loops():
    return _loops()


@pytest.fixture(scope="module")
def population(loops):
    return Population.fit(loops, names=["a", "b", "c"], max_iterations=25, progress=False)


def _store(path, loop):
    from roial_torch.studies import StudyConfig, StudyStore

    config = StudyConfig(path.stem, SPACE, [(f"c{i}", "") for i in range(5)], (0.2, 0.2),
                         thresholds=loop.settings.thresholds)
    store = StudyStore.create(path, config)
    for t in loop.trials:
        store.append_trial(t.action, label=t.label, preference=t.preference)
    return store


def test_loops_stores_and_paths_give_the_same_population(tmp_path, loops):
    stores = [_store(tmp_path / f"p{k}.roial", loop) for k, loop in enumerate(loops)]
    a = Population.build(loops).model
    b = Population.build(stores).model
    c = Population.build([s.path for s in stores]).model
    for m in (b, c):
        assert torch.equal(m.datapoints, a.datapoints)
        assert torch.equal(m.ordinal_labels, a.ordinal_labels) and torch.equal(m.comparisons, a.comparisons)
    assert Population.build(stores).names == ["p0", "p1", "p2"]
    for s in stores:
        s.close()


def test_the_fit_says_what_it_learned(population):
    summary = population.summary()
    json.dumps(summary)  # JSON-serialisable
    assert summary["num_participants"] == 3 and len(summary["shares"]) == 3
    assert [p["name"] for p in summary["participants"]] == ["a", "b", "c"]
    assert set(summary["distributions"]) == {"population_share", "ordinal_noise", "threshold_gaps",
                                              "first_threshold", "preference_noise"}
    fit = population.fit_report
    assert fit["objective_after"] > fit["objective_before"] and fit["iterations"] > 0
    assert "participant" in str(population) and "share" in repr(population)
    mean, var = population.shared_landscape(SPACE.candidates())
    assert mean.shape == var.shape == (64,) and bool((var > 0).all())
    m_b, _ = population.personal_deviation(SPACE.candidates()[:5], "b")
    assert m_b.shape == (5,)


def test_a_fit_is_deterministic_and_a_population_pickles(loops, population):
    again = Population.fit(loops, names=["a", "b", "c"], max_iterations=25, progress=False)
    assert torch.equal(again.shares, population.shares)
    restored = pickle.loads(pickle.dumps(population))
    assert torch.equal(restored.shares, population.shares)


def test_errors_name_what_is_wrong(loops):
    with pytest.raises(ValueError, match="at least one"):
        Population.fit([], progress=False)
    other = ROIAL(unit_grid(2, 9), seed=0, hyperparameters="fixed")
    for _ in run_trials(other, _user(0), 2):
        pass
    with pytest.raises(ValueError, match="another action space"):
        Population.build([loops[0], other])
    scale = ROIAL(SPACE, seed=0, hyperparameters="fixed", thresholds=(-0.5, 0.0, 0.5))
    for _ in run_trials(scale, SimulatedUser(GPPriorLandscape(2, seed=3), num_categories=4, space=SPACE,
                                             reference_points=SPACE.candidates()), 2):
        pass
    with pytest.raises(ValueError, match="4-category scale"):
        Population.build([loops[0], scale])
    with pytest.raises(ValueError, match="no training answer"):
        Population.build([loops[0], ROIAL(SPACE)])
    with pytest.raises(ValueError, match="cannot learn"):
        Population.fit(loops, learn=("outputscale",), progress=False)
    with pytest.raises(ValueError, match="unknown hyperparameter"):
        Population.fit(loops, learn=("noise",), progress=False)
    with pytest.raises(TypeError, match="ROIAL loops, StudyStores"):
        Population.build([42])
    with pytest.raises(ValueError, match="not the population's"):
        Population.build(loops).participant_prior(unit_grid(2, 9))


def test_a_new_participants_loop_starts_from_the_population(population):
    loop = ROIAL(SPACE, seed=5, population=population)
    prior = loop.population_prior
    assert loop.model is not None and loop.model.num_datapoints == 0  # the informed prior before any answer
    mean, _ = loop.predict(SPACE.candidates())
    with torch.no_grad():
        want = prior.mean_module(SPACE.normalize(SPACE.candidates()).double())
    torch.testing.assert_close(mean, want)
    s = loop.suggest()
    assert s.kind == ("acquisition" if prior.first_trial == "acquisition" else "random")
    assert loop.policy is population.policy
    assert "population_share" in loop.policy.names
    # hyperparameter priors from the population: the median noise starts the new participant
    assert loop.query_model.ordinal_likelihood.noise.item() == pytest.approx(
        population.distribution("ordinal_noise").median().item())


def test_an_uninformative_population_leaves_the_first_trial_random(loops):
    flat = Population.build(loops, shares=1e-6)  # nothing shared: the prior mean is 0 to rounding
    loop = ROIAL(SPACE, population=flat)
    assert loop.population_prior.first_trial == "random" and loop.population_prior.excluded_fraction == 0.0
    assert loop.suggest().kind == "random"


def test_replays_agree_and_observe_leaves_refits_to_the_next_suggestion(population):
    user = _user(7)
    loop = ROIAL(SPACE, seed=9, population=population)
    prev = None
    for i in range(6):
        s = loop.suggest()
        label, pref = user.answer(s.as_tensor(), prev)
        loop.observe(s.action, ordinal=label, preference=pref, trial_index=s.trial_index)
        prev = s.as_tensor()
        if i == 4:  # the 5th answer makes a refit of the share due: observe only marks it
            assert loop._learner.pending and not loop._learner.refreshes
    nxt = loop.suggest()
    assert len(loop._learner.refreshes) == 1 and "population_share" in loop._learner.refreshes[0]["values"]
    replay = ROIAL(SPACE, seed=9, population=population).replay(loop.trials)
    assert replay.suggest().action == nxt.action
    for a, b in zip(replay.predict(SPACE.candidates()), loop.predict(SPACE.candidates())):
        torch.testing.assert_close(a, b)


def test_a_population_sets_the_modules_and_a_policy_can_be_given(population):
    from roial_torch.likelihoods import OrdinalLikelihood

    with pytest.raises(TypeError, match="population= or ordinal_likelihood"):
        ROIAL(SPACE, population=population, ordinal_likelihood=OrdinalLikelihood([-0.5, 0, 0.5, 1], 0.1))
    fixed = ROIAL(SPACE, population=population, hyperparameters="fixed")
    assert fixed.policy.mode == "fixed"
    U = torch.rand(3, 2, dtype=torch.float64)
    model = pickle.loads(pickle.dumps(fixed.model))  # the informed model pickles (its memos emptied)
    torch.testing.assert_close(model.predict(U)[0], fixed.model.predict(U)[0])


def test_participant_data_carries_a_name_and_only_training_trials(loops):
    data = ParticipantData.from_source(loops[0], "first")
    assert data.name == "first" and all(t.phase == "training" for t in data.trials)
    assert len(data.trials) == 10


def test_a_float32_population_informs_a_float64_loop(loops):
    population = Population.fit(loops, max_iterations=5, progress=False, dtype=torch.float32)
    assert population.model.dtype == torch.float32
    loop = ROIAL(SPACE, seed=1, population=population)
    for _ in run_trials(loop, _user(8), 3):
        pass
    assert loop.model.dtype == torch.float64
    assert population.model.covar_module.personal_kernel.base_kernel.raw_lengthscale.dtype == torch.float32


def test_a_box_space_population_informs_a_box_loop():
    from roial_torch.spaces import BoxSpace, Parameter

    box = BoxSpace([Parameter("a", 0.0, 2.0), Parameter("b", -1.0, 1.0)])
    users = [SimulatedUser(MixedLandscape(GPPriorLandscape(2, lengthscale=0.3, seed=1),
                                          GPPriorLandscape(2, lengthscale=0.3, seed=10 + k), 0.8),
                           space=box, seed=k) for k in range(3)]
    earlier = []
    for k, user in enumerate(users):
        loop = ROIAL(box, seed=k, hyperparameters="fixed", subset_size=64)
        for _ in run_trials(loop, user, 6):
            pass
        earlier.append(loop)
    population = Population.fit(earlier, max_iterations=10, progress=False)
    loop = ROIAL(box, seed=3, population=population, subset_size=64)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for _ in run_trials(loop, users[0], 2):  # the first trial is optimised on the population's prior
            pass
    assert loop.num_trials == 2 and box.contains(loop.trials[-1].as_tensor())
    assert not [w for w in caught if "polish" in str(w.message)]  # finite gradients before any answer


def test_a_hyperparameter_posterior_of_a_new_participant_keeps_the_populations_prior_mean(population):
    from dataclasses import replace

    from roial_torch.presets import HYPERPARAMETER_POLICIES

    policy = replace(HYPERPARAMETER_POLICIES["posterior"], every=2, start_after=2, num_samples=2)
    loop = ROIAL(SPACE, seed=2, population=population, hyperparameters=policy)
    for _ in run_trials(loop, _user(9), 2):
        pass
    mixture = loop.model
    assert getattr(mixture, "_is_fully_bayesian", False)
    U = SPACE.normalize(SPACE.candidates()).double()
    # the batched model carries the informed prior mean, shared by its members
    from roial_torch.models.fully_bayesian import members, set_hyperparameters

    assert mixture.mean_module is not None
    torch.testing.assert_close(mixture.prior_mean(U), loop.query_model.prior_mean(U))
    view = members(mixture)
    assert view.num == 2 and mixture.num_datapoints == loop.query_model.num_datapoints
    values = loop.hyperparameters_in_force().samples.values
    for k in range(view.num):  # each member's mean is its single model's, prior mean included
        single = loop.query_model._copy()
        set_hyperparameters(single, {name: v[k] for name, v in values.items()})
        torch.testing.assert_close(view.predict_mean(U)[k], single.predict(U)[0], atol=1e-6, rtol=0)
        torch.testing.assert_close(mixture.predict_members(U)[0][k], single.predict(U)[0], atol=1e-6, rtol=0)


def test_a_record_rebuilds_the_same_population_without_a_fit(population):
    record = json.loads(json.dumps(population.to_record(sources=["x.roial", "y.roial", "z.roial"])))
    again = Population.from_record(record)
    assert again.names == population.names and again.summary() == population.summary()
    for name, p in population.model.named_parameters():
        assert torch.equal(dict(again.model.named_parameters())[name], p)  # exact: JSON keeps every float
    U = SPACE.normalize(SPACE.candidates()).double()
    for a, b in zip(again.model.shared_posterior(U), Population.from_record(record).model.shared_posterior(U)):
        assert torch.equal(a, b)  # two rebuilds agree exactly (a study's resumed suggestions)
    for a, b in zip(again.model.shared_posterior(U), population.model.shared_posterior(U)):
        torch.testing.assert_close(a, b, atol=1e-9, rtol=0)  # the fitted one's Newton solve was warm-started
    assert record["participants"][0]["source"] == "x.roial"
    tampered = json.loads(json.dumps(record))
    tampered["participants"][1]["trials"][0]["label"] = (tampered["participants"][1]["trials"][0]["label"] + 1) % 5
    with pytest.raises(ValueError, match="do not match their digest"):
        Population.from_record(tampered)
    with pytest.raises(ValueError, match="not a population record"):
        Population.from_record({**record, "version": 99})
    with pytest.raises(ValueError, match="another model"):
        Population.from_record({**record, "values": {"raw_utility_noise": [0.0]}})


def test_the_population_part_of_a_prediction(population):
    from roial_torch.population import population_part

    assert population_part(ROIAL(SPACE)) is None
    loop = ROIAL(SPACE, seed=4, population=population, hyperparameters="fixed")
    before = population_part(loop)
    assert before["prediction"] == pytest.approx(1.0) and before["num_actions"] == 64
    for _ in run_trials(loop, _user(6), 4):
        pass
    part = population_part(loop)
    U = SPACE.normalize(SPACE.candidates()).double()
    with torch.no_grad():  # Cov(mu, m) / Var(mu) over the actions, written out with numpy
        mu = loop.model.predict(U)[0].numpy()
        m = loop.model.prior_mean(U).numpy()
    import numpy as np

    want = np.cov(mu, m, bias=True)[0, 1] / mu.var()
    assert part["prediction"] == pytest.approx(want, rel=1e-10)
    assert part["share"] == pytest.approx(loop.population_prior.share) and part["num_participants"] == 3
    assert part["first_trial"] == loop.population_prior.first_trial


def test_posterior_samples_of_an_informed_participant_carry_the_prior_mean(population):
    """Matheron's rule draws the prior with its mean (a population's informed prior): the samples'
    mean is the posterior mean (it was missing m(X) - k K^-1 m(X_n) before)."""
    from roial_torch.analysis import posterior_samples

    loop = ROIAL(SPACE, seed=2, population=population, hyperparameters="fixed")
    for _ in run_trials(loop, _user(9), 4):
        pass
    X = SPACE.candidates().double()
    S = posterior_samples(loop.model, X, 4000, generator=torch.Generator().manual_seed(0))
    mean, var = loop.model.predict(X)
    assert loop.model.prior_mean(loop.model.transform_inputs(X)).abs().max() > 0.3  # a mean that matters
    assert ((S.mean(0) - mean).abs() <= 5 * var.sqrt() / 4000**0.5 + 1e-6).all()
