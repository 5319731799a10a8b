r"""Drive a stored study from Python with the same durability guarantees as ``roial run``.

A :class:`StudySession` couples a :class:`~roial_torch.studies.StudyStore` with the
:class:`~roial_torch.loop.ROIAL` loop rebuilt from it (with the study's acquisition, which may
be any that :mod:`roial_torch.acquisition.factory` accepts). The order of operations is what
makes a study lose nothing:

1. opening the session proves that the study can be written (it commits a ``"session"``
   event), so a read-only file or a full disk is reported before anyone is asked anything;
2. :meth:`StudySession.next_trial` returns the pending suggestion if one was recorded (a
   resumed study shows the same action again, after checking that it is an action of the
   space), otherwise computes one and records it *before* returning it;
3. :meth:`StudySession.answer` commits the answer to the database *before* the model is
   updated, so a crash at any point loses at most the question, never an answer. It is the
   answer's only write: the next :meth:`StudySession.flush` (the next :meth:`next_trial`
   calls it) records a small summary of the model (:func:`model_summary`) that
   ``roial status`` shows without rebuilding the model.

Warnings raised while the loop works (a :class:`~roial_torch.models.LaplaceConvergenceWarning`
of a replayed refit, say) are written to the study's event log (kind ``"warning"``, each
distinct one once) instead of the participant's screen; ``roial status`` lists them.

Example:
    >>> with StudyStore.open("study.db") as store:
    ...     session = StudySession(store)
    ...     while not session.finished:
    ...         trial = session.next_trial()                 # trial.action in user units
    ...         label, preference = ask_participant(trial.action, session.previous_action)
    ...         session.answer(label, preference if trial.ask_preference else None)
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import replace
from typing import Any

import torch
from torch import Tensor

from roial_torch.checks import is_integer
from roial_torch.loop import ROIAL
from roial_torch.studies.config import StudyConfig
from roial_torch.studies.errors import StudyCompleteError, StudyReplayError
from roial_torch.studies.store import StudyFileError, StudyStore
from roial_torch.vocabulary import (
    Answer,
    Suggestion,
    Trial,
    TrialConflictError,
    check_trial_answer,
    check_trial_index,
    parse_answer,
    same_action,
    trial_name,
)

__all__ = [
    "SUMMARY_MAX_ACTIONS",
    "StudyCompleteError",
    "StudyReplayError",
    "StudySession",
    "TrialConflictError",
    "check_loop_settings",
    "loop_from_store",
    "model_summary",
    "same_action",
]

#: Largest finite space whose every action the model summary scores after each answer.
SUMMARY_MAX_ACTIONS = 200_000


def check_loop_settings(config: StudyConfig, where: str) -> ROIAL:
    """The loop of ``config``, built to check its settings (``roial init`` does this).

    Raises:
        StudyReplayError: naming ``where`` and what the loop refuses (an acquisition that
            cannot be imported, say).
    """
    try:
        return ROIAL.from_config(config)
    except (ValueError, TypeError) as err:
        raise StudyReplayError(f"{where}: the study's settings cannot build the loop: {err}") from None


def loop_from_store(store: StudyStore) -> ROIAL:
    """The :class:`~roial_torch.loop.ROIAL` loop of a study with every stored trial replayed."""
    loop = check_loop_settings(store.config, os.fspath(store.path))
    try:
        loop.replay(store.trials())
    except ValueError as err:
        raise StudyReplayError(f"{store.path}: the stored trials cannot be replayed: {err}") from None
    return loop


def model_summary(loop: ROIAL, *, max_actions: int = SUMMARY_MAX_ACTIONS) -> dict[str, Any]:
    """What ``roial status`` shows of the model, as JSON-serialisable numbers.

    Keys: ``num_trials``; ``hyperparameters``, the values the model uses and where they come from
    (:meth:`ROIAL.hyperparameters_in_force <roial_torch.loop.ROIAL.hyperparameters_in_force>`'s
    record: the policy, ``source``, the trial they were fitted at, the values); for a finite
    space of at most ``max_actions`` actions also ``num_actions``, ``roi`` (actions in the
    region of interest) and ``predicted_labels`` (actions predicted in each category, label 0
    first); once validation trials are answered, ``validation`` (the
    :meth:`~roial_torch.loop.validation.ValidationReport.format` table).
    """
    out: dict[str, Any] = {"num_trials": loop.num_trials,
                           "hyperparameters": loop.hyperparameters_in_force().to_dict()}
    space = loop.space
    if space.is_finite and space.size <= max_actions:
        roi = loop.roi_mask()
        labels = loop.predict_labels(space.candidates())
        out["num_actions"] = int(space.size)
        out["roi"] = int(roi.sum())
        out["predicted_labels"] = torch.bincount(labels, minlength=loop.num_categories).tolist()
    if any(t.phase == "validation" for t in loop.trials):
        out["validation"] = loop.validation_report().format()
    return out


def _describe_answer(label: int | None, preference: str | None, names: Sequence[str]) -> str:
    """``"label 2 (neutral), preference better"``: an answer as a conflict names it."""
    shown = "declined" if label is None else f"{label} ({names[label]})"
    return f"label {shown}, preference {preference or 'none'}"


class StudySession:
    """A study in progress: the store, the loop rebuilt from it, and the pending trial.

    Args:
        store: A writable :class:`~roial_torch.studies.StudyStore`.
        verify_resumed: On resume, also recompute the suggestion and log a
            ``"suggestion_mismatch"`` event if it differs from the recorded one (the
            recorded one is what is shown).

    Raises:
        StudyFileError: if the store is read-only or damaged;
            :class:`~roial_torch.studies.StudyWriteError` if it cannot be written (disk
            full, read-only file), found before any question is asked.
        StudyReplayError: if the stored trials cannot be replayed.
    """

    def __init__(self, store: StudyStore, *, verify_resumed: bool = True) -> None:
        if not store.writable:
            raise StudyFileError(store.path, "is open read-only; a session records answers: open it with writable=True")
        self.store = store
        self.config = store.config
        self.verify_resumed = verify_resumed
        self._pending: Suggestion | None = None
        self._logged = {(e["data"] or {}).get("message") for e in store.events("warning")}
        self._unlogged: list[dict[str, Any]] = []
        from roial_torch import __version__

        # A committed write before anyone is asked: the study can record answers.
        store.log_event("session", {"pid": os.getpid(), "library_version": __version__,
                                    "num_trials": store.num_trials})
        with self._collect_warnings():
            self.loop = loop_from_store(store)
        models = store.events("model")
        last = (models[-1]["data"] or {}).get("num_trials") if models else None
        # trials recorded without a session, or a run killed before it logged the summary
        self._summary_due = store.num_trials > 0 and last != store.num_trials
        self.flush()

    @contextmanager
    def _collect_warnings(self) -> Iterator[None]:
        """Keep the warnings raised inside for the event log (each distinct message once)."""
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            yield
        for w in caught:
            message = str(w.message)
            if message not in self._logged:
                self._logged.add(message)
                self._unlogged.append(
                    {"category": w.category.__name__, "message": message, "num_trials": self._observed()}
                )

    def _observed(self) -> int:
        """Trials the loop has observed (the store's count while it is being rebuilt)."""
        loop = getattr(self, "loop", None)
        return self.store.num_trials if loop is None else loop.num_trials

    def flush(self) -> None:
        """Write what the session keeps for the event log: the warnings raised so far and,
        after an answer, the :func:`model_summary`. :meth:`next_trial` calls it before it
        computes the next suggestion, so that :meth:`answer` itself makes one write only, the
        answer's; call it when you stop.

        Raises:
            StudyWriteError: if the log cannot be written (no answer is affected).
        """
        summary = None
        if self._summary_due:
            with self._collect_warnings():
                summary = model_summary(self.loop)
        while self._unlogged:
            self.store.log_event("warning", self._unlogged[0])
            self._unlogged.pop(0)
        if summary is not None:
            self.store.log_event("model", summary)
            self._summary_due = False

    @property
    def num_trials(self) -> int:
        return self.store.num_trials

    @property
    def finished(self) -> bool:
        """Whether every training and validation trial of the study is recorded."""
        return self.store.num_trials >= self.config.total_trials

    def _complete(self) -> StudyCompleteError:
        """The error of a request for a trial past the last one (the server shows it as 409)."""
        total = self.config.total_trials
        return StudyCompleteError(
            f"the study is complete: all {total} trials are recorded (trial_index 0..{total - 1}, trials 1..{total})"
        )

    @property
    def previous_action(self) -> tuple[float, ...] | None:
        """The action of the last recorded trial (user units), or ``None``."""
        n = self.store.num_trials
        return None if n == 0 else self.store.trial(n - 1).action

    def next_trial(self) -> Suggestion:
        """The pending trial's :class:`~roial_torch.vocabulary.Suggestion`, recorded in the
        store before it is returned (``resumed=True`` when an earlier session recorded it).

        Raises:
            StudyCompleteError: if every trial is recorded (:attr:`finished`).
            StudyFileError: if the recorded pending suggestion is not an action of the space
                (a damaged row): it is never shown.
            StudyWriteError: if the new suggestion cannot be recorded (nothing is shown).
        """
        if self.finished:
            raise self._complete()
        i = self.store.num_trials
        if self._pending is not None and self._pending.trial_index == i:
            return self._pending
        self.flush()
        recorded = self.store.pending_suggestion()
        if recorded is not None:
            self.store.check_suggestion(recorded)
            suggestion = replace(recorded, resumed=True)
            if self.verify_resumed:
                with self._collect_warnings():
                    fresh = self.loop.suggest().action
                if not same_action(fresh, suggestion.action):
                    self.store.log_event(
                        "suggestion_mismatch",
                        {"trial_index": i, "pending": list(suggestion.action), "recomputed": list(fresh)},
                    )
        else:
            with self._collect_warnings():
                fresh_suggestion = self.loop.suggest()
            suggestion = self.store.record_suggestion(fresh_suggestion)
        self.flush()
        previous = self.previous_action
        ask = previous is not None and not same_action(previous, suggestion.action)
        self._pending = replace(suggestion, phase=self.config.phase_of(i), ask_preference=ask)
        return self._pending

    def next_action(self) -> Tensor:
        """The pending action in user units (see :meth:`next_trial`)."""
        return torch.tensor(self.next_trial().action, dtype=torch.float64)

    def answer(
        self, label: int | str | Answer | None, preference: str | None = None, *, trial_index: int | None = None
    ) -> Trial:
        """Record the participant's answers to the pending trial, then update the model.

        With ``trial_index`` the call is idempotent, as a client that may send an answer twice
        (a retried request) needs: the answer for the pending trial is recorded; the same
        answer again for a trial already recorded returns that trial and writes nothing; any
        other answer for a recorded trial, or an index that is not yet pending, is refused
        with :class:`~roial_torch.vocabulary.TrialConflictError`.

        The answer is parsed once (:func:`~roial_torch.vocabulary.parse_answer`) and its
        preference checked once for the trial
        (:func:`~roial_torch.vocabulary.check_trial_answer`); the store and the loop take the
        checked :class:`~roial_torch.vocabulary.Answer` as it is.

        Args:
            label: Ordinal label (number or category name), or ``None`` if declined; or the
                whole answer, an :class:`~roial_torch.vocabulary.Answer` (then no
                ``preference`` beside it).
            preference: ``"better"`` / ``"worse"`` than the previous action, or ``None``
                (always on the first trial, and when the action repeats the previous one:
                the suggestion's ``ask_preference`` is ``False``).
            trial_index: The trial answered (:attr:`Suggestion.trial_index
                <roial_torch.vocabulary.Suggestion.trial_index>` of :meth:`next_trial`);
                ``None``: the pending one.

        Returns:
            The recorded :class:`~roial_torch.vocabulary.Trial` (as the store holds it).

        Raises:
            StudyCompleteError: if every trial is recorded and ``trial_index`` is not one of
                them (or is ``None``); a :class:`~roial_torch.vocabulary.TrialConflictError`.
            TrialConflictError: if ``trial_index`` is a later trial than the pending one, or a
                recorded trial whose answer differs from this one (nothing is stored).
            ValueError: For an invalid answer (nothing is stored).
            StudyWriteError: If the answer cannot be written (its cause named; nothing is
                stored, and the same trial can be answered again). The answer is the only
                write: the model summary and warnings are logged by the next :meth:`flush`.

        Example:
            >>> trial = session.next_trial()                                  # doctest: +SKIP
            >>> first = session.answer("good", trial_index=trial.trial_index)  # doctest: +SKIP
            >>> session.answer("good", trial_index=trial.trial_index) == first  # a retry  # doctest: +SKIP
            True
        """
        if trial_index is not None and self._is_recorded(trial_index):
            return self._recorded_answer(self._parse(label, preference), trial_index)
        trial = self.next_trial()
        answer = check_trial_answer(self._parse(label, preference), trial.trial_index, trial.action,
                                    self.previous_action)
        stored = self.store.append_trial(
            trial.action, label=answer, phase=trial.phase, suggestion=trial, index=trial.trial_index,
        )
        self._pending = None
        self._summary_due = True
        with self._collect_warnings():
            self.loop.observe(stored.action, ordinal=answer, phase=stored.phase)
        return stored

    def _parse(self, label: Any, preference: Any) -> Answer:
        names = self.store.outline.category_names
        return parse_answer(label, preference, num_categories=len(names), category_names=names)

    def _is_recorded(self, trial_index: Any) -> bool:
        """Whether ``trial_index`` names a recorded trial (``False``: the pending one); otherwise
        ``TypeError`` or :class:`~roial_torch.vocabulary.TrialConflictError`."""
        n = self.store.num_trials
        if not is_integer(trial_index):
            raise TypeError(f"trial_index must be an integer, got {trial_index!r}.")
        if 0 <= trial_index < n:
            return True
        if trial_index >= n and self.finished:
            raise self._complete()
        check_trial_index(trial_index, n)
        return False

    def _recorded_answer(self, answer: Answer, trial_index: int) -> Trial:
        """The recorded trial ``trial_index`` if it holds this very answer, otherwise
        :class:`~roial_torch.vocabulary.TrialConflictError`."""
        names = self.store.outline.category_names
        y, pref = answer.label, answer.preference
        trial = self.store.trial(trial_index)
        if (trial.label, trial.preference) != (y, pref):
            was, now = _describe_answer(trial.label, trial.preference, names), _describe_answer(y, pref, names)
            raise TrialConflictError(
                f"{trial_name(trial_index)} is already recorded with {was}; this answer ({now}) differs and was not "
                "recorded."
            )
        return trial
