from dataclasses import replace

import pytest
import torch

from roial_torch.studies.session import StudySession, loop_from_store, same_action
from roial_torch.studies import StudyCompleteError, StudyStore, TrialConflictError, parse_study_toml


@pytest.fixture
def db(tmp_path, population_study_text):
    # conftest's small study: one parameter (speed, 11 values), 3 categories, 4 training and 2 validation trials
    path = tmp_path / "s.db"
    text = population_study_text(name="session test", seed=3, training=4, validation=2)
    StudyStore.create(path, parse_study_toml(text)).close()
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
        # the one decision that the study is complete: the same error for a suggestion and an answer
        with pytest.raises(StudyCompleteError, match=r"^the study is complete: all 6 trials are recorded \(trial_index 0..5, trials 1..6\)$"):
            session.next_trial()
        for index in (6, 7, 10**9, None):
            with pytest.raises(StudyCompleteError, match=r"^the study is complete: all 6 trials are recorded"):
                session.answer(1, None, trial_index=index)
        assert store.num_trials == 6
        report = session.loop.validation_report()
        assert report.confusion.sum() == 2 == report.roi_confusion.sum()
        c = report.confusion
        assert report.roi_confusion[1, 1] == c[1:, 1:].sum() and report.roi_confusion[0, 0] == c[0, 0]


def test_answer_by_trial_index_is_idempotent_and_refuses_a_conflicting_answer(db):
    with StudyStore.open(db) as store:
        session = StudySession(store)
        first = session.next_trial()
        with pytest.raises(TrialConflictError, match=r"the answer is for trial_index 1 \(trial 2\), which has not been suggested yet; the pending trial is trial_index 0"):
            session.answer("ok", trial_index=1)
        t0 = session.answer("ok", trial_index=first.trial_index)
        assert (t0.index, t0.label) == (0, 1) and store.num_trials == 1
        events = len(store.events())
        again = session.answer(" OK ", trial_index=0)  # a retried request: the recorded trial, no write
        assert again == t0 and store.num_trials == 1 and len(store.events()) == events
        assert session.loop.num_trials == 1
        with pytest.raises(TrialConflictError, match=r"trial_index 0 \(trial 1\) is already recorded with label 1"):
            session.answer("good", trial_index=0)
        with pytest.raises(TypeError, match="trial_index must be an integer"):
            session.answer("good", trial_index="0")
        second = session.next_trial()
        pref = "better" if second.ask_preference else None
        t1 = session.answer("good", pref, trial_index=1)
        assert (t1.index, t1.label, t1.preference) == (1, 2, pref)
        assert session.answer(2, pref, trial_index=1) == t1
        if pref is not None:
            with pytest.raises(TrialConflictError, match="preference better; this answer"):
                session.answer(2, None, trial_index=1)
        while not session.finished:
            session.answer(0, trial_index=session.next_trial().trial_index)
        with pytest.raises(TrialConflictError, match="all 6 trials are recorded"):
            session.answer(0, trial_index=6)
        assert session.answer(0, trial_index=5).index == 5


def test_a_preference_for_a_repeated_action_is_refused_by_the_session(db):
    with StudyStore.open(db) as store:
        session = StudySession(store)
        first = session.next_trial()
        session.answer(1)
        # a pending suggestion that repeats the previous action (as an acquisition may propose)
        store.record_suggestion(replace(first, trial_index=1))
        trial = session.next_trial()
        assert trial.action == first.action and not trial.ask_preference
        with pytest.raises(ValueError, match=r"trial_index 1 \(trial 2\) repeats the action of the previous trial"):
            session.answer(1, "better", trial_index=1)
        assert store.num_trials == 1
        assert session.answer(1, trial_index=1).preference is None
