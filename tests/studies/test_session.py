import pytest
import torch

from roial_torch.studies.session import StudySession, loop_from_store, same_action
from roial_torch.studies import StudyStore, parse_study_toml

STUDY = """
[study]
name = "session test"
seed = 3
training_trials = 4
validation_trials = 2

[space]
type = "grid"

[[space.parameters]]
name = "speed"
lower = 0.5
upper = 1.5
num_values = 11
units = "m/s"

[[categories]]
name = "bad"

[[categories]]
name = "ok"

[[categories]]
name = "good"

[model]
lengthscales = [0.3]
thresholds = [-0.5, 0.5]

[acquisition]
roi_lambda = -0.45
subset_size = "all"
"""


@pytest.fixture
def db(tmp_path):
    path = tmp_path / "s.db"
    StudyStore.create(path, parse_study_toml(STUDY)).close()
    return path


def test_suggestion_is_recorded_before_it_is_returned_and_answers_before_the_model(db, monkeypatch):
    with StudyStore.open(db) as store:
        session = StudySession(store)
        action = session.next_action()
        assert same_action(store.pending_suggestion().action, action.tolist())
        assert session.next_action().tolist() == action.tolist()  # asking again: same trial
        with pytest.raises(ValueError, match="no preference"):
            session.answer(1, "better")  # the first trial has no previous action
        assert store.num_trials == 0
        # the answer is durable even if the model update then fails
        monkeypatch.setattr(session.loop, "observe", lambda *a, **k: (_ for _ in ()).throw(RuntimeError("boom")))
        with pytest.raises(RuntimeError, match="boom"):
            session.answer("ok")
        assert store.num_trials == 1 and store.trial(0).label == 1
    with StudyStore.open(db, writable=False) as reader:
        assert reader.trial(0).action == tuple(action.tolist())


def test_resumed_session_shows_the_same_pending_action_and_reproduces_the_model(db):
    with StudyStore.open(db) as store:
        session = StudySession(store)
        session.next_trial()
        session.answer(2)
        trial = session.next_trial()
        assert trial.ask_preference == (not same_action(trial.action, session.previous_action))
        session.answer(1, "worse" if trial.ask_preference else None)
        pending = session.next_trial()  # shown, then the process "dies"
        utility = session.loop.model.utility.clone()
    with StudyStore.open(db) as store:
        resumed = StudySession(store)
        again = resumed.next_trial()
        assert again.resumed and again.action == pending.action and again.trial_index == 2
        assert torch.equal(resumed.loop.model.utility, utility)
        assert not store.events("suggestion_mismatch")
        torch.testing.assert_close(loop_from_store(store).model.utility, utility)


def test_a_whole_study_runs_to_the_end_through_validation(db):
    with StudyStore.open(db) as store:
        session = StudySession(store)
        phases = []
        while not session.finished:
            trial = session.next_trial()
            phases.append(trial.phase)
            session.answer(trial.trial_index % 3, None)
        assert phases == ["training"] * 4 + ["validation"] * 2
        assert store.num_trials == 6
        with pytest.raises(RuntimeError, match="all 6 trials"):
            session.next_trial()
        report = session.loop.validation_report()
        assert report.confusion.sum() == 2 == report.roi_confusion.sum()
        c = report.confusion
        assert report.roi_confusion[1, 1] == c[1:, 1:].sum() and report.roi_confusion[0, 0] == c[0, 0]
