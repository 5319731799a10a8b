r"""The study file's format: its markers, its tables, and the decoding of every row.

A study is an SQLite database marked twice, so that no other file is mistaken for one:
``PRAGMA application_id = 0x524F4941`` ("ROIA", :data:`APPLICATION_ID`, read from the header
without SQLite by :func:`read_header`) and ``meta.format = 'roial_torch.study'``
(:data:`FORMAT_MARKER`, read by :func:`verify` with the schema version). A file written by a
newer schema (:data:`SCHEMA_VERSION`) is refused, never half-read.

Schema (``PRAGMA user_version = 1``)::

    meta(key TEXT PRIMARY KEY, value TEXT)      -- format = 'roial_torch.study',
                                                -- schema_version = '1', created_at, library_version
    config(id INTEGER PRIMARY KEY CHECK (id = 1), json TEXT)   -- StudyConfig.to_dict()
    trials(idx INTEGER PRIMARY KEY,             -- 0, 1, 2, ... in order
           phase TEXT,                          -- 'training' | 'validation'
           action TEXT,                         -- JSON list, user units
           label INTEGER NULL,                  -- 0..r-1, NULL: declined
           preference TEXT NULL,                -- 'better' | 'worse' than the previous trial's
                                                -- action, NULL: declined (always NULL at idx 0)
           timestamp TEXT,                      -- UTC ISO 8601
           suggestion TEXT NULL)                -- JSON metadata of the suggestion
    suggestions(id INTEGER PRIMARY KEY, trial_index INTEGER, action TEXT,
                metadata TEXT NULL, timestamp TEXT)   -- what the algorithm proposed
    events(id INTEGER PRIMARY KEY, timestamp TEXT, kind TEXT, data TEXT NULL)
                                                -- free-form log (sessions, model summaries,
                                                -- warnings, amendments, notes)

**Every row is decoded as it is read** (:class:`RowDecoder`): a value the schema cannot hold
(a label out of range, an action of the wrong length, metadata that is not JSON) raises one
:class:`~roial_torch.studies.errors.StudyFileError` naming the row, never a half-built trial.
"""

from __future__ import annotations

import json
import os
import sqlite3
from typing import Any

from roial_torch.checks import is_integer, is_number
from roial_torch.studies.config import StudyConfigError, StudyOutline
from roial_torch.studies.errors import StudyFileError
from roial_torch.vocabulary import PHASES, PREFERENCES, Suggestion, Trial

__all__ = [
    "APPLICATION_ID",
    "FORMAT_MARKER",
    "SCHEMA",
    "SCHEMA_VERSION",
    "SUGGESTION_COLUMNS",
    "TRIAL_COLUMNS",
    "RowDecoder",
    "read_header",
    "verify",
]

#: ``meta.format`` of a study.
FORMAT_MARKER = "roial_torch.study"
#: The schema this library writes; files of a newer one are refused.
SCHEMA_VERSION = 1
#: ``PRAGMA application_id`` of a study ("ROIA").
APPLICATION_ID = 0x524F4941
_SQLITE_MAGIC = b"SQLite format 3\x00"

#: The tables of a new study.
SCHEMA = f"""
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE config (id INTEGER PRIMARY KEY CHECK (id = 1), json TEXT NOT NULL);
CREATE TABLE trials (
    idx INTEGER PRIMARY KEY CHECK (idx >= 0),
    phase TEXT NOT NULL CHECK (phase IN ('training', 'validation')),
    action TEXT NOT NULL,
    label INTEGER CHECK (label IS NULL OR label >= 0),
    preference TEXT CHECK (preference IS NULL OR preference IN ('better', 'worse')),
    timestamp TEXT NOT NULL,
    suggestion TEXT
);
CREATE TABLE suggestions (
    id INTEGER PRIMARY KEY,
    trial_index INTEGER NOT NULL,
    action TEXT NOT NULL,
    metadata TEXT,
    timestamp TEXT NOT NULL
);
CREATE TABLE events (id INTEGER PRIMARY KEY, timestamp TEXT NOT NULL, kind TEXT NOT NULL, data TEXT);
PRAGMA application_id = {APPLICATION_ID};
PRAGMA user_version = {SCHEMA_VERSION};
"""

#: The columns :meth:`RowDecoder.trial` decodes, in its order.
TRIAL_COLUMNS = "SELECT idx, phase, action, label, preference, timestamp, suggestion FROM trials"
#: The columns :meth:`RowDecoder.suggestion` decodes, in its order.
SUGGESTION_COLUMNS = "SELECT id, trial_index, action, metadata, timestamp FROM suggestions"


def read_header(path: str | os.PathLike, fd: int | None = None) -> None:
    """Refuse anything but a roial_torch study from its first 100 bytes, without SQLite.

    Args:
        path: The file (named in errors; read unless ``fd`` is given).
        fd: An open descriptor of it, read instead of the path.

    Raises:
        StudyFileError: saying what the file is instead (not SQLite, truncated, foreign).
    """
    try:
        if fd is None:
            with open(path, "rb") as fh:
                head = fh.read(100)
        else:
            head = os.pread(fd, 100, 0)
    except OSError as e:
        raise StudyFileError(path, f"cannot be read: {e.strerror}") from None
    if not head.startswith(_SQLITE_MAGIC):
        raise StudyFileError(path, "is not a roial_torch study file (not an SQLite database)")
    if len(head) < 100:
        raise StudyFileError(path, "is damaged: truncated SQLite header")
    app = int.from_bytes(head[68:72], "big")
    if app != APPLICATION_ID:
        raise StudyFileError(
            path, f"is an SQLite database but not a roial_torch study (application id {app:#x}, not {APPLICATION_ID:#x})"
        )


