"""``roial serve`` runs a study informed by a population unchanged: the same API, the suggestions
of the loop rebuilt from the study (its stored population), the same pending suggestion after a
restart, and ``/api/status`` says how much of the prediction comes from the population."""

from __future__ import annotations


from roial_torch.population.studies import prepare_study_config
from roial_torch.studies import StudyStore, load_study_file
from roial_torch.studies.client import StudyClient
from roial_torch.studies.session import loop_from_store

from served import bench, status_after


def test_a_population_study_is_served_unchanged_and_resumes_after_a_restart(workdir, earlier_studies):
    toml = earlier_studies / "new.toml"
    db = workdir / "population.roial"
    StudyStore.create(db, prepare_study_config(load_study_file(toml), path=toml, progress=False)).close()
    with bench.ServedStudy(db) as server:
        client = StudyClient(server.url)
        for i in range(2):
            trial = client.suggestion()
            client.answer(trial["trial_index"], bench.label_of(i, 3), bench.preference_of(i, trial["ask_preference"]))
        part = status_after(client, 2)["model"]["population"]
        pending = client.suggestion()
    assert part["num_participants"] == 3 and 0.0 < part["share"] < 1.0
    with StudyStore.open(db, writable=False) as store:  # what the served loop chose is the library's loop's
        loop = loop_from_store(store)
        assert tuple(loop.suggest().action) == tuple(pending["action"].values())
    with bench.ServedStudy(db) as server:  # a restart: the same pending suggestion
        again = StudyClient(server.url).suggestion()
    assert again["trial_index"] == pending["trial_index"] == 2 and again["action"] == pending["action"]
