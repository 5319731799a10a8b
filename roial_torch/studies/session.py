r"""Drive a stored study from Python with the same durability guarantees as ``roial run``.

A :class:`StudySession` couples a :class:`~roial_torch.studies.StudyStore` with the
:class:`~roial_torch.loop.ROIAL` loop rebuilt from it (with the study's acquisition, which may
be any that :mod:`roial_torch.acquisition.factory` accepts). The order of operations is what
makes a study lose nothing:

1. :meth:`StudySession.next_trial` returns the pending suggestion if one was recorded (a
   resumed study shows the same action again), otherwise computes one and records it
   *before* returning it;
2. :meth:`StudySession.answer` commits the answer to the database *before* the model is
   updated, so a crash at any point loses at most the question, never an answer.

Example:
    >>> with StudyStore.open("study.db") as store:
    ...     session = StudySession(store)
    ...     while not session.finished:
    ...         trial = session.next_trial()                 # trial.action in user units
    ...         label, preference = ask_participant(trial.action, session.previous_action)
    ...         session.answer(label, preference if trial.ask_preference else None)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import torch
from torch import Tensor

from roial_torch.loop import ROIAL
from roial_torch.studies.store import StudyStore
from roial_torch.vocabulary import Suggestion

__all__ = ["StudyReplayError", "StudySession", "loop_from_store", "same_action"]


class StudyReplayError(ValueError):
    """The trials stored in a study cannot be replayed into the loop."""


def loop_from_store(store: StudyStore) -> ROIAL:
    """The :class:`~roial_torch.loop.ROIAL` loop of a study with every stored trial replayed."""
    try:
        loop = ROIAL.from_config(store.config)
    except (ValueError, TypeError) as err:
        raise StudyReplayError(f"{store.path}: the study's settings cannot build the loop: {err}") from None
    try:
        loop.replay(store.trials())
    except ValueError as err:
        raise StudyReplayError(f"{store.path}: the stored trials cannot be replayed: {err}") from None
    return loop


def same_action(a: Sequence[float], b: Sequence[float]) -> bool:
    """Whether two actions (in user units) are the same, to rounding (relative 1e-12)."""
    return len(a) == len(b) and all(
        abs(float(x) - float(y)) <= 1e-12 * max(1.0, abs(float(x))) for x, y in zip(a, b)
    )


class StudySession:
    """A study in progress: the store, the loop rebuilt from it, and the pending trial.

    Args:
        store: A writable :class:`~roial_torch.studies.StudyStore`.
        verify_resumed: On resume, also recompute the suggestion and log a
            ``"suggestion_mismatch"`` event if it differs from the recorded one (the
            recorded one is what is shown).
    """

    def __init__(self, store: StudyStore, *, verify_resumed: bool = True) -> None:
        self.store = store
        self.config = store.config
        self.loop = loop_from_store(store)
        self.verify_resumed = verify_resumed
        self._pending: Suggestion | None = None

    @property
    def num_trials(self) -> int:
        return self.store.num_trials

    @property
    def finished(self) -> bool:
        """Whether every training and validation trial of the study is recorded."""
        return self.store.num_trials >= self.config.total_trials

    @property
    def previous_action(self) -> tuple[float, ...] | None:
        """The action of the last recorded trial (user units), or ``None``."""
        n = self.store.num_trials
        return None if n == 0 else self.store.trial(n - 1).action

    def next_trial(self) -> Suggestion:
        """The pending trial's :class:`~roial_torch.vocabulary.Suggestion`, recorded in the
        store before it is returned (``resumed=True`` when an earlier session recorded it)."""
        if self.finished:
            raise RuntimeError(f"{self.store.path}: all {self.config.total_trials} trials are recorded.")
        i = self.store.num_trials
        if self._pending is not None and self._pending.trial_index == i:
            return self._pending
        recorded = self.store.pending_suggestion()
        if recorded is not None:
            suggestion = replace(recorded, resumed=True)
            if self.verify_resumed:
                fresh = self.loop.suggest().action
                if not same_action(fresh, suggestion.action):
                    self.store.log_event(
                        "suggestion_mismatch",
                        {"trial_index": i, "pending": list(suggestion.action), "recomputed": list(fresh)},
                    )
        else:
            suggestion = self.store.record_suggestion(self.loop.suggest())
        previous = self.previous_action
        ask = previous is not None and not same_action(previous, suggestion.action)
        self._pending = replace(suggestion, phase=self.config.phase_of(i), ask_preference=ask)
        return self._pending

    def next_action(self) -> Tensor:
        """The pending action in user units (see :meth:`next_trial`)."""
        return torch.tensor(self.next_trial().action, dtype=torch.float64)

    def answer(self, label: int | str | None, preference: str | None = None) -> None:
        """Record the participant's answers to the pending trial, then update the model.

        Args:
            label: Ordinal label (number or category name), or ``None`` if declined.
            preference: ``"better"`` / ``"worse"`` than the previous action, or ``None``.

        Raises:
            ValueError: For an invalid answer (nothing is stored).
        """
        trial = self.next_trial()
        if preference is not None and not trial.ask_preference:
            raise ValueError(
                "no preference can be given for this trial (it is the first, or repeats the previous action)."
            )
        stored = self.store.append_trial(
            trial.action, label=label, preference=preference, phase=trial.phase, suggestion=trial
        )
        self._pending = None
        self.loop.observe(stored.action, ordinal=stored.label, preference=stored.preference, phase=stored.phase)