def verify(path: str | os.PathLike, conn: sqlite3.Connection) -> tuple[dict[str, Any], StudyOutline]:
    """Check that ``conn`` holds a study this library can read, by reading it (nothing is written).

    Returns:
        The stored configuration (as :meth:`StudyConfig.to_dict` wrote it) and its outline.

    Raises:
        StudyFileError: naming the problem (a foreign database, a newer schema, missing
            tables, an integrity check that fails, an invalid configuration).
    """
    tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
    if "meta" not in tables:
        raise StudyFileError(path, "is an SQLite database but not a roial_torch study (no 'meta' table)")
    meta = dict(conn.execute("SELECT key, value FROM meta").fetchall())
    if meta.get("format") != FORMAT_MARKER:
        raise StudyFileError(
            path, f"is an SQLite database but not a roial_torch study (format marker {meta.get('format')!r})"
        )
    try:
        version = int(meta.get("schema_version", ""))
    except ValueError:
        raise StudyFileError(path, f"has an invalid schema version {meta.get('schema_version')!r}") from None
    if version > SCHEMA_VERSION:
        raise StudyFileError(
            path, f"was written with schema version {version}, newer than this library's {SCHEMA_VERSION}; upgrade roial_torch"
        )
    missing = {"config", "trials", "suggestions", "events"} - tables
    if missing:
        raise StudyFileError(path, f"is damaged: missing table(s) {sorted(missing)}")
    problems = [r[0] for r in conn.execute("PRAGMA quick_check").fetchall()]
    if problems != ["ok"]:
        raise StudyFileError(path, f"is damaged (SQLite integrity check: {'; '.join(problems[:3])})")
    row = conn.execute("SELECT json FROM config WHERE id = 1").fetchone()
    if row is None:
        raise StudyFileError(path, "is damaged: no stored configuration")
    try:
        data = json.loads(row[0])
        return data, StudyOutline.from_dict(data)
    except (ValueError, TypeError, StudyConfigError) as e:
        raise StudyFileError(path, f"has an invalid stored configuration: {e}") from None


class RowDecoder:
    """Decodes the rows of one study into :class:`~roial_torch.vocabulary.Trial` and
    :class:`~roial_torch.vocabulary.Suggestion` objects, checking every value.

    Args:
        path: The study file (named in errors).
        outline: Its configuration's outline (dimension, parameter and category names, phases).
    """

    def __init__(self, path: str | os.PathLike, outline: StudyOutline) -> None:
        self.path = path
        self.outline = outline

    def damaged(self, what: str, problem: str) -> StudyFileError:
        """The error for a row that the schema cannot hold."""
        return StudyFileError(self.path, f"is damaged: {what} {problem}")

    def json(self, text: Any, what: str) -> Any:
        """The JSON value of a column (``None`` for NULL)."""
        if text is None:
            return None
        try:
            return json.loads(text)
        except (TypeError, ValueError):
            raise self.damaged(what, f"is not valid JSON ({str(text)[:60]!r})") from None

    def _action(self, text: Any, what: str) -> tuple[float, ...]:
        value = self.json(text, f"the action of {what}")
        o = self.outline
        if not isinstance(value, list) or len(value) != o.dim or not all(is_number(v, finite=True) for v in value):
            raise self.damaged(
                f"the action of {what}",
                f"is {str(text)[:80]}, not a list of {o.dim} finite numbers ({', '.join(o.parameter_names)})",
            )
        return tuple(float(v) for v in value)

    def _metadata(self, text: Any, what: str) -> dict[str, Any] | None:
        value = self.json(text, what)
        if value is not None and not isinstance(value, dict):
            raise self.damaged(what, f"is {str(text)[:60]!r}, not a JSON object")
        return value

    def trial(self, row: tuple) -> Trial:
        """A row of :data:`TRIAL_COLUMNS` as a :class:`~roial_torch.vocabulary.Trial`."""
        idx, phase, action, label, preference, timestamp, suggestion = row
        what = f"trial {idx}"
        names = self.outline.category_names
        if phase not in PHASES:
            raise self.damaged(what, f"has phase {phase!r}, not one of {list(PHASES)}")
        if label is not None and not (is_integer(label) and 0 <= label < len(names)):
            raise self.damaged(what, f"has label {label!r}, not one of 0..{len(names) - 1} or empty")
        if preference is not None and preference not in PREFERENCES:
            raise self.damaged(what, f"has preference {preference!r}, not one of {list(PREFERENCES)} or empty")
        return Trial(
            index=idx,
            phase=phase,
            action=self._action(action, what),
            label=label,
            preference=preference,
            label_name=None if label is None else names[label],
            timestamp=timestamp,
            suggestion=self._metadata(suggestion, f"the suggestion metadata of {what}"),
        )

    def suggestion(self, row: tuple) -> Suggestion:
        """A row of :data:`SUGGESTION_COLUMNS` as a :class:`~roial_torch.vocabulary.Suggestion`."""
        rowid, index, action, meta, timestamp = row
        what = f"suggestion {rowid}"
        if not is_integer(index) or index < 0:
            raise self.damaged(what, f"is for trial {index!r}, not a trial number")
        x = self._action(action, what)
        m = self._metadata(meta, f"the metadata of {what}")
        try:
            return Suggestion.from_metadata(index, x, m, phase=self.outline.phase_of(index), timestamp=timestamp)
        except (TypeError, ValueError) as e:
            raise self.damaged(f"the metadata of {what}", f"cannot be read: {e}") from None
