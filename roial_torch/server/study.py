r"""The study behind ``roial serve``: the writable store and its session on a thread of their own.

An SQLite connection belongs to the thread that opened it, and the session's loop is not
thread-safe, so :class:`StudyService` keeps two single-thread executors:

- the **writer** opens the study writable (it holds the writer lock for the server's life)
  and runs every call that touches the :class:`~roial_torch.studies.session.StudySession`,
  one at a time, in the order they arrive: the suggestion, the answers, the landscape. An
  answer is committed by :meth:`StudySession.answer` before the model is updated, and once
  it is acknowledged the next suggestion is computed and recorded (as ``roial run`` does);
- the **reader** holds a read-only store of the same file for what only reads the records
  (status, trials, CSV export), so these answer while the writer computes a suggestion.
  Each read starts after every commit acknowledged before it (SQLite's write-ahead log).

:func:`record_answer` is the answer contract of ``POST /api/trials``: the answer to the
pending trial is recorded once; the same answer posted again is recognised and adds
nothing; any other answer to a recorded trial, or an answer to a trial that is not the
pending one, is a :class:`TrialConflictError`.
"""

from __future__ import annotations

import asyncio
import logging
import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, TypeVar

from roial_torch.studies import StudyOutline, StudyStore, Suggestion, Trial
from roial_torch.studies.export import csv_text, trial_record
from roial_torch.server.errors import InvalidRequestError
from roial_torch.vocabulary import AnswerError, TrialConflictError, parse_answer

__all__ = [
    "StudyService",
    "record_answer",
    "suggestion_json",
]

log = logging.getLogger("roial_torch.server")
T = TypeVar("T")


def suggestion_json(outline: StudyOutline, suggestion: Suggestion, previous: tuple[float, ...] | None,
                    total_trials: int) -> dict[str, Any]:
    """The pending suggestion as the API shows it (``action``: parameter name -> value in the
    user's units, ``values``: the same numbers in the parameters' order)."""
    names = outline.parameter_names
    return {
        "trial_index": suggestion.trial_index,
        "total_trials": total_trials,
        "action": dict(zip(names, suggestion.action)),
        "values": list(suggestion.action),
        "phase": suggestion.phase,
        "ask_preference": suggestion.ask_preference,
        "previous_action": None if previous is None else dict(zip(names, previous)),
        "kind": suggestion.kind,
        "acquisition": suggestion.acquisition,
        "roi_fallback": suggestion.roi_fallback,
        "resumed": suggestion.resumed,
        "timestamp": suggestion.timestamp,
    }


def record_answer(session: Any, trial_index: int, label: Any, preference: Any) -> tuple[Trial, bool]:
    """Record the answer to trial ``trial_index`` of a session exactly once.

    The contract is the session's (:meth:`StudySession.answer
    <roial_torch.studies.session.StudySession.answer>` with ``trial_index``); this only names
    the request field at fault and says whether the call recorded the answer.

    Args:
        session: A :class:`~roial_torch.studies.session.StudySession`.
        trial_index: The trial answered (from 0), as the suggestion named it.
        label: Label ``0..r-1``, a category name, or ``None`` (declined).
        preference: ``"better"`` / ``"worse"`` (or ``"b"`` / ``"w"``), or ``None`` (declined).

    Returns:
        ``(trial, created)``: the recorded trial, and whether this call recorded it (``False``
        when the same answer was already recorded for that trial).

    Raises:
        InvalidRequestError: naming ``label`` or ``preference`` when it is not an answer of
            this study or of this trial (nothing recorded).
        TrialConflictError: when another answer is recorded for the trial, or the trial is
            not the pending one (the session's :class:`~roial_torch.studies.errors.StudyCompleteError`
            once every trial is recorded).
        StudyWriteError: when the answer cannot be written (nothing recorded).
    """
    names = session.store.outline.category_names
    try:
        answer = parse_answer(label, preference, num_categories=len(names), category_names=names)
    except AnswerError as e:
        raise InvalidRequestError(e.field, str(e)) from None
    n = session.num_trials
    try:
        trial = session.answer(answer, trial_index=trial_index)
    except TrialConflictError:
        raise
    except ValueError as e:  # the label and preference parse: a preference this trial cannot have
        # the library's words are Python's ("it must be None"); JSON's value is null
        raise InvalidRequestError("preference", str(e).replace("None", "null")) from None
    return trial, session.num_trials > n


