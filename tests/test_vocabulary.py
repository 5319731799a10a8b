"""One parser and one set of allowed values, used by the loop, the store and the command line."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from roial_torch.vocabulary import (
    DECLINE_WORDS,
    QUIT_WORDS,
    Suggestion,
    Trial,
    check_category_names,
    check_feedback,
    parse_label,
    parse_preference,
)

NAMES = ("very bad", "bad", "neutral", "good")


@pytest.mark.parametrize(
    "value, expected",
    [
        (0, 0), (3, 3), (np.int64(2), 2), (torch.tensor(1), 1), ("2", 2), (" good ", 3), ("Very  Bad", 0),
        ("NEUTRAL", 2), (None, None), (2.0, 2), (np.float64(1.0), 1), (torch.tensor(3.0), 3), (np.float32(0.0), 0),
    ],
)
def test_labels_one_rule(value, expected):
    assert parse_label(value, num_categories=4, category_names=NAMES) == expected


@pytest.mark.parametrize(
    "value, message",
    [
        (4, "out of range.*0 = very bad"), (-1, "out of range"), ("4", "out of range"), (2.5, "2.5: not a whole number"),
        (np.float64(1.5), "not a whole number"), (torch.tensor(0.5), "not a whole number"), (4.0, "label 4 is out of range"),
        (float("nan"), "nan: not a whole number"), (float("inf"), "not a whole number"), (True, "bool"),
        ("²", "not a category"),
        ("terrible", "not a category.*categories: \\['very bad'"), ([1], "an integer"),
    ],
)
def test_bad_labels_are_refused_by_name(value, message):
    with pytest.raises(ValueError, match=message):
        parse_label(value, num_categories=4, category_names=NAMES)


def test_labels_without_names_and_preferences():
    assert parse_label("3", num_categories=5) == 3
    with pytest.raises(ValueError, match="not a category: answer an integer 0..4."):
        parse_label("good", num_categories=5)
    for text, pref in (("better", "better"), (" B ", "better"), ("Worse", "worse"), ("w", "worse"), (None, None)):
        assert parse_preference(text) == pref
    for bad in ("same", "", 1, True):
        with pytest.raises(ValueError, match="preference must be"):
            parse_preference(bad)


def test_category_names_must_be_tellable_apart_from_each_other_and_the_prompt():
    assert check_category_names(NAMES) == NAMES
    for names, message in (
        (("very bad", "Very Bad"), "differ in more than case"),
        (("bad", "2", "good"), "is a number"),
        (("bad", "skip"), "word of the interactive session"),
        (("q", "good"), "word of the interactive session"),
        (("bad", ""), "non-empty"),
        ("ab", "list of strings"),
    ):
        with pytest.raises(ValueError, match=message):
            check_category_names(names)
    assert "skip" in DECLINE_WORDS and "q" in QUIT_WORDS
    with pytest.raises(ValueError, match="3 categories need 3 names"):
        check_category_names(("a", "b"), num_categories=3)


def test_feedback_kinds():
    assert check_feedback("ordinal") == ("ordinal",)
    assert check_feedback(["preference", "ordinal"]) == ("ordinal", "preference")
    with pytest.raises(ValueError, match="may contain only"):
        check_feedback(("ordinal", "likert"))
    with pytest.raises(ValueError, match="at least one"):
        check_feedback(())


def test_suggestion_metadata_round_trip_and_old_metadata():
    s = Suggestion(3, torch.tensor([0.5, 1.25]), kind="acquisition", acquisition="roial", acquisition_value=0.7,
                   num_candidates=10, num_in_roi=4, index=7, ask_preference=True, notes={"x": 1})
    assert s.action == (0.5, 1.25) and s.as_tensor().dtype == torch.float64
    back = Suggestion.from_metadata(3, s.action, s.to_metadata(), timestamp="t")
    assert back == Suggestion(**{**s.__dict__, "timestamp": "t"})
    # metadata written by the previous version: fewer keys, an unknown one kept in notes
    old = {"trial_index": 2, "kind": "random", "acquisition_value": None, "roi_fallback": False,
           "num_candidates": 0, "num_in_roi": None, "index": 5, "predicted_label": None, "info_gain": 1.5}
    o = Suggestion.from_metadata(2, [0.1, 0.2], old, phase="training")
    assert o.kind == "random" and o.index == 5 and o.notes == {"info_gain": 1.5} and o.acquisition is None
    assert Suggestion(0, [1.0], acquisition_value=float("inf")).to_metadata()["acquisition_value"] is None
    with pytest.raises(ValueError, match="phase"):
        Suggestion(0, [1.0], phase="test")
    t = Trial(0, "training", np.array([1.0, 2.0]), 2, None)
    assert t.action == (1.0, 2.0) and t.to_dict()["action"] == [1.0, 2.0]


# ---------------------------------------------------------------------- trial rules
def test_same_action_is_exact_equality():
    from roial_torch.vocabulary import same_action

    assert same_action((0.1, 2), [0.1, 2.0])
    assert not same_action((0.1, 2.0), (0.1, 2.0 + 1e-15))  # different datapoints of the model
    assert not same_action((0.1,), (0.1, 0.0))


def test_trial_rules_name_what_is_refused():
    from roial_torch.vocabulary import (
        TrialConflictError,
        check_trial_index,
        check_trial_phase,
        check_trial_preference,
    )

    assert check_trial_preference(None, 0, (1.0,), None) is None
    with pytest.raises(ValueError, match="first trial has no previous action"):
        check_trial_preference("better", 0, (1.0,), None)
    with pytest.raises(ValueError, match=r"trial_index 3 \(trial 4\) repeats the action of the previous trial"):
        check_trial_preference("worse", 3, (1.0,), (1.0,))
    assert check_trial_preference("worse", 3, (1.0,), (2.0,)) == "worse"
    assert check_trial_phase("validation", 4, "training") == "validation"
    with pytest.raises(ValueError, match="trial 5: a training trial cannot follow a validation trial"):
        check_trial_phase("training", 5, "validation")
    with pytest.raises(ValueError, match="phase must be one of"):
        check_trial_phase("test", 0, None)
    assert check_trial_index(2, 2) == 2
    with pytest.raises(TrialConflictError, match=r"^the answer is for trial_index 1 \(trial 2\), which is already recorded; the pending trial is trial_index 2 \(trial 3\)\.$"):
        check_trial_index(1, 2)
    with pytest.raises(TrialConflictError, match=r"trial_index 7 \(trial 8\), which has not been suggested yet"):
        check_trial_index(7, 2)
    with pytest.raises(TrialConflictError, match="numbered from 0"):
        check_trial_index(-1, 2)
    assert issubclass(TrialConflictError, ValueError)


def test_parse_answer_is_the_one_parser_and_names_the_field_at_fault():
    from roial_torch.vocabulary import Answer, AnswerError, check_trial_answer, parse_answer

    names = ("bad", "ok", "good")
    a = parse_answer(" OK ", "B", num_categories=3, category_names=names)
    assert a == Answer(1, "better", 3) and parse_answer(a, num_categories=3) is a
    for label, preference, field in (("great", None, "label"), (3, None, "label"), (1, "maybe", "preference")):
        with pytest.raises(AnswerError) as err:
            parse_answer(label, preference, num_categories=3, category_names=names)
        assert err.value.field == field
    with pytest.raises(ValueError, match="parsed for 3 categories, but there are 4"):
        parse_answer(a, num_categories=4)
    with pytest.raises(ValueError, match="already holds its preference"):
        parse_answer(a, "worse", num_categories=3)
    for bad in (dict(label=3), dict(label=True), dict(label="ok"), dict(preference="b")):
        with pytest.raises(ValueError, match="parse_answer"):
            Answer(**{"label": None, "preference": None, "num_categories": 3, **bad})
    checked = check_trial_answer(a, 1, (0.5,), (0.0,))
    assert checked == a and checked.checked_for == (1, (0.5,), (0.0,))
    assert check_trial_answer(checked, 1, (0.5,), (0.0,)) is checked
    with pytest.raises(ValueError, match="repeats the action"):
        check_trial_answer(checked, 1, (0.0,), (0.0,))  # another trial's context: checked again


def test_a_bool_is_no_label_whichever_library_made_it():
    for value in (True, np.bool_(True), torch.tensor(True), torch.tensor([True])):
        with pytest.raises(ValueError, match="label must be an integer 0..2"):
            parse_label(value, num_categories=3)
    assert parse_label(torch.tensor([2]), num_categories=3) == 2 and parse_label(np.int64(1), num_categories=3) == 1
