r"""The durable record of a study: :class:`StudyStore`, one SQLite file per participant session.

The store is the API; its layers are modules of their own: :mod:`~roial_torch.studies.files`
(the writer lock on the file's identity, files placed atomically),
:mod:`~roial_torch.studies.errors` (what can go wrong, from SQLite's result codes),
:mod:`~roial_torch.studies.schema` (the file format: markers, tables, the decoding of every row)
and :mod:`~roial_torch.studies.export` (CSV and JSON).

**Durability.** Every answer is committed (``synchronous=FULL``, write-ahead log) before
:meth:`StudyStore.append_trial` returns, so a crash, a power cut or a killed process never
loses an answer that was acknowledged. After each commit the log is copied into the database
file (a passive checkpoint), so the file itself holds every answer even if its log is lost.

**One writer.** A writable store holds an exclusive lock on the study file itself until
:meth:`StudyStore.close` (:class:`~roial_torch.studies.files.DatabaseLock`: another writer is
refused with :class:`StudyLockedError`, a file renamed or replaced while open refuses to be
written with :class:`StudyWriteError`). Read-only opens take no lock and can watch a running
study.

**Nothing is changed before the file is known to be a study**: the SQLite header and its
application id are read first, then the tables are verified by reading them
(:func:`~roial_torch.studies.schema.verify`), and only then is the journal switched to
write-ahead logging. Every row is decoded when the study is opened, so a damaged table is
reported at once, as one :class:`StudyFileError` naming the row, before anyone is asked
anything. A new study is built under an exclusive temporary name and linked into place
atomically; a failure removes it, and a creation killed midway is cleaned up by the next one.

**No torch.** Opening, reading and exporting a study only need the stored configuration as
a dict (:class:`~roial_torch.studies.config.StudyOutline`), so ``roial status`` and
``roial export`` do not load the numerical stack. :attr:`StudyStore.config` (with its action
space) is built on first use; writable stores build it when they open.

Anything that is not a study file (another SQLite database, a text file, a damaged or
truncated study) raises :class:`StudyFileError` with a message saying so.

Example:
    >>> store = StudyStore.create("p01.roial", config)          # doctest: +SKIP
    >>> store.append_trial([0.12, 1.0, 7.5, 12.5], label=2)     # doctest: +SKIP
    >>> store.append_trial([0.13, 1.0, 7.5, 12.5], label="good", preference="better")  # doctest: +SKIP
    >>> store.close()                                           # doctest: +SKIP
"""

from __future__ import annotations

import json
import os
import sqlite3
from collections.abc import Callable, Mapping
from datetime import datetime, timezone
from pathlib import Path
from typing import Any
from urllib.parse import quote

from roial_torch.studies.config import StudyConfig, StudyConfigError, StudyOutline
from roial_torch.studies.errors import (
    SQLITE_CANTOPEN,
    SQLITE_FULL,
    SQLITE_IOERR,
    SQLITE_READONLY,
    StudyFileError,
    StudyLockedError,
    StudyWriteError,
    disk_full,
    sqlite_code,
    write_error,
)
from roial_torch.studies.export import write_csv, write_json
from roial_torch.studies.files import (
    SIBLINGS,
    DatabaseLock,
    exclusive_temp,
    fsync_dir,
    have_flock,
    place,
    remove_stale_creations,
    resolve,
    single_name,
    unlink_with_siblings,
)
from roial_torch.studies.schema import (
    FORMAT_MARKER,
    SCHEMA,
    SCHEMA_VERSION,
    SUGGESTION_COLUMNS,
    TRIAL_COLUMNS,
    RowDecoder,
    read_header,
    verify,
)
from roial_torch.vocabulary import (
    PHASES,
    Answer,
    Suggestion,
    Trial,
    check_trial_answer,
    check_trial_phase,
    parse_answer,
)

__all__ = ["StudyFileError", "StudyLockedError", "StudyStore", "StudyWriteError"]

_UNSET: Any = object()


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds")


