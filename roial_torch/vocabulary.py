r"""The words every part of roial_torch shares: allowed values, one parser, one suggestion, one trial.

Each allowed-value set is declared here once (as a ``Literal`` type and a tuple) and imported
everywhere else; an answer is parsed once, by :func:`parse_answer`, into an :class:`Answer`
that the session, the study store and the loop take as it is (each parses raw input with
:func:`parse_answer` itself); and a proposed action is a :class:`Suggestion`, a tried one a
:class:`Trial`, in every layer.

This module imports neither torch nor anything else heavy, so that the command line can read a
study without loading the numerical stack.

**Labels.** A label is the index ``0..r-1`` of an ordinal category (label 0 is the worst, the
region of avoidance) or the category's name. One rule everywhere:

- integers: a Python ``int``, a NumPy integer or a one-element integer tensor (anything with
  ``__index__``, read by :func:`~roial_torch.checks.as_integer`), or a floating-point number
  that is a whole number (``2.0``, ``np.float64(2.0)``, ``torch.tensor(2.0)``: what MATLAB, a
  NumPy array of labels or the model's own ``ordinal_labels=[2.0]`` hand over); a ``bool`` (a
  NumPy or torch one too) is refused, and so is any other number (``2.5``, ``nan``), so that a
  mistyped ``2.5`` never becomes a label;
- strings: a category name, matched after stripping surrounding white space and ignoring case
  (so the names of one study must differ in more than case, which
  :func:`check_category_names` enforces), or the decimal digits of a label (``"2"``);
- ``None``: the participant declined to answer.

**Preferences.** ``"better"`` or ``"worse"`` (the tried action compared with the previous
one), or their first letters ``"b"`` / ``"w"``, stripped and case-insensitive; ``None`` when
declined.

**Trials** are numbered two ways, each named where it is shown: ``trial_index`` from 0 (the
API, the study file, :class:`Suggestion` and :class:`Trial`) and the trial number from 1 (what
people read: ``roial run``, the live page). A message names a trial by both,
:func:`trial_name`: ``trial_index 1 (trial 2)``.

**Actions** are tuples of floats in the space's user units (JSON's lists, without torch);
:meth:`Suggestion.as_tensor` and :meth:`Trial.as_tensor` give the ``d`` float64 tensor.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields
from typing import Any, Literal

from roial_torch.checks import SettingError, as_integer, as_number, is_integer
# the hyperparameters' names and their check live with the rest of what is known of them
from roial_torch.hyperparameters import HYPERPARAMETERS, check_hyperparameters

__all__ = [
    "ACQUISITION_NAMES",
    "DECLINE_WORDS",
    "FEEDBACK_KINDS",
    "HYPERPARAMETERS",
    "LINKS",
    "PHASES",
    "PREFERENCES",
    "PREFERENCE_WORDS",
    "QUIT_WORDS",
    "QUOTED_DIGITS",
    "SUGGESTION_KINDS",
    "Answer",
    "AnswerError",
    "FeedbackKind",
    "LinkName",
    "Phase",
    "Preference",
    "Suggestion",
    "SuggestionKind",
    "Trial",
    "TrialConflictError",
    "check_category_names",
    "check_feedback",
    "check_hyperparameters",
    "check_link",
    "check_trial_answer",
    "check_trial_index",
    "check_trial_phase",
    "check_trial_preference",
    "parse_answer",
    "parse_label",
    "parse_preference",
    "same_action",
    "trial_name",
]

FeedbackKind = Literal["ordinal", "preference"]
#: The feedback a trial can ask for, in canonical order.
FEEDBACK_KINDS: tuple[FeedbackKind, ...] = ("ordinal", "preference")

Preference = Literal["better", "worse"]
#: A preference: the tried action compared with the previous trial's action.
PREFERENCES: tuple[Preference, ...] = ("better", "worse")
#: Words accepted for each preference (case-insensitive).
PREFERENCE_WORDS: Mapping[Preference, tuple[str, ...]] = {"better": ("better", "b"), "worse": ("worse", "w")}

Phase = Literal["training", "validation"]
#: Study phases: training trials update the model, validation trials are scored against it.
PHASES: tuple[Phase, ...] = ("training", "validation")

LinkName = Literal["logit", "probit"]
#: Built-in link functions ``g`` of the likelihoods.
LINKS: tuple[LinkName, ...] = ("logit", "probit")

SuggestionKind = Literal["random", "acquisition", "validation"]
#: How a suggestion was made.
SUGGESTION_KINDS: tuple[SuggestionKind, ...] = ("random", "acquisition", "validation")

#: Acquisitions known by name, declared here once: :data:`roial_torch.acquisition.factory.BUILTIN`
#: builds exactly these (its import fails otherwise), presets and study files check names
#: against them without importing torch.
ACQUISITION_NAMES: tuple[str, ...] = (
    "roial", "information-gain", "roi-uncertainty", "random", "roi-variance", "roi-label-error",
)

#: Prompt words of the interactive session that decline an answer.
DECLINE_WORDS: tuple[str, ...] = ("skip", "none", "n", "s", "-")
#: Prompt words of the interactive session that stop it.
QUIT_WORDS: tuple[str, ...] = ("q", "quit", "exit")


def _normal(text: str) -> str:
    return " ".join(text.split()).casefold()


def check_link(link: Any) -> LinkName:
    """``link`` if it names a built-in link, else a :class:`~roial_torch.checks.SettingError`
    (a ``ValueError``) listing them."""
    if link not in LINKS:
        raise SettingError("link", f"must be one of {LINKS}, got {link!r}")
    return link


def check_feedback(feedback: str | Sequence[str]) -> tuple[FeedbackKind, ...]:
    """Feedback kinds as a non-empty tuple in the canonical order ``("ordinal", "preference")``.

    A single string names one kind (``"ordinal"``), any other sequence several.

    Raises:
        TypeError: if ``feedback`` is not a string or a sequence of strings.
        ValueError: naming an unknown kind, or if none is given.
    """
    if isinstance(feedback, str):
        feedback = (feedback,)
    try:
        kinds = tuple(feedback)
    except TypeError:
        raise TypeError(f"feedback must be a string or a sequence of strings, got {type(feedback).__name__}.") from None
    unknown = [k for k in kinds if k not in FEEDBACK_KINDS]
    if unknown:
        raise ValueError(f"feedback may contain only {FEEDBACK_KINDS}, got {unknown}.")
    if not kinds:
        raise ValueError(f"feedback must name at least one of {FEEDBACK_KINDS}.")
    return tuple(k for k in FEEDBACK_KINDS if k in kinds)


def check_category_names(names: Sequence[str], *, num_categories: int | None = None) -> tuple[str, ...]:
    """Category names that :func:`parse_label` can tell apart, and that no prompt word shadows.

    Names must be non-empty strings, distinct after stripping white space and ignoring case,
    must not be a label number (``"2"`` would be read as label 2), and must not be one of the
    interactive session's words (:data:`DECLINE_WORDS`, :data:`QUIT_WORDS`).

    Raises:
        ValueError: naming the offending names.
    """
    if isinstance(names, (str, bytes)) or not isinstance(names, Sequence):
        raise ValueError(f"category names must be a list of strings, got {names!r}.")
    out = tuple(names)
    if num_categories is not None and len(out) != num_categories:
        raise ValueError(f"{num_categories} categories need {num_categories} names, got {len(out)}.")
    for n in out:
        if not isinstance(n, str) or not n.strip():
            raise ValueError(f"category names must be non-empty strings, got {n!r}.")
    seen: dict[str, str] = {}
    for n in out:
        key = _normal(n)
        if key in seen:
            raise ValueError(
                f"category names must differ in more than case and spacing: {seen[key]!r} and {n!r} "
                "would be read as the same answer."
            )
        seen[key] = n
        if key.isascii() and key.isdigit():
            raise ValueError(f"category name {n!r} is a number: it would be read as label {int(key)}.")
        if key in DECLINE_WORDS or key in QUIT_WORDS:
            raise ValueError(
                f"category name {n!r} is a word of the interactive session "
                f"(declining: {list(DECLINE_WORDS)}; stopping: {list(QUIT_WORDS)})."
            )
    return out


def parse_label(
    value: Any, *, num_categories: int, category_names: Sequence[str] | None = None, name: str = "label"
) -> int | None:
    """The label ``0..r-1`` that ``value`` denotes (see the module docstring), or ``None``.

    Args:
        value: An integer (or a whole floating-point number), a category name or its number as
            a string, or ``None`` (declined).
        num_categories: ``r``.
        category_names: The ``r`` category names, if the study has them.
        name: What the messages call the value: the argument or field the caller took it as
            (``"label"``; :meth:`ROIAL.observe <roial_torch.loop.ROIAL.observe>` says ``"ordinal"``).

    Raises:
        ValueError: naming the value and what is accepted.
    """
    if value is None:
        return None
    r = int(num_categories)
    accepted = f"an integer 0..{r - 1}" + (" or a category name" if category_names else "")
    listing = f" ({', '.join(f'{i} = {n}' for i, n in enumerate(category_names))})" if category_names else ""
    out_of_range = f"is out of range: there are {r} categories, labels 0..{r - 1}{listing}"
    if isinstance(value, str):
        key = _normal(value)
        if category_names:
            for i, n in enumerate(category_names):
                if _normal(n) == key:
                    return i
        if key.isascii() and key.isdigit():
            y = int(key)
            if y < r:
                return y
            raise ValueError(f"{name} {value!r} {out_of_range}.")
        names = f"; categories: {list(category_names)}" if category_names else ""
        raise ValueError(f"{name} {value!r} is not a category{names}: answer {accepted}.")
    y = as_integer(value)
    if y is None:
        number = as_number(value)  # a float (NumPy's, torch's) that is a whole number is its label
        if number is None:
            raise ValueError(f"{name} must be {accepted}, got {value!r} (a {type(value).__name__}).")
        if not (math.isfinite(number) and number.is_integer()):
            raise ValueError(f"{name} must be {accepted}, got {value!r}: not a whole number.")
        y = int(number)
    if not 0 <= y < r:
        raise ValueError(f"{name} {y} {out_of_range}.")
    return y


def parse_preference(value: Any) -> Preference | None:
    """``"better"``, ``"worse"`` or ``None`` (declined) from ``value`` (see the module docstring).

    Raises:
        ValueError: naming the value and what is accepted.
    """
    if value is None:
        return None
    if isinstance(value, str):
        key = _normal(value)
        for pref, words in PREFERENCE_WORDS.items():
            if key in words:
                return pref
    raise ValueError(f"preference must be 'better', 'worse' (or 'b', 'w') or None (declined), got {value!r}.")


class AnswerError(ValueError):
    """An answer that cannot be parsed; the message is the parser's.

    Attributes:
        field: The part of the answer at fault, ``"label"`` or ``"preference"``.
    """

    def __init__(self, field: Literal["label", "preference"], message: str) -> None:
        self.field = field
        super().__init__(message)


@dataclass(frozen=True)
class Answer:
    """A participant's answer to one trial, parsed: what the session, the study store and the
    loop take as it is.

    Made by :func:`parse_answer`; :func:`check_trial_answer` checks its preference for a trial
    and marks it, so that a later check for the same trial (same index, action and previous
    action) returns it unchanged. Equality compares the label and the preference only.

    Attributes:
        label: The label ``0..r-1``, or ``None`` (declined).
        preference: ``"better"``, ``"worse"`` or ``None`` (declined).
        num_categories: ``r``, the number of categories the label was parsed for.
        checked_for: ``(trial_index, action, previous_action)`` of the trial whose rules
            :func:`check_trial_answer` checked it against, or ``None`` (not set by the
            constructor).

    Raises:
        ValueError: if ``label`` is not ``None`` or an integer ``0..r-1``, or ``preference``
            not ``None`` or one of :data:`PREFERENCES` (build an answer from raw input with
            :func:`parse_answer`).
    """

    label: int | None
    preference: Preference | None
    num_categories: int
    checked_for: tuple[int, tuple[float, ...], tuple[float, ...] | None] | None = field(
        default=None, init=False, compare=False, repr=False
    )

    def __post_init__(self) -> None:
        r = self.num_categories
        if not is_integer(r) or r < 2:
            raise ValueError(f"an answer needs num_categories >= 2, got {r!r}.")
        if self.label is not None and not (is_integer(self.label) and 0 <= self.label < r):
            raise ValueError(f"an answer's label must be None or an integer 0..{r - 1}, got {self.label!r} "
                             "(parse_answer reads names and other forms).")
        if self.preference is not None and self.preference not in PREFERENCES:
            raise ValueError(f"an answer's preference must be None or one of {PREFERENCES}, got {self.preference!r} "
                             "(parse_answer reads other forms).")

    def for_categories(self, num_categories: int) -> Answer:
        """This answer, if it was parsed for ``num_categories`` categories.

        Raises:
            ValueError: naming both numbers of categories.
        """
        if self.num_categories != num_categories:
            raise ValueError(
                f"the answer was parsed for {self.num_categories} categories, but there are {num_categories}."
            )
        return self


def parse_answer(
    label: Any,
    preference: Any = None,
    *,
    num_categories: int,
    category_names: Sequence[str] | None = None,
    label_name: str = "label",
) -> Answer:
    """The :class:`Answer` that ``label`` and ``preference`` denote: the one parser of an answer.

    ``label`` is read by :func:`parse_label`, ``preference`` by :func:`parse_preference`. An
    :class:`Answer` given as ``label`` (with no ``preference`` beside it) is returned as it
    is, once its number of categories is checked.

    Args:
        label: An integer, a category name or its number as a string, ``None`` (declined), or
            an :class:`Answer`.
        preference: ``"better"`` / ``"worse"`` (or ``"b"`` / ``"w"``), or ``None`` (declined).
        num_categories: ``r``.
        category_names: The ``r`` category names, if the study has them.
        label_name: What the label's messages call it (:func:`parse_label`'s ``name``: the
            caller's argument, e.g. ``"ordinal"``); the error's ``field`` is ``"label"`` whatever it is.

    Raises:
        AnswerError: a ``ValueError`` with the parser's message, naming the ``field`` at fault.
        ValueError: for an :class:`Answer` with a preference beside it, or parsed for another
            number of categories.
    """
    if isinstance(label, Answer):
        if preference is not None:
            raise ValueError(
                f"the answer already holds its preference ({label.preference!r}); got another beside it: "
                f"{preference!r}."
            )
        return label.for_categories(num_categories)
    try:
        y = parse_label(label, num_categories=num_categories, category_names=category_names, name=label_name)
    except ValueError as err:
        raise AnswerError("label", str(err)) from None
    try:
        pref = parse_preference(preference)
    except ValueError as err:
        raise AnswerError("preference", str(err)) from None
    return Answer(y, pref, int(num_categories))


def _action_tuple(action: Any) -> tuple[float, ...]:
    if hasattr(action, "tolist"):
        action = action.tolist()
    out = tuple(float(v) for v in action)
    return out


@dataclass(frozen=True)
class Suggestion:
    """An action proposed for a trial, as every layer holds it.

    Attributes:
        trial_index: The trial it is for (from 0).
        action: The action in user units (``d`` floats).
        phase: ``"training"`` or ``"validation"``.
        kind: ``"random"``, ``"acquisition"`` or ``"validation"``.
        acquisition: Name of the acquisition that chose it (``None`` for random and
            validation suggestions).
        acquisition_value: Its acquisition value (nats for the information gain).
        roi_fallback: ``True`` when no candidate was inside the region of interest, so all
            candidates were eligible.
        num_candidates: Candidates scored.
        num_in_roi: Candidates inside the ROI (``None`` when no ROI was computed).
        index: Row of the action in a finite space's ``candidates()`` (else ``None``).
        predicted_label: For validation suggestions, the label the frozen model predicts.
        ask_preference: Whether a preference against the previous action can be asked (not on
            the first trial, nor when the action repeats the previous one).
        resumed: Whether the suggestion was recorded by an earlier, interrupted session.
        timestamp: When it was recorded (UTC ISO 8601), for stored suggestions.
        notes: Anything else the strategy reported (JSON-serialisable), e.g. a failed
            continuous polish.
    """

    trial_index: int
    action: tuple[float, ...]
    phase: Phase = "training"
    kind: SuggestionKind = "acquisition"
    acquisition: str | None = None
    acquisition_value: float | None = None
    roi_fallback: bool = False
    num_candidates: int = 0
    num_in_roi: int | None = None
    index: int | None = None
    predicted_label: int | None = None
    ask_preference: bool = False
    resumed: bool = False
    timestamp: str | None = None
    notes: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "action", _action_tuple(self.action))
        if self.phase not in PHASES:
            raise ValueError(f"phase must be one of {PHASES}, got {self.phase!r}.")
        if self.kind not in SUGGESTION_KINDS:
            raise ValueError(f"kind must be one of {SUGGESTION_KINDS}, got {self.kind!r}.")

    def as_tensor(self):
        """The action as a ``d`` float64 tensor."""
        import torch

        return torch.tensor(self.action, dtype=torch.float64)

    #: Fields stored as the suggestion's metadata (the rest are columns or session state).
    _METADATA = (
        "kind", "acquisition", "acquisition_value", "roi_fallback", "num_candidates", "num_in_roi", "index",
        "predicted_label", "ask_preference", "notes",
    )

    def to_metadata(self) -> dict[str, Any]:
        """JSON-serialisable description (stored with the suggestion and the trial)."""
        out = {k: getattr(self, k) for k in self._METADATA}
        out["trial_index"] = self.trial_index
        out["phase"] = self.phase
        out["notes"] = dict(self.notes)
        if out["acquisition_value"] is not None and not math.isfinite(out["acquisition_value"]):
            out["acquisition_value"] = None
        return out

    @classmethod
    def from_metadata(
        cls,
        trial_index: int,
        action: Sequence[float],
        metadata: Mapping[str, Any] | None,
        *,
        phase: Phase | None = None,
        timestamp: str | None = None,
        resumed: bool = False,
    ) -> Suggestion:
        """Rebuild a stored suggestion; unknown or missing metadata keys are tolerated.

        Missing metadata keys take their defaults, and keys that are not fields of a
        :class:`Suggestion` are kept in ``notes`` (a study written by another version of
        roial_torch may have either).
        """
        meta = dict(metadata or {})
        known = {f.name for f in fields(cls)}
        kwargs = {k: meta.pop(k) for k in list(meta) if k in known and k not in ("trial_index", "action")}
        meta.pop("trial_index", None)
        notes = dict(kwargs.pop("notes", None) or {})
        notes.update(meta)
        if phase is not None:
            kwargs["phase"] = phase
        kwargs.setdefault("kind", "acquisition")
        return cls(
            trial_index=int(trial_index), action=action, timestamp=timestamp, resumed=resumed, notes=notes, **kwargs
        )


@dataclass(frozen=True)
class Trial:
    """One trial that received its answers, as every layer holds it.

    Attributes:
        index: Position in the study, from 0.
        phase: ``"training"`` or ``"validation"``.
        action: The action tried, in user units (``d`` floats).
        label: Ordinal label ``0..r-1``, or ``None`` if declined.
        preference: ``"better"`` / ``"worse"`` than the previous trial's action, or ``None``.
        label_name: The category name of ``label``, when the categories have names.
        timestamp: UTC ISO 8601 time at which it was recorded (stored trials).
        suggestion: Metadata of the suggestion that produced it (stored trials), or ``None``.
        datapoint: The model's datapoint for the action (training trials in the loop).
        predicted_label: The label the frozen model predicted (validation trials in the loop).
    """

    index: int
    phase: Phase
    action: tuple[float, ...]
    label: int | None
    preference: Preference | None = None
    label_name: str | None = None
    timestamp: str | None = None
    suggestion: Mapping[str, Any] | None = None
    datapoint: int | None = None
    predicted_label: int | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "action", _action_tuple(self.action))
        if self.phase not in PHASES:
            raise ValueError(f"phase must be one of {PHASES}, got {self.phase!r}.")

    def as_tensor(self):
        """The action as a ``d`` float64 tensor."""
        import torch

        return torch.tensor(self.action, dtype=torch.float64)

    def to_dict(self) -> dict[str, Any]:
        """A plain dict (JSON-serialisable)."""
        out = asdict(self)
        out["action"] = list(self.action)
        return out


# ---------------------------------------------------------------------- trial rules
# The rules every layer that records a trial applies (the loop, its history, the study store,
# the session), written once here.


class TrialConflictError(ValueError):
    """An answer that does not belong to the trial it claims: the trial is not the pending
    one, or it is already recorded with a different answer."""


def same_action(a: Sequence[float], b: Sequence[float]) -> bool:
    """Whether two actions (user units) are the same action: every value exactly equal.

    Exact, without a tolerance, because it must agree with the model: the loop makes a
    repeated action the same datapoint only when it is exactly the same (in a finite space
    every action is first snapped to its candidate, so two answers for one candidate compare
    equal; in a box, the same coordinates). A stored study keeps each action exactly (JSON
    writes every float so that it reads back bit for bit), so a study replays to the same
    decisions. A tolerance would only make the question ("is this the previous action?") and
    the model disagree for actions closer than it.
    """
    return len(a) == len(b) and all(float(x) == float(y) for x, y in zip(a, b))


#: The most digits of a trial index a message shows (as the server quotes 40 characters at most).
QUOTED_DIGITS = 40


def trial_name(trial_index: int) -> str:
    """How a message names a trial: ``"trial_index 1 (trial 2)"``, its index from 0 (as the API
    and the study file number it) and its number from 1 (as people count). An index of more than
    :data:`QUOTED_DIGITS` digits shows its first ones and its number of digits
    (``"trial_index 1111… (4001 digits)"``), so a message stays short whatever was sent."""
    index = operator.index(trial_index)
    try:
        text = str(index)
    except ValueError:  # more digits than Python converts to text (sys.get_int_max_str_digits)
        return "a trial_index of more than 4300 digits"
    if len(text) > QUOTED_DIGITS:
        return f"trial_index {text[:QUOTED_DIGITS]}… ({len(text)} digits)"
    return f"trial_index {text}" + (f" (trial {index + 1})" if index >= 0 else "")


def check_trial_index(trial_index: Any, pending: int) -> int:
    """``trial_index`` if it names the pending trial (index ``pending``), as Ax's
    ``complete_trial(index)`` checks that data belongs to its trial.

    Raises:
        TypeError: if ``trial_index`` is not an integer.
        TrialConflictError: if it is not ``pending`` (the message names both by
            :func:`trial_name`).
    """
    if not is_integer(trial_index):
        raise TypeError(f"trial_index must be an integer, got {trial_index!r}.")
    if trial_index < 0:
        raise TrialConflictError(f"the answer is for {trial_name(trial_index)}, but trials are numbered from 0.")
    if trial_index != pending:
        state = "is already recorded" if trial_index < pending else "has not been suggested yet"
        raise TrialConflictError(
            f"the answer is for {trial_name(trial_index)}, which {state}; the pending trial is {trial_name(pending)}."
        )
    return trial_index


def check_trial_phase(phase: Any, trial_index: int, previous_phase: Phase | None) -> Phase:
    """``phase`` if trial ``trial_index`` may have it after a trial of ``previous_phase``
    (``None`` for the first trial): training trials come first, then validation trials.

    Raises:
        ValueError: naming the phase, or the trial that breaks the order.
    """
    if phase not in PHASES:
        raise ValueError(f"phase must be one of {PHASES}, got {phase!r}.")
    if phase == "training" and previous_phase == "validation":
        raise ValueError(
            f"trial {trial_index}: a training trial cannot follow a validation trial (trial {trial_index - 1})."
        )
    return phase


def check_trial_preference(
    preference: Preference | None,
    trial_index: int,
    action: Sequence[float],
    previous_action: Sequence[float] | None,
) -> Preference | None:
    """``preference`` (parsed) if trial ``trial_index`` may have one: not on the first trial
    (there is no previous action), nor when its ``action`` repeats ``previous_action``
    (:func:`same_action`: a preference between an action and itself says nothing).

    Raises:
        ValueError: saying which of the two it is.
    """
    if preference is None:
        return None
    if trial_index == 0 or previous_action is None:
        raise ValueError("the first trial has no previous action: no preference can be given (it must be None).")
    if same_action(action, previous_action):
        raise ValueError(
            f"{trial_name(trial_index)} repeats the action of the previous trial: a preference between an action "
            "and itself says nothing, so no preference can be given (it must be None)."
        )
    return preference


def check_trial_answer(
    answer: Answer,
    trial_index: int,
    action: Sequence[float],
    previous_action: Sequence[float] | None,
) -> Answer:
    """``answer``, its preference checked for trial ``trial_index`` by
    :func:`check_trial_preference` and the answer marked as checked for that trial.

    An answer already checked for the same trial (the same index, action and previous action)
    is returned as it is, unchecked again.

    Raises:
        ValueError: the message of :func:`check_trial_preference`.
    """
    action = tuple(float(v) for v in action)
    previous = None if previous_action is None else tuple(float(v) for v in previous_action)
    done = answer.checked_for
    if done is not None and done[0] == trial_index and same_action(done[1], action) and (
        (done[2] is None) == (previous is None) and (previous is None or same_action(done[2], previous))
    ):
        return answer
    check_trial_preference(answer.preference, trial_index, action, previous)
    checked = Answer(answer.label, answer.preference, answer.num_categories)
    object.__setattr__(checked, "checked_for", (trial_index, action, previous))
    return checked
