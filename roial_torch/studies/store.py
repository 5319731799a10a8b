r"""The durable record of a study: one SQLite file per participant session.

Every answer is committed (``synchronous=FULL``, write-ahead log) before
:meth:`StudyStore.append_trial` returns, so a crash, a power cut or a killed process never
loses an answer that was acknowledged. One process at a time may write a study: opening it
writable takes an exclusive OS lock (``fcntl.flock`` on the sidecar file ``PATH.lock``), held
until :meth:`StudyStore.close` and released by the kernel when the process dies, even by
``SIGKILL``; a second writer gets :class:`StudyLockedError`. Read-only opens take no lock and
can watch a running study.

Schema (``PRAGMA application_id = 0x524F4941`` ("ROIA"), ``PRAGMA user_version = 1``)::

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
                                                -- free-form log (amendments, notes, refits)

Anything that is not such a file (another SQLite database, a text file, a damaged or
truncated study) raises :class:`StudyFileError` with a message saying so.

Example:
    >>> store = StudyStore.create("p01.roial", config)          # doctest: +SKIP
    >>> store.append_trial([0.12, 1.0, 7.5, 12.5], label=2)     # doctest: +SKIP
    >>> store.append_trial([0.13, 1.0, 7.5, 12.5], label="good", preference="better")  # doctest: +SKIP
    >>> store.close()                                           # doctest: +SKIP
"""

from __future__ import annotations

import csv
import json
import os
import sqlite3
from collections.abc import Mapping, Sequence
from datetime import datetime, timezone
from pathlib import Path
from typing import Any
from urllib.parse import quote

import torch

from roial_torch.studies.config import StudyConfig, StudyConfigError
from roial_torch.vocabulary import PHASES, Suggestion, Trial, parse_label, parse_preference

try:
    import fcntl
except ImportError:  # pragma: no cover - Windows: writable opens are refused (see _Lock)
    fcntl = None

__all__ = ["StudyFileError", "StudyLockedError", "StudyStore"]

FORMAT_MARKER = "roial_torch.study"
SCHEMA_VERSION = 1
APPLICATION_ID = 0x524F4941
_SQLITE_MAGIC = b"SQLite format 3\x00"
_UNSET: Any = object()