class StudyService:
    """A study served over HTTP: the session on the writer thread, a read-only store on the reader.

    Opening it takes the study's writer lock, replays the trials and proves that the study can
    be written (:class:`~roial_torch.studies.session.StudySession`), so every error a study
    can have is raised here, before the server listens.

    Args:
        path: The study file.

    Attributes:
        about: What never changes (``name``, ``parameters``, ``categories``, the schedule).
        num_trials: The trials recorded (kept by the writer thread).

    Raises:
        FileNotFoundError, StudyFileError, StudyLockedError, StudyWriteError,
        StudyReplayError: as :meth:`StudyStore.open` and :class:`StudySession` raise them.
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self._writer = ThreadPoolExecutor(max_workers=1, thread_name_prefix="roial-study-writer")
        self._reader = ThreadPoolExecutor(max_workers=1, thread_name_prefix="roial-study-reader")
        self._session: Any = None
        self._records: StudyStore | None = None
        self._landscapes: dict[tuple, dict[str, Any]] = {}
        self.num_trials = 0
        try:
            self._writer.submit(self._open_session).result()
            self._reader.submit(self._open_records).result()
            self.about = self._writer.submit(self._describe).result()
        except BaseException:
            self.close()
            raise

    # -- on the writer thread ------------------------------------------------------------
    def _open_session(self) -> None:
        from roial_torch.studies.session import StudySession

        store = StudyStore.open(self.path, writable=True)
        try:
            self._session = StudySession(store)
        except BaseException:
            store.close()
            raise
        self.num_trials = self._session.num_trials

    def _describe(self) -> dict[str, Any]:
        """What never changes: the study's name, parameters and categories."""
        config = self._session.config
        lower, upper = config.space.bounds.tolist()
        return {
            "name": config.name,
            "parameters": [
                {"name": n, "units": u, "lower": lo, "upper": hi}
                for n, u, lo, hi in zip(config.space.names, config.space.units, lower, upper)
            ],
            "categories": [{"label": i, "name": n, "description": d} for i, (n, d) in enumerate(config.categories)],
            "training_trials": config.training_trials,
            "validation_trials": config.validation_trials,
            "total_trials": config.total_trials,
        }

    def _suggestion(self) -> dict[str, Any]:
        session = self._session
        suggestion = session.next_trial()  # StudyCompleteError once every trial is recorded
        return suggestion_json(session.store.outline, suggestion, session.previous_action, session.config.total_trials)

    def _answer(self, trial_index: int, label: Any, preference: Any) -> dict[str, Any]:
        trial, created = record_answer(self._session, trial_index, label, preference)
        if created:
            self.num_trials = self._session.num_trials
            self._landscapes.clear()
            self._writer.submit(self._prepare_next)
        return {"created": created, "trial": trial_record(self._session.store.outline, trial)}

    def _prepare_next(self) -> None:
        """Record the next suggestion once an answer is acknowledged (as ``roial run`` does);
        a failure is logged here and raised again by the next request for the suggestion."""
        if self._session.finished:
            self._session.flush()
            return
        try:
            self._session.next_trial()
        except Exception as err:  # the next GET /api/suggestion repeats the call and reports it
            log.warning("the next suggestion could not be prepared: %s", err)

    def _landscape(self, x: str | None, y: str | None, at: str | None) -> dict[str, Any]:
        from roial_torch.server.landscape import landscape

        loop = self._session.loop
        pending = self._session.store.pending_suggestion()
        action = None if pending is None else pending.action
        key = (loop.num_trials, action, x, y, at)
        if key not in self._landscapes:
            self._landscapes[key] = landscape(loop, x, y, pending=action, at=at)
        return self._landscapes[key]

    def _close_session(self) -> None:
        session, self._session = self._session, None
        if session is None:
            return
        try:
            session.flush()
        except Exception as err:  # every answer is recorded; only the log entry is missing
            log.warning("the model summary was not logged: %s", err)
        finally:
            session.store.close()

    # -- on the reader thread ------------------------------------------------------------
    def _open_records(self) -> None:
        self._records = StudyStore.open(self.path, writable=False)

    def _status(self) -> dict[str, Any]:
        store = self._records
        trials = store.trials()
        training = sum(t.phase == "training" for t in trials)
        about = self.about
        n, total = len(trials), about["total_trials"]
        models = store.events("model")
        summary = (models[-1]["data"] or None) if models else None
        current = summary if summary is not None and summary.get("num_trials") == n else None
        return {
            "name": about["name"],
            "num_trials": n,
            "total_trials": total,
            "phase": "complete" if n >= total else store.outline.phase_of(n),
            "finished": n >= total,
            "training": {"done": training, "total": about["training_trials"]},
            "validation": {"done": n - training, "total": about["validation_trials"]},
            "category_names": [c["name"] for c in about["categories"]],
            "categories": about["categories"],
            "parameters": about["parameters"],
            "model": current,
            # the values the served model uses (ROIAL.hyperparameters_in_force), recorded with the summary
            "hyperparameters": None if current is None else current.get("hyperparameters"),
        }

    def _trials(self) -> list[dict[str, Any]]:
        outline = self._records.outline
        return [trial_record(outline, t) for t in self._records.trials()]

    def _export_csv(self) -> str:
        return csv_text(self._records.outline, self._records.trials())

    def _close_records(self) -> None:
        records, self._records = self._records, None
        if records is not None:
            records.close()

    # -- the interface of the HTTP layer -----------------------------------------------------
    async def _run(self, executor: ThreadPoolExecutor, fn: Callable[..., T], *args: Any) -> T:
        return await asyncio.wrap_future(executor.submit(fn, *args))

    async def status(self) -> dict[str, Any]:
        """Progress, phase, categories, parameters and the last recorded model summary."""
        return await self._run(self._reader, self._status)

    async def suggestion(self) -> dict[str, Any]:
        """The pending suggestion (recorded before it is returned)."""
        return await self._run(self._writer, self._suggestion)

    async def answer(self, trial_index: int, label: Any, preference: Any) -> dict[str, Any]:
        """:func:`record_answer`: ``{"created": bool, "trial": {...}}`` once it is committed."""
        return await self._run(self._writer, self._answer, trial_index, label, preference)

    async def trials(self) -> list[dict[str, Any]]:
        """The recorded trials, in order."""
        return await self._run(self._reader, self._trials)

    async def export_csv(self) -> str:
        """The trials as ``roial export --csv`` writes them."""
        return await self._run(self._reader, self._export_csv)

    async def landscape(self, x: str | None, y: str | None, at: str | None = None) -> dict[str, Any]:
        """:func:`~roial_torch.server.landscape.landscape` of the current model, cut at the
        pending suggestion (``at="pending"``, the default) or the best predicted action."""
        return await self._run(self._writer, self._landscape, x, y, at)

    def close(self) -> None:
        """Log the model summary, close both stores (releasing the writer lock) and the threads."""
        for executor, fn in ((self._writer, self._close_session), (self._reader, self._close_records)):
            try:
                executor.submit(fn).result()
            except RuntimeError:  # already shut down
                pass
            executor.shutdown(wait=True)
