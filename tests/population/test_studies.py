"""A study informed by the population of earlier studies: fitted once at creation, stored,
rebuilt on every opening (the contracts of ``tests/studies/``: resumed suggestions, durability)."""

import shutil

import pytest
import torch

from roial_torch.loop import ROIAL
from roial_torch.population import Population
from roial_torch.population.studies import prepare_study_config, study_population
from roial_torch.studies import StudyConfigError, StudyStore, load_study_file, parse_study_toml
from roial_torch.studies.session import StudySession, loop_from_store


@pytest.fixture(scope="module")
def prepared(earlier_studies):
    """``new.toml``'s configuration with its population fitted."""
    toml = earlier_studies / "new.toml"
    return prepare_study_config(load_study_file(toml), path=toml, progress=False)


def _create(folder, config, name="new.roial"):
    path = folder / name
    StudyStore.create(path, config).close()
    return path


def test_the_study_file_names_the_earlier_studies_relative_to_itself(earlier_studies):
    config = load_study_file(earlier_studies / "new.toml")
    assert config.population.studies == ("p0.roial", "p1.roial", "p2.roial")
    assert config.population.paths[0] == str(earlier_studies / "p0.roial")
    assert config.population.fitted is None
    with pytest.raises(StudyConfigError, match="not fitted yet"):
        StudyStore.create(earlier_studies / "unfitted.roial", config)  # never an uninformed study by mistake
    assert not (earlier_studies / "unfitted.roial").exists()


def test_the_fitted_population_is_stored_and_rebuilt_without_the_earlier_files(tmp_path, earlier_studies, prepared, answer_population_session):
    folder = tmp_path / "copy"
    shutil.copytree(earlier_studies, folder)
    db = _create(folder, prepared)
    record = prepared.population.fitted
    assert [p["name"] for p in record["participants"]] == ["p0.roial", "p1.roial", "p2.roial"]
    assert record["participants"][1]["source"] == str(earlier_studies / "p1.roial")
    assert all(len(p["trials"]) == 6 for p in record["participants"])
    for k in range(3):  # the earlier studies may go: the study holds what it needs
        (folder / f"p{k}.roial").unlink()
    with StudyStore.open(db) as store:
        assert store.config.population.fitted == record
        session = StudySession(store)
        assert session.loop.population is not None and session.loop.population.names == ["p0.roial", "p1.roial",
                                                                                          "p2.roial"]
        answer_population_session(session, 2)
        assert store.num_trials == 2


def test_a_resumed_study_gives_the_same_next_suggestion_and_model(tmp_path, prepared, answer_population_session):
    db = _create(tmp_path, prepared)
    with StudyStore.open(db) as store:
        session = StudySession(store)
        answer_population_session(session, 3)
        pending = session.next_trial()  # recorded, then the process "dies"
        utility = session.loop.model.utility.clone()
    with StudyStore.open(db) as store:
        session = StudySession(store)
        again = session.next_trial()
        assert again.resumed and again.action == pending.action
        assert not store.events("suggestion_mismatch")  # recomputed on resume: the same action
        torch.testing.assert_close(session.loop.model.utility, utility, atol=0, rtol=0)
        # and the same as a loop that never stopped, from the stored population
        population = Population.from_record(prepared.population.fitted)
        loop = ROIAL.from_config(store.config, population=population).replay(store.trials())
        assert loop.suggest().action == pending.action
        answer_population_session(session, 3)  # the remaining training trial and both validation trials
        assert session.finished and store.trials()[-1].phase == "validation"
    with StudyStore.open(db, writable=False) as reader:  # every answer durable
        assert reader.num_trials == 6 and all(t.label is not None for t in reader.trials())


def test_a_stored_population_study_rebuilds_the_population_exactly(prepared, population_study_text):
    text = population_study_text
    again = study_population(prepared)
    other = study_population(prepared)
    U = torch.linspace(0, 1, 11, dtype=torch.float64).unsqueeze(-1)
    for a, b in zip(again.model.shared_posterior(U), other.model.shared_posterior(U)):
        assert torch.equal(a, b)
    assert again.summary() == other.summary()
    assert study_population(parse_study_toml(text(name="alone"))) is None


def _study(folder, text, population='["p0.roial"]', extra=""):
    path = folder / "other.toml"
    path.write_text(text + extra + f"\n[population]\nstudies = {population}\n", encoding="utf-8")
    return path


@pytest.mark.parametrize("case, match, key", [
    ("missing", r"'p9.roial' \(.*p9.roial\): no study file there", "population.studies[1]"),
    ("space", "another action space", "population.studies[0]"),
    ("scale", "labels on another scale", "population.studies[0]"),
    ("not a study", "is not a roial_torch study file", "population.studies[0]"),
])
def test_errors_name_the_earlier_study_at_fault(tmp_path, earlier_studies, population_study_text, case, match, key):
    folder = tmp_path / "copy"
    shutil.copytree(earlier_studies, folder)
    base = population_study_text()
    if case == "missing":
        path = _study(folder, base, '["p0.roial", "p9.roial"]')
    elif case == "space":
        path = _study(folder, base.replace("num_values = 11", "num_values = 6"))
    elif case == "scale":
        path = _study(folder, base.replace('[[categories]]\nname = "good"', '[[categories]]\nname = "great"'))
    else:
        (folder / "notes.txt").write_text("not a study")
        path = _study(folder, base, '["notes.txt"]')
    with pytest.raises(StudyConfigError, match=match) as err:
        prepare_study_config(load_study_file(path), path=path, progress=False)
    assert err.value.key == key and err.value.path == str(path)


def test_a_study_file_with_a_population_refuses_its_own_policy_and_unknown_keys(population_study_text):
    base = population_study_text()
    for extra, key in (("refit_every = 5\n", "model.refit_every"), ('hyperparameters = "map"\n',
                                                                    "model.hyperparameters")):
        text = base.replace("thresholds = [-0.5, 0.5]\n", "thresholds = [-0.5, 0.5]\n" + extra)
        with pytest.raises(StudyConfigError, match="population's hyperparameter policy") as err:
            parse_study_toml(text + '\n[population]\nstudies = ["p0.roial"]\n')
        assert err.value.key == key
    with pytest.raises(StudyConfigError, match="unknown key"):
        parse_study_toml(base + '\n[population]\nstudies = ["p0.roial"]\nshare = 0.5\n')
    with pytest.raises(StudyConfigError, match="non-empty list"):
        parse_study_toml(base + "\n[population]\nstudies = []\n")
    with pytest.raises(StudyConfigError, match="more than once"):
        parse_study_toml(base + '\n[population]\nstudies = ["p0.roial", "p0.roial"]\n')


def test_a_study_without_a_population_keeps_its_stored_layout(population_study_text):
    config = parse_study_toml(population_study_text(name="alone"))
    assert config.population is None and "population" not in config.to_dict()


def test_the_summary_says_how_much_of_the_prediction_comes_from_the_population(tmp_path, prepared, answer_population_session):
    db = _create(tmp_path, prepared)
    with StudyStore.open(db) as store:
        session = StudySession(store)
        answer_population_session(session, 2)
        part = store.events("model")[-1]["data"]["population"]
    assert part["num_participants"] == 3 and part["num_actions"] == 11
    assert part["share_after_trial"] is None  # the first refresh of the share is after 5 trials
    with StudyStore.open(db, writable=False) as store:
        loop = loop_from_store(store)
    assert part["share"] == pytest.approx(loop.query_model.covar_module.share.item())
    assert 0.0 < part["prediction"] < 2.0