def _dumps(value: Any, what: str) -> str:
    try:
        return json.dumps(value, allow_nan=False, sort_keys=True)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{what} must be JSON-serialisable with finite numbers: {e}") from None


def _uri(path: Path, mode: str, *extra: str) -> str:
    # A URI takes the path's bytes (%-encoded), so names that are not UTF-8 work too.
    return f"file:{quote(os.fsencode(path))}?" + "&".join((f"mode={mode}", *extra))


class StudyStore:
    """A study file: its configuration and the trials recorded so far.

    Use :meth:`create` or :meth:`open`, not the constructor. A store is a context manager.

    Attributes:
        path: The study file, as given.
        outline: The :class:`~roial_torch.studies.config.StudyOutline` of its configuration.
        writable: Whether this store holds the writer lock.
    """

    def __init__(
        self, path: Path, real: Path, conn: sqlite3.Connection, config_data: Mapping[str, Any],
        outline: StudyOutline, lock: DatabaseLock | None,
    ) -> None:
        self.path = path
        self._real = real
        self._config_data = config_data
        self.outline = outline
        self._rows = RowDecoder(path, outline)
        self._config: StudyConfig | None = None
        self._conn: sqlite3.Connection | None = conn
        self._lock = lock
        self.writable = lock is not None

    # -- opening -----------------------------------------------------------------------
    @classmethod
    def create(cls, path: str | os.PathLike, config: StudyConfig) -> StudyStore:
        """Create a new study file (never overwrites) and open it writable.

        The file is built under an exclusive temporary name and linked into place atomically,
        so a crash during creation leaves no half-made study at ``path``; what it leaves
        beside it is removed by the next creation of ``path``.

        A configuration with a population (``[population]``) must have it fitted
        (:func:`~roial_torch.population.studies.prepare_study_config`): the study stores the
        fitted population with its configuration, so it never needs the earlier files again.

        Raises:
            FileExistsError: if ``path`` exists (even as a dangling symlink).
            StudyConfigError: for a configuration whose population is not fitted.
        """
        if not isinstance(config, StudyConfig):
            raise TypeError(f"config must be a StudyConfig, got {type(config).__name__}.")
        if config.population is not None and config.population.fitted is None:
            raise StudyConfigError(
                "the population of the earlier studies is not fitted yet: roial init fits it (from Python: "
                "roial_torch.population.studies.prepare_study_config(config)), so that the study stores it",
                key="population")
        path = Path(path)
        if os.path.lexists(path):
            raise FileExistsError(f"{path}: a file already exists there; refusing to overwrite it.")
        if not have_flock():  # pragma: no cover
            raise StudyFileError(path, "cannot be created on this platform: the writer lock needs fcntl.flock")
        real = resolve(path.parent) / path.name
        remove_stale_creations(real.parent, real.name)
        fd, tmp = exclusive_temp(real.parent, f".{real.name}.creating-")
        try:
            lock = DatabaseLock(tmp, fd)  # held by the new file from its first byte
        except BaseException:
            unlink_with_siblings(tmp)
            raise
        try:
            from roial_torch import __version__

            conn = sqlite3.connect(_uri(tmp, "rw"), uri=True, isolation_level=None)
            try:
                conn.execute("PRAGMA synchronous = FULL")
                conn.executescript(SCHEMA)
                conn.execute("BEGIN IMMEDIATE")
                conn.executemany(
                    "INSERT INTO meta (key, value) VALUES (?, ?)",
                    [
                        ("format", FORMAT_MARKER),
                        ("schema_version", str(SCHEMA_VERSION)),
                        ("created_at", _now()),
                        ("library_version", __version__),
                    ],
                )
                conn.execute("INSERT INTO config (id, json) VALUES (1, ?)", (json.dumps(config.to_dict()),))
                conn.execute("COMMIT")
                conn.execute("PRAGMA journal_mode = WAL")
            finally:
                conn.close()
            place(tmp, real, overwrite=False)
            lock.path = real
        except sqlite3.Error as e:
            lock.release()
            raise write_error(path, e) from None
        except BaseException:
            lock.release()
            raise
        finally:
            unlink_with_siblings(tmp)
        fsync_dir(real.parent)
        try:
            return cls._connect(path, real, lock)
        except BaseException:
            lock.release()
            raise

    @classmethod
    def open(cls, path: str | os.PathLike, *, writable: bool = True) -> StudyStore:
        """Open an existing study.

        Args:
            path: The study file (a symlink to it is resolved).
            writable: Take the writer lock (default). ``False`` opens read-only, without lock.

        Raises:
            FileNotFoundError: if there is no file at ``path``.
            StudyFileError: if it is not a (readable, undamaged) study file.
            StudyWriteError: if ``writable`` and the file cannot be written (read-only).
            StudyLockedError: if ``writable`` and another writer holds the study.
        """
        path = Path(path)
        real = resolve(path)
        try:
            st = os.lstat(real)
        except FileNotFoundError:
            raise FileNotFoundError(f"{path}: no study file there.") from None
        except OSError as e:
            raise StudyFileError(path, f"cannot be read: {e.strerror}") from None
        single_name(path, st)
        read_header(real)  # before anything else touches the file
        if not writable:
            return cls._connect(path, real, None)
        lock = DatabaseLock.open(real, path)
        try:
            read_header(real, lock.fd)  # the very file that is locked
            single_name(path, os.fstat(lock.fd))
            return cls._connect(path, real, lock)
        except BaseException:
            lock.release()
            raise

    @classmethod
    def _connect(cls, path: Path, real: Path, lock: DatabaseLock | None) -> StudyStore:
        conn = None
        try:
            if lock is not None:
                conn = sqlite3.connect(_uri(real, "rw"), uri=True, isolation_level=None)
            else:
                conn = _connect_read_only(path, real)
            conn.execute("PRAGMA busy_timeout = 5000")
            conn.execute("PRAGMA synchronous = FULL")
            data, outline = verify(path, conn)
            store = cls(path, real, conn, data, outline, lock)
            store._check_rows()
            if lock is not None:
                lock.check(path)  # SQLite opened the file that is locked
                conn.execute("PRAGMA journal_mode = WAL")  # only now that it is known to be a study
                store.config  # the writer needs it: fail now, not at the first answer
        except sqlite3.Error as e:
            if conn is not None:
                conn.close()
            code = sqlite_code(e)
            if lock is not None and (code in (SQLITE_READONLY, SQLITE_CANTOPEN, SQLITE_FULL)
                                     or (code == SQLITE_IOERR and disk_full(real))):
                raise write_error(path, e) from None
            raise StudyFileError(path, f"cannot be read as a study file (damaged or not a study): {e}") from None
        except BaseException:
            if conn is not None:
                conn.close()
            raise
        return store

    def close(self) -> None:
        """Close the database and release the writer lock (idempotent)."""
        if self._conn is not None:
            self._conn.close()
            self._conn = None
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` was called."""
        return self._conn is None

    def __enter__(self) -> StudyStore:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __del__(self) -> None:  # last resort; call close()
        try:
            self.close()
        except Exception:
            pass

    def __repr__(self) -> str:
        state = "closed" if self.closed else ("writable" if self.writable else "read-only")
        return f"StudyStore({os.fspath(self.path)!r}, {state})"

    @property
    def config(self) -> StudyConfig:
        """The study's :class:`~roial_torch.studies.StudyConfig` (built on first use; imports torch)."""
        if self._config is None:
            try:
                self._config = StudyConfig.from_dict(self._config_data)
            except (ValueError, TypeError, StudyConfigError) as e:
                raise StudyFileError(self.path, f"has an invalid stored configuration: {e}") from None
        return self._config

    @property
    def config_dict(self) -> dict[str, Any]:
        """The stored configuration, as :meth:`StudyConfig.to_dict` wrote it (no torch needed)."""
        return json.loads(json.dumps(self._config_data))

    # -- internals ---------------------------------------------------------------------
    @property
    def conn(self) -> sqlite3.Connection:
        if self._conn is None:
            raise StudyFileError(self.path, "the store is closed")
        return self._conn

    def _require_writable(self) -> None:
        self.conn
        if not self.writable:
            raise StudyFileError(self.path, "is open read-only; open it with writable=True to record trials")

    def _write(self, body: Callable[[sqlite3.Connection], Any]) -> Any:
        """Run ``body(conn)`` in one committed transaction; a failure records nothing of it.

        Raises:
            StudyWriteError: naming the cause (disk full, read-only, locked, moved file).
        """
        self._require_writable()
        self._lock.check(self.path)
        c = self.conn
        try:
            c.execute("BEGIN IMMEDIATE")
            out = body(c)
            c.execute("COMMIT")
        except BaseException as err:
            # A failed COMMIT may have rolled back already; a second ROLLBACK would only
            # replace the real cause ("disk full") by "no transaction is active".
            if c.in_transaction:
                try:
                    c.execute("ROLLBACK")
                except sqlite3.Error:
                    pass  # the connection is unusable either way; err says why
            if isinstance(err, sqlite3.Error):
                raise write_error(self.path, err) from None
            raise
        try:
            c.execute("PRAGMA wal_checkpoint(PASSIVE)")
        except sqlite3.Error:
            pass  # the commit is durable in the log; the next checkpoint copies it
        return out

    def _check_action(self, action: Any, what: str = "action") -> tuple[float, ...]:
        import torch

        space = self.config.space
        try:
            x = torch.as_tensor(action, dtype=torch.float64)
        except (TypeError, ValueError, RuntimeError) as e:
            raise ValueError(f"{what} must be a list of {space.dim} numbers ({', '.join(space.names)}): {e}") from None
        if x.shape != (space.dim,):
            raise ValueError(
                f"{what} must have {space.dim} values ({', '.join(space.names)}), got shape {tuple(x.shape)}."
            )
        if not bool(torch.isfinite(x).all()):
            raise ValueError(f"{what} must be finite, got {x.tolist()}.")
        if space.is_finite:
            i = space.index(x)  # raises a ValueError naming the offending values
            x = space.candidates_at(torch.tensor([i]))[0]  # the canonical value, not a float-noise variant
        elif not space.contains(x):
            lo, hi = space.bounds
            raise ValueError(
                f"{what} ({space.format(x)}) is outside the space "
                f"[{', '.join(f'{a:g}..{b:g}' for a, b in zip(lo.tolist(), hi.tolist()))}]."
            )
        return tuple(float(v) for v in x.tolist())

    def _answer(self, label: Any, preference: Any) -> Answer:
        names = self.outline.category_names
        return parse_answer(label, preference, num_categories=len(names), category_names=names)

    # -- decoding (schema.RowDecoder checks every row: a damaged one is one clear error) --
    def _check_rows(self) -> None:
        """Decode every row once, so that a damaged study is refused when it is opened."""
        n, lo, hi = self.conn.execute("SELECT COUNT(*), MIN(idx), MAX(idx) FROM trials").fetchone()
        if n and (lo != 0 or hi != n - 1):
            have = {r[0] for r in self.conn.execute("SELECT idx FROM trials")}
            missing = sorted(set(range(hi + 1)) - have)[:5]
            raise self._rows.damaged("the trials table", f"does not number its trials 0..{n - 1} (missing {missing})")
        self.trials()
        self.suggestions()
        self.events()

    # -- trials ------------------------------------------------------------------------
    def _read(self, sql: str, args: tuple = ()) -> list[tuple]:
        try:
            return self.conn.execute(sql, args).fetchall()
        except sqlite3.DatabaseError as e:
            raise StudyFileError(self.path, f"cannot be read (damaged file?): {e}") from None

    @property
    def num_trials(self) -> int:
        """Number of recorded trials."""
        return int(self._read("SELECT COUNT(*) FROM trials")[0][0])

    def trials(self, *, phase: str | None = None) -> list[Trial]:
        """The recorded trials in order, optionally only those of one ``phase``."""
        if phase is not None and phase not in PHASES:
            raise ValueError(f"phase must be one of {PHASES}, got {phase!r}.")
        if phase is None:
            rows = self._read(TRIAL_COLUMNS + " ORDER BY idx")
        else:
            rows = self._read(TRIAL_COLUMNS + " WHERE phase = ? ORDER BY idx", (phase,))
        return [self._rows.trial(r) for r in rows]

    def trial(self, index: int) -> Trial:
        """Trial number ``index`` (from 0)."""
        rows = self._read(TRIAL_COLUMNS + " WHERE idx = ?", (index,))
        if not rows:
            raise IndexError(f"no trial {index}: the study has {self.num_trials} trials.")
        return self._rows.trial(rows[0])

    def actions(self):
        """Actions of all trials, ``n x d`` float64 tensor in user units."""
        import torch

        t = self.trials()
        return torch.tensor([tr.action for tr in t], dtype=torch.float64).reshape(len(t), self.outline.dim)

    def append_trial(
        self,
        action: Any,
        *,
        label: int | str | Answer | None = None,
        preference: str | None = None,
        phase: str | None = None,
        suggestion: Suggestion | Mapping[str, Any] | None = None,
        timestamp: str | None = None,
        index: int | None = None,
    ) -> Trial:
        """Validate and durably record the next trial; it is committed when this returns.

        Args:
            action: The action tried, ``d`` values in user units. In a finite space it must
                match a candidate (tolerance 1e-6 of each range) and the candidate is stored.
            label: Ordinal label ``0..r-1``, a category name, or ``None`` (declined); or the
                whole answer, an :class:`~roial_torch.vocabulary.Answer` (then no
                ``preference`` beside it), taken as it is parsed.
            preference: ``"better"`` / ``"worse"``: this action compared with the previous
                trial's; ``None`` when declined, and always for the first trial and for an
                action that repeats the previous one
                (:func:`~roial_torch.vocabulary.check_trial_answer`, which an answer already
                checked for this trial skips).
            phase: ``"training"`` or ``"validation"``; default from the trial count and
                ``config.training_trials``. A training trial cannot follow a validation one
                (:func:`~roial_torch.vocabulary.check_trial_phase`).
            suggestion: The :class:`~roial_torch.vocabulary.Suggestion` that proposed the action
                (its metadata is stored), or JSON-serialisable metadata.
            timestamp: UTC ISO time; default now.
            index: The trial number the answer is for, if the caller knows it: the write is
                refused (nothing recorded) unless it is the next one.

        Returns:
            The recorded :class:`Trial`.

        Raises:
            ValueError: naming the invalid argument; nothing is recorded.
            StudyWriteError: if the write fails (its cause named); nothing is recorded.
        """
        self._require_writable()
        n = self.num_trials
        if index is not None and index != n:
            raise StudyWriteError(
                self.path, f"cannot record trial {index}: the study has {n} trials (another program wrote to it?)",
                cause="error", remedy="stop and resume the study",
            )
        x = self._check_action(action)
        previous = None if n == 0 else self.trial(n - 1)
        answer = check_trial_answer(self._answer(label, preference), n, x, None if previous is None else previous.action)
        y, pref = answer.label, answer.preference
        phase = check_trial_phase(
            self.outline.phase_of(n) if phase is None else phase, n, None if previous is None else previous.phase
        )
        if isinstance(suggestion, Suggestion):
            suggestion = suggestion.to_metadata()
        if suggestion is not None and not isinstance(suggestion, Mapping):
            raise ValueError(f"suggestion must be a Suggestion, a mapping (dict) or None, got {type(suggestion).__name__}.")
        meta = None if suggestion is None else _dumps(dict(suggestion), "suggestion")
        ts = timestamp if timestamp is not None else _now()

        def insert(c: sqlite3.Connection) -> None:
            now = c.execute("SELECT COUNT(*) FROM trials").fetchone()[0]
            if now != n:  # only another connection could have written meanwhile
                raise StudyWriteError(self.path, f"cannot record trial {n}: the study now has {now} trials",
                                      cause="error", remedy="stop and resume the study")
            c.execute(
                "INSERT INTO trials (idx, phase, action, label, preference, timestamp, suggestion) "
                "VALUES (?, ?, ?, ?, ?, ?, ?)",
                (n, phase, json.dumps(list(x)), y, pref, ts, meta),
            )

        self._write(insert)
        return self.trial(n)

    def amend_trial(self, index: int, *, label: Any = _UNSET, preference: Any = _UNSET, reason: str) -> Trial:
        """Correct a recorded answer (e.g. a typo); the old values are kept in the event log.

        Args:
            index: The trial to correct.
            label: New label (int, category name or ``None``), if given; or a whole new
                :class:`~roial_torch.vocabulary.Answer` (then no ``preference`` beside it).
            preference: New preference (``"better"``, ``"worse"`` or ``None``), if given.
            reason: Why, stored with the amendment (required, non-empty).
        """
        self._require_writable()
        if not isinstance(reason, str) or not reason.strip():
            raise ValueError("amend_trial needs a non-empty reason.")
        old = self.trial(index)
        if isinstance(label, Answer):
            if preference is not _UNSET:
                raise ValueError("amend_trial takes an Answer as label with no preference beside it.")
            answer = self._answer(label, None)
        else:
            answer = self._answer(old.label if label is _UNSET else label,
                                  old.preference if preference is _UNSET else preference)
        if isinstance(label, Answer) or preference is not _UNSET:
            previous = None if index == 0 else self.trial(index - 1).action
            answer = check_trial_answer(answer, index, old.action, previous)
        new_label, new_pref = answer.label, answer.preference
        data = _dumps(
            {
                "trial": index,
                "old": {"label": old.label, "preference": old.preference},
                "new": {"label": new_label, "preference": new_pref},
                "reason": reason,
            },
            "data",
        )

        def update(c: sqlite3.Connection) -> None:
            c.execute("UPDATE trials SET label = ?, preference = ? WHERE idx = ?", (new_label, new_pref, index))
            c.execute("INSERT INTO events (timestamp, kind, data) VALUES (?, ?, ?)", (_now(), "amend", data))

        self._write(update)
        return self.trial(index)

    # -- suggestions and events ----------------------------------------------------------
    def record_suggestion(self, suggestion: Suggestion) -> Suggestion:
        """Durably record the suggestion for the next trial (index ``num_trials``).

        A resumed run can compare its own next suggestion with :meth:`pending_suggestion`.

        Returns:
            The suggestion as stored (canonical action, the recording time).

        Raises:
            ValueError: if it is not for the next trial or its action is not in the space.
            StudyWriteError: if the write fails (its cause named).
        """
        self._require_writable()
        if not isinstance(suggestion, Suggestion):
            raise TypeError(f"record_suggestion takes a Suggestion, got {type(suggestion).__name__}.")
        index = self.num_trials
        if suggestion.trial_index != index:
            raise ValueError(f"the suggestion is for trial {suggestion.trial_index}, but the next trial is {index}.")
        x = self._check_action(suggestion.action, "suggested action")
        meta = _dumps(suggestion.to_metadata(), "suggestion metadata")
        ts = _now()
        self._write(
            lambda c: c.execute(
                "INSERT INTO suggestions (trial_index, action, metadata, timestamp) VALUES (?, ?, ?, ?)",
                (index, json.dumps(list(x)), meta, ts),
            )
        )
        return Suggestion.from_metadata(index, x, json.loads(meta), phase=self.outline.phase_of(index), timestamp=ts)

    def check_suggestion(self, suggestion: Suggestion) -> None:
        """Raise :class:`StudyFileError` unless a stored suggestion's action is one of the space's."""
        try:
            self._check_action(suggestion.action, "its action")
        except ValueError as e:
            what = f"the suggestion for trial {suggestion.trial_index}"
            raise self._rows.damaged(what, f"cannot be shown: {e}") from None

    def suggestions(self) -> list[Suggestion]:
        """All recorded suggestions, oldest first."""
        return [self._rows.suggestion(r) for r in self._read(SUGGESTION_COLUMNS + " ORDER BY id")]

    def pending_suggestion(self) -> Suggestion | None:
        """The latest suggestion for the next, not yet recorded, trial (or ``None``)."""
        rows = self._read(SUGGESTION_COLUMNS + " WHERE trial_index = ? ORDER BY id DESC LIMIT 1",
                          (self.num_trials,))
        return self._rows.suggestion(rows[0]) if rows else None

    def log_event(self, kind: str, data: Any = None) -> None:
        """Durably record a free-form event (``kind``: a short non-empty string)."""
        self._require_writable()
        if not isinstance(kind, str) or not kind.strip():
            raise ValueError(f"event kind must be a non-empty string, got {kind!r}.")
        payload = None if data is None else _dumps(data, "event data")
        self._write(
            lambda c: c.execute("INSERT INTO events (timestamp, kind, data) VALUES (?, ?, ?)", (_now(), kind, payload))
        )

    def events(self, kind: str | None = None) -> list[dict[str, Any]]:
        """Recorded events (``id``, ``timestamp``, ``kind``, ``data``), optionally of one kind."""
        sql, args = "SELECT id, timestamp, kind, data FROM events", ()
        if kind is not None:
            sql, args = sql + " WHERE kind = ?", (kind,)
        return [
            {"id": i, "timestamp": ts, "kind": k, "data": self._rows.json(d, f"the data of event {i}")}
            for i, ts, k, d in self._read(sql + " ORDER BY id", args)
        ]

    # -- export ------------------------------------------------------------------------
    def _export_target(self, path: str | os.PathLike, overwrite: bool) -> Path:
        p = Path(path)
        study = self._real
        protected = {study, *(Path(f"{study}{s}") for s in (*SIBLINGS, ".lock"))}
        if resolve(p) in protected:
            raise ValueError(f"{p}: refusing to export over the study file itself.")
        if os.path.lexists(p) and not overwrite:
            raise FileExistsError(f"{p}: a file already exists there; pass overwrite=True to replace it.")
        return p

    def export_csv(self, path: str | os.PathLike, *, overwrite: bool = False) -> Path:
        """Write the trials as CSV (:func:`~roial_torch.studies.export.write_csv` lists the columns).

        The file appears complete or not at all; the study file itself is never a target.
        """
        p = self._export_target(path, overwrite)
        return write_csv(p, self.outline, self.trials(), overwrite=overwrite)

    def export_json(self, path: str | os.PathLike, *, overwrite: bool = False) -> Path:
        """Write the configuration and the trials as JSON (the layout:
        :func:`~roial_torch.studies.export.write_json`).

        The file appears complete or not at all; the study file itself is never a target.
        """
        p = self._export_target(path, overwrite)
        return write_json(p, self.outline, self.config_dict, self.trials(), overwrite=overwrite)


def _connect_read_only(path: Path, real: Path) -> sqlite3.Connection:
    """A read-only connection; a cleanly closed study in a read-only folder is read as immutable.

    SQLite reads a write-ahead-log database through a shared-memory file ``-shm`` that it
    creates beside it, which a read-only folder forbids. When there is no ``-wal`` file, every
    trial is in the database file and no writer can be running there (it could not create its
    log), so the file is opened with ``immutable=1``, which needs neither.
    """
    conn = sqlite3.connect(_uri(real, "ro"), uri=True, isolation_level=None)
    try:
        conn.execute("SELECT COUNT(*) FROM sqlite_master").fetchone()
        return conn
    except sqlite3.OperationalError as e:
        conn.close()
        code = sqlite_code(e)
        if code not in (SQLITE_CANTOPEN, SQLITE_READONLY, SQLITE_IOERR):
            raise
        if os.path.lexists(f"{real}-wal"):
            raise StudyFileError(
                path,
                f"cannot be read here: it has an unmerged write-ahead log ({real.name}-wal) and its folder is not "
                "writable; copy the study together with its -wal file to a writable folder and read it there",
            ) from None
    return sqlite3.connect(_uri(real, "ro", "immutable=1"), uri=True, isolation_level=None)