_SCHEMA = f"""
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


class StudyFileError(Exception):
    """The file is not a usable study (not SQLite, foreign, damaged, newer schema, read-only)."""

    def __init__(self, path: str | os.PathLike, problem: str) -> None:
        self.path = os.fspath(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


class StudyLockedError(StudyFileError):
    """Another process (or another store in this process) has the study open for writing."""


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds")


def _dumps(value: Any, what: str) -> str:
    try:
        return json.dumps(value, allow_nan=False, sort_keys=True)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{what} must be JSON-serialisable with finite numbers: {e}") from None


class _Lock:
    """Exclusive ``flock`` on ``PATH.lock``, released by the kernel when the process dies."""

    def __init__(self, study_path: Path) -> None:
        self.path = Path(f"{study_path}.lock")
        self.fd: int | None = None
        if fcntl is None:  # pragma: no cover - platforms without flock (Windows)
            # Refuse rather than write without a lock: two writers could interleave trials.
            raise StudyFileError(
                study_path,
                "cannot be opened for writing on this platform: the exclusive writer lock needs "
                "fcntl.flock (POSIX); open it with writable=False to read it",
            )
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            try:
                holder = os.pread(fd, 200, 0).decode(errors="replace").strip()
            except OSError:
                holder = ""
            os.close(fd)
            who = f" ({holder})" if holder else ""
            raise StudyLockedError(
                study_path,
                f"is already open for writing by another process or store{who}; close it there "
                "first, or open it with writable=False to read it",
            ) from None
        except OSError:
            os.close(fd)
            raise
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()}".encode(), 0)
        self.fd = fd

    def release(self) -> None:
        if self.fd is not None:
            try:
                os.ftruncate(self.fd, 0)
                fcntl.flock(self.fd, fcntl.LOCK_UN)
            finally:
                os.close(self.fd)
                self.fd = None


class StudyStore:
    """A study file: its configuration and the trials recorded so far.

    Use :meth:`create` or :meth:`open`, not the constructor. A store is a context manager.

    Attributes:
        path: The study file.
        config: Its :class:`StudyConfig`.
        writable: Whether this store holds the writer lock.
    """

    def __init__(self, path: Path, conn: sqlite3.Connection, config: StudyConfig, lock: _Lock | None) -> None:
        self.path = path
        self.config = config
        self._conn: sqlite3.Connection | None = conn
        self._lock = lock
        self.writable = lock is not None

    # -- opening -----------------------------------------------------------------------
    @classmethod
    def create(cls, path: str | os.PathLike, config: StudyConfig) -> StudyStore:
        """Create a new study file (never overwrites) and open it writable.

        The file is built under a temporary name and linked into place atomically, so a
        crash during creation leaves no half-made study at ``path``.

        Raises:
            FileExistsError: if ``path`` exists.
        """
        if not isinstance(config, StudyConfig):
            raise TypeError(f"config must be a StudyConfig, got {type(config).__name__}.")
        path = Path(path)
        if path.exists():
            raise FileExistsError(f"{path}: a file already exists there; refusing to overwrite it.")
        lock = _Lock(path)
        tmp = path.with_name(f".{path.name}.creating-{os.getpid()}")
        try:
            if path.exists():
                raise FileExistsError(f"{path}: a file already exists there; refusing to overwrite it.")
            for p in (tmp, Path(f"{tmp}-wal"), Path(f"{tmp}-shm"), Path(f"{tmp}-journal")):
                p.unlink(missing_ok=True)
            conn = sqlite3.connect(tmp, isolation_level=None)
            try:
                conn.execute("PRAGMA synchronous = FULL")
                conn.executescript(_SCHEMA)
                conn.execute("BEGIN IMMEDIATE")
                from roial_torch import __version__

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
            try:
                os.link(tmp, path)
            except FileExistsError:
                raise FileExistsError(f"{path}: a file already exists there; refusing to overwrite it.") from None
            except OSError:  # filesystems without hard links
                if path.exists():
                    raise FileExistsError(f"{path}: a file already exists there; refusing to overwrite it.") from None
                os.replace(tmp, path)
            _fsync_dir(path.parent)
        except BaseException:
            lock.release()
            raise
        finally:
            tmp.unlink(missing_ok=True)
        try:
            return cls._connect(path, lock)
        except BaseException:
            lock.release()
            raise

    @classmethod
    def open(cls, path: str | os.PathLike, *, writable: bool = True) -> StudyStore:
        """Open an existing study.

        Args:
            path: The study file.
            writable: Take the writer lock (default). ``False`` opens read-only, without lock.

        Raises:
            FileNotFoundError: if there is no file at ``path``.
            StudyFileError: if it is not a (readable, undamaged) study file.
            StudyLockedError: if ``writable`` and another writer holds the study.
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no study file there.")
        _check_header(path)
        lock = _Lock(path) if writable else None
        try:
            return cls._connect(path, lock)
        except BaseException:
            if lock is not None:
                lock.release()
            raise

    @classmethod
    def _connect(cls, path: Path, lock: _Lock | None) -> StudyStore:
        _check_header(path)
        conn = None
        try:
            if lock is not None:
                conn = sqlite3.connect(path, isolation_level=None)
            else:
                conn = sqlite3.connect(f"file:{quote(os.fspath(path.resolve()))}?mode=ro", uri=True, isolation_level=None)
            conn.execute("PRAGMA busy_timeout = 5000")
            conn.execute("PRAGMA synchronous = FULL")
            if lock is not None:
                conn.execute("PRAGMA journal_mode = WAL")
            config = _verify(path, conn)
        except sqlite3.DatabaseError as e:
            if conn is not None:
                conn.close()
            raise StudyFileError(path, f"cannot be read as a study file (damaged or not a study): {e}") from None
        except BaseException:
            if conn is not None:
                conn.close()
            raise
        return cls(path, conn, config, lock)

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

    def _write(self, statements: Sequence[tuple[str, tuple]]) -> None:
        c = self.conn
        c.execute("BEGIN IMMEDIATE")
        try:
            for sql, args in statements:
                c.execute(sql, args)
            c.execute("COMMIT")
        except BaseException:
            c.execute("ROLLBACK")
            raise

    def _check_action(self, action: Any, what: str = "action") -> tuple[float, ...]:
        space = self.config.space
        try:
            x = torch.as_tensor(action, dtype=torch.float64)
        except (TypeError, ValueError) as e:
            raise ValueError(f"{what} must be a list of {space.dim} numbers ({', '.join(space.names)}): {e}") from None
        if x.shape != (space.dim,):
            raise ValueError(
                f"{what} must have {space.dim} values ({', '.join(space.names)}), got shape {tuple(x.shape)}."
            )
        if not bool(torch.isfinite(x).all()):
            raise ValueError(f"{what} must be finite, got {x.tolist()}.")
        if space.is_finite:
            i = space.index(x)  # raises a ValueError naming the offending values
            x = space.candidates()[i]  # store the canonical value, not a float-noise variant
        elif not space.contains(x):
            lo, hi = space.bounds
            raise ValueError(
                f"{what} ({space.format(x)}) is outside the space "
                f"[{', '.join(f'{a:g}..{b:g}' for a, b in zip(lo.tolist(), hi.tolist()))}]."
            )
        return tuple(float(v) for v in x.tolist())

    def _check_label(self, label: Any) -> int | None:
        names = self.config.category_names
        return parse_label(label, num_categories=len(names), category_names=names)

    @staticmethod
    def _check_preference(preference: Any, index: int) -> str | None:
        pref = parse_preference(preference)
        if pref is not None and index == 0:
            raise ValueError("the first trial has no previous action: its preference must be None.")
        return pref

    def _row_to_trial(self, row: tuple) -> Trial:
        idx, phase, action, label, preference, timestamp, suggestion = row
        try:
            act = tuple(float(v) for v in json.loads(action))
            meta = json.loads(suggestion) if suggestion is not None else None
        except (ValueError, TypeError) as e:
            raise StudyFileError(self.path, f"trial {idx} is damaged: {e}") from None
        names = self.config.category_names
        if label is not None and not (isinstance(label, int) and 0 <= label < len(names)):
            raise StudyFileError(self.path, f"trial {idx} has an invalid label {label!r}")
        return Trial(
            index=idx,
            phase=phase,
            action=act,
            label=label,
            preference=preference,
            label_name=None if label is None else names[label],
            timestamp=timestamp,
            suggestion=meta,
        )

    # -- trials ------------------------------------------------------------------------
    @property
    def num_trials(self) -> int:
        """Number of recorded trials."""
        return int(self.conn.execute("SELECT COUNT(*) FROM trials").fetchone()[0])

    def trials(self, *, phase: str | None = None) -> list[Trial]:
        """The recorded trials in order, optionally only those of one ``phase``."""
        if phase is not None and phase not in PHASES:
            raise ValueError(f"phase must be one of {PHASES}, got {phase!r}.")
        sql = "SELECT idx, phase, action, label, preference, timestamp, suggestion FROM trials"
        args: tuple = ()
        if phase is not None:
            sql += " WHERE phase = ?"
            args = (phase,)
        try:
            rows = self.conn.execute(sql + " ORDER BY idx", args).fetchall()
        except sqlite3.DatabaseError as e:
            raise StudyFileError(self.path, f"cannot read the trials (damaged file?): {e}") from None
        return [self._row_to_trial(r) for r in rows]

    def trial(self, index: int) -> Trial:
        """Trial number ``index`` (from 0)."""
        row = self.conn.execute(
            "SELECT idx, phase, action, label, preference, timestamp, suggestion FROM trials WHERE idx = ?", (index,)
        ).fetchone()
        if row is None:
            raise IndexError(f"no trial {index}: the study has {self.num_trials} trials.")
        return self._row_to_trial(row)

    def actions(self) -> torch.Tensor:
        """Actions of all trials, ``n x d`` float64 in user units."""
        t = self.trials()
        return torch.tensor([tr.action for tr in t], dtype=torch.float64).reshape(len(t), self.config.space.dim)

    def append_trial(
        self,
        action: Any,
        *,
        label: int | str | None = None,
        preference: str | None = None,
        phase: str | None = None,
        suggestion: Suggestion | Mapping[str, Any] | None = None,
        timestamp: str | None = None,
    ) -> Trial:
        """Validate and durably record the next trial; it is committed when this returns.

        Args:
            action: The action tried, ``d`` values in user units. In a finite space it must
                match a candidate (tolerance 1e-6 of each range) and the candidate is stored.
            label: Ordinal label ``0..r-1``, a category name, or ``None`` (declined).
            preference: ``"better"`` / ``"worse"``: this action compared with the previous
                trial's; ``None`` when declined (and always for the first trial).
            phase: ``"training"`` or ``"validation"``; default from the trial count and
                ``config.training_trials``. A training trial cannot follow a validation one.
            suggestion: The :class:`~roial_torch.vocabulary.Suggestion` that proposed the action
                (its metadata is stored), or JSON-serialisable metadata.
            timestamp: UTC ISO time; default now.

        Returns:
            The recorded :class:`Trial`.

        Raises:
            ValueError: naming the invalid argument; nothing is recorded.
        """
        self._require_writable()
        index = self.num_trials
        x = self._check_action(action)
        y = self._check_label(label)
        pref = self._check_preference(preference, index)
        if phase is None:
            phase = self.config.phase_of(index)
        if phase not in PHASES:
            raise ValueError(f"phase must be 'training' or 'validation', got {phase!r}.")
        if phase == "training" and index > 0:
            last = self.conn.execute("SELECT phase FROM trials ORDER BY idx DESC LIMIT 1").fetchone()[0]
            if last == "validation":
                raise ValueError(f"trial {index}: a training trial cannot follow a validation trial.")
        if isinstance(suggestion, Suggestion):
            suggestion = suggestion.to_metadata()
        if suggestion is not None and not isinstance(suggestion, Mapping):
            raise ValueError(f"suggestion must be a Suggestion, a mapping (dict) or None, got {type(suggestion).__name__}.")
        meta = None if suggestion is None else _dumps(dict(suggestion), "suggestion")
        ts = timestamp if timestamp is not None else _now()
        self._write(
            [
                (
                    "INSERT INTO trials (idx, phase, action, label, preference, timestamp, suggestion) "
                    "VALUES (?, ?, ?, ?, ?, ?, ?)",
                    (index, phase, json.dumps(list(x)), y, pref, ts, meta),
                )
            ]
        )
        return self.trial(index)

    def amend_trial(self, index: int, *, label: Any = _UNSET, preference: Any = _UNSET, reason: str) -> Trial:
        """Correct a recorded answer (e.g. a typo); the old values are kept in the event log.

        Args:
            index: The trial to correct.
            label: New label (int, category name or ``None``), if given.
            preference: New preference (``"better"``, ``"worse"`` or ``None``), if given.
            reason: Why, stored with the amendment (required, non-empty).
        """
        self._require_writable()
        if not isinstance(reason, str) or not reason.strip():
            raise ValueError("amend_trial needs a non-empty reason.")
        old = self.trial(index)
        new_label = old.label if label is _UNSET else self._check_label(label)
        new_pref = old.preference if preference is _UNSET else self._check_preference(preference, index)
        data = {
            "trial": index,
            "old": {"label": old.label, "preference": old.preference},
            "new": {"label": new_label, "preference": new_pref},
            "reason": reason,
        }
        self._write(
            [
                ("UPDATE trials SET label = ?, preference = ? WHERE idx = ?", (new_label, new_pref, index)),
                ("INSERT INTO events (timestamp, kind, data) VALUES (?, ?, ?)", (_now(), "amend", _dumps(data, "data"))),
            ]
        )
        return self.trial(index)

    # -- suggestions and events ----------------------------------------------------------
    def record_suggestion(self, suggestion: Suggestion) -> Suggestion:
        """Durably record the suggestion for the next trial (index ``num_trials``).

        A resumed run can compare its own next suggestion with :meth:`pending_suggestion`.

        Returns:
            The suggestion as stored (canonical action, the recording time).

        Raises:
            ValueError: if it is not for the next trial or its action is not in the space.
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
            [
                (
                    "INSERT INTO suggestions (trial_index, action, metadata, timestamp) VALUES (?, ?, ?, ?)",
                    (index, json.dumps(list(x)), meta, ts),
                )
            ]
        )
        return self._to_suggestion(index, x, json.loads(meta), ts)

    def _to_suggestion(self, index: int, action: Any, meta: Any, timestamp: str) -> Suggestion:
        return Suggestion.from_metadata(
            index, action, meta, phase=self.config.phase_of(index), timestamp=timestamp
        )

    def suggestions(self) -> list[Suggestion]:
        """All recorded suggestions, oldest first."""
        rows = self.conn.execute(
            "SELECT trial_index, action, metadata, timestamp FROM suggestions ORDER BY id"
        ).fetchall()
        return [self._to_suggestion(i, json.loads(a), None if m is None else json.loads(m), ts) for i, a, m, ts in rows]

    def pending_suggestion(self) -> Suggestion | None:
        """The latest suggestion for the next, not yet recorded, trial (or ``None``)."""
        n = self.num_trials
        pending = [s for s in self.suggestions() if s.trial_index == n]
        return pending[-1] if pending else None

    def log_event(self, kind: str, data: Any = None) -> None:
        """Durably record a free-form event (``kind``: a short non-empty string)."""
        self._require_writable()
        if not isinstance(kind, str) or not kind.strip():
            raise ValueError(f"event kind must be a non-empty string, got {kind!r}.")
        payload = None if data is None else _dumps(data, "event data")
        self._write([("INSERT INTO events (timestamp, kind, data) VALUES (?, ?, ?)", (_now(), kind, payload))])

    def events(self, kind: str | None = None) -> list[dict[str, Any]]:
        """Recorded events (``id``, ``timestamp``, ``kind``, ``data``), optionally of one kind."""
        sql, args = "SELECT id, timestamp, kind, data FROM events", ()
        if kind is not None:
            sql, args = sql + " WHERE kind = ?", (kind,)
        rows = self.conn.execute(sql + " ORDER BY id", args).fetchall()
        return [
            {"id": i, "timestamp": ts, "kind": k, "data": None if d is None else json.loads(d)} for i, ts, k, d in rows
        ]

    # -- export ------------------------------------------------------------------------
    def _export_target(self, path: str | os.PathLike, overwrite: bool) -> Path:
        p = Path(path)
        protected = {self.path.resolve(), Path(f"{self.path}.lock").resolve(),
                     Path(f"{self.path}-wal").resolve(), Path(f"{self.path}-shm").resolve()}
        if p.resolve() in protected:
            raise ValueError(f"{p}: refusing to export over the study file itself.")
        if p.exists() and not overwrite:
            raise FileExistsError(f"{p}: a file already exists there; pass overwrite=True to replace it.")
        return p

    def _column_names(self) -> list[str]:
        s = self.config.space
        return [f"{n} ({u})" if u else n for n, u in zip(s.names, s.units)]

    def export_csv(self, path: str | os.PathLike, *, overwrite: bool = False) -> Path:
        """Write the trials as CSV.

        Columns: ``index, phase, <parameter> (<units>)..., label, label_name, preference,
        timestamp, suggestion`` (suggestion metadata as JSON). Declined answers are empty.
        """
        p = self._export_target(path, overwrite)
        tmp = p.with_name(f".{p.name}.tmp-{os.getpid()}")
        with open(tmp, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(["index", "phase", *self._column_names(), "label", "label_name", "preference", "timestamp",
                        "suggestion"])
            for t in self.trials():
                w.writerow(
                    [t.index, t.phase, *[repr(v) for v in t.action],
                     "" if t.label is None else t.label, t.label_name or "", t.preference or "", t.timestamp,
                     "" if t.suggestion is None else json.dumps(t.suggestion, sort_keys=True)]
                )
        os.replace(tmp, p)
        return p

    def export_json(self, path: str | os.PathLike, *, overwrite: bool = False) -> Path:
        """Write the configuration and the trials as JSON.

        Layout: ``{"format", "config", "parameters": [{"name", "units"}], "categories",
        "trials": [{"index", "phase", "action": {name: value}, "label", "label_name",
        "preference", "timestamp", "suggestion"}]}``.
        """
        p = self._export_target(path, overwrite)
        s = self.config.space
        doc = {
            "format": "roial_torch.study-export",
            "schema_version": SCHEMA_VERSION,
            "config": self.config.to_dict(),
            "parameters": [{"name": n, "units": u} for n, u in zip(s.names, s.units)],
            "categories": list(self.config.category_names),
            "trials": [
                {
                    "index": t.index,
                    "phase": t.phase,
                    "action": dict(zip(s.names, t.action)),
                    "label": t.label,
                    "label_name": t.label_name,
                    "preference": t.preference,
                    "timestamp": t.timestamp,
                    "suggestion": t.suggestion,
                }
                for t in self.trials()
            ],
        }
        tmp = p.with_name(f".{p.name}.tmp-{os.getpid()}")
        with open(tmp, "w", encoding="utf-8") as fh:
            json.dump(doc, fh, indent=2)
            fh.write("\n")
        os.replace(tmp, p)
        return p


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:  # pragma: no cover
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(fd)


def _check_header(path: Path) -> None:
    try:
        with open(path, "rb") as fh:
            head = fh.read(100)
    except OSError as e:
        raise StudyFileError(path, f"cannot be read: {e}") from None
    if not head.startswith(_SQLITE_MAGIC):
        raise StudyFileError(path, "is not a roial_torch study file (not an SQLite database)")
    if len(head) < 100:
        raise StudyFileError(path, "is damaged: truncated SQLite header")


def _verify(path: Path, conn: sqlite3.Connection) -> StudyConfig:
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
        return StudyConfig.from_dict(json.loads(row[0]))
    except (ValueError, TypeError, StudyConfigError) as e:
        raise StudyFileError(path, f"has an invalid stored configuration: {e}") from None
