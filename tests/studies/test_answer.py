"""One answer is parsed and checked once, whichever layers it passes through."""

import sys
from collections import Counter

import pytest

import roial_torch.vocabulary as vocabulary
from roial_torch.loop import ROIAL
from roial_torch.spaces import unit_grid
from roial_torch.studies import StudyStore, parse_study_toml
from roial_torch.studies.session import StudySession

SPIED = ("parse_label", "parse_preference", "check_trial_preference")


@pytest.fixture
def calls(monkeypatch):
    """Counts the calls of the label and preference parsers and of the preference rule, made
    through any module of the package that holds them."""
    counter: Counter = Counter()
    for name in SPIED:
        original = getattr(vocabulary, name)

        def spy(*args, _original=original, _name=name, **kwargs):
            counter[_name] += 1
            return _original(*args, **kwargs)

        for module_name, module in list(sys.modules.items()):
            if module_name.startswith("roial_torch") and getattr(module, name, None) is original:
                monkeypatch.setattr(module, name, spy)
    return counter


@pytest.fixture
def db(tmp_path, population_study_text):
    """conftest's small study (one parameter, 11 actions, 3 categories): 4 training, 2 validation trials."""
    path = tmp_path / "s.db"
    text = population_study_text(name="answers", training=4, validation=2)
    StudyStore.create(path, parse_study_toml(text)).close()
    return path


def test_a_session_answer_is_parsed_and_checked_once(db, calls):
    with StudyStore.open(db) as store:
        session = StudySession(store)
        for label in ("ok", "good", " Bad "):
            trial = session.next_trial()
            calls.clear()
            session.answer(label, "better" if trial.ask_preference else None, trial_index=trial.trial_index)
            assert dict(calls) == {name: 1 for name in SPIED}, trial.trial_index
        calls.clear()
        session.answer(label, "better" if trial.ask_preference else None, trial_index=trial.trial_index)  # a retry
        assert dict(calls) == {"parse_label": 1, "parse_preference": 1}


def test_the_store_and_the_loop_parse_a_raw_answer_once_and_take_a_parsed_one_as_it_is(db, calls):
    with StudyStore.open(db) as store:
        names = store.outline.category_names
        calls.clear()
        store.append_trial((0.5,), label="ok")
        assert dict(calls) == {name: 1 for name in SPIED}
        answer = vocabulary.parse_answer("good", "worse", num_categories=3, category_names=names)
        calls.clear()
        trial = store.append_trial((0.6,), label=answer)
        assert (trial.label, trial.preference) == (2, "worse")
        assert dict(calls) == {"check_trial_preference": 1}
    loop = ROIAL(unit_grid(1, 5), thresholds=(-0.5, 0.5), seed=0)
    calls.clear()
    loop.observe((0.0,), ordinal=1)
    assert dict(calls) == {name: 1 for name in SPIED}
    calls.clear()
    checked = vocabulary.check_trial_answer(vocabulary.parse_answer(2, "better", num_categories=3), 1, (0.25,), (0.0,))
    calls.clear()
    t = loop.observe((0.25,), ordinal=checked)
    assert (t.label, t.preference) == (2, "better") and not calls  # checked for this very trial already


def test_a_server_answer_is_parsed_and_checked_once(db, calls):
    record_answer = pytest.importorskip("roial_torch.server.study").record_answer
    with StudyStore.open(db) as store:
        session = StudySession(store)
        session.next_trial()
        calls.clear()
        record_answer(session, 0, "ok", None)
        assert dict(calls) == {name: 1 for name in SPIED}


def test_the_messages_for_a_bad_answer_are_those_of_the_parsers(db):
    with StudyStore.open(db) as store:
        session = StudySession(store)
        session.next_trial()
        with pytest.raises(ValueError) as err:
            session.answer("great")
        assert str(err.value) == (
            "label 'great' is not a category; categories: ['bad', 'ok', 'good']: answer an integer 0..2 or a "
            "category name."
        )
        with pytest.raises(ValueError) as err:
            session.answer(7)
        assert str(err.value) == "label 7 is out of range: there are 3 categories, labels 0..2 (0 = bad, 1 = ok, 2 = good)."
        with pytest.raises(ValueError) as err:
            session.answer(1, "maybe")
        assert str(err.value) == "preference must be 'better', 'worse' (or 'b', 'w') or None (declined), got 'maybe'."
        with pytest.raises(ValueError) as err:
            session.answer(1, "better")
        assert str(err.value) == (
            "the first trial has no previous action: no preference can be given (it must be None)."
        )
        assert store.num_trials == 0
