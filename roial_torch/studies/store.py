r"""The durable record of a study: one SQLite file per participant session.

**Durability.** Every answer is committed (``synchronous=FULL``, write-ahead log) before
:meth:`StudyStore.append_trial` returns, so a crash, a power cut or a killed process never
loses an answer that was acknowledged. After each commit the log is copied into the database
file (a passive checkpoint), so the file itself holds every answer even if its log is lost.

**One writer, by the file's identity.** Opening a study writable takes an exclusive
``fcntl.flock`` on the study file itself (opened without following symlinks), held until
:meth:`StudyStore.close` and released by the kernel when the process dies, even by
``SIGKILL``. The lock belongs to the file, not to the spelling of its path: a symlink, a
renamed file or a deleted sidecar cannot let a second writer in (:class:`StudyLockedError`).
A symlinked path is resolved once, so SQLite's log sits next to the real file. A file with
several names (hard links) is refused, because SQLite keeps one log per name and each name
would read differently. Before every write the store checks that its path still names the
file it locked; a study renamed, replaced or deleted while open refuses to write
(:class:`StudyWriteError`) instead of leaving answers in a log that no name will find.
Read-only opens take no lock and can watch a running study. The lock needs a local file
system (SQLite's own locking does too).

**Nothing is changed before the file is known to be a study**: the SQLite header and its
application id are read first, then the tables are verified by reading them, and only then is
the journal switched to write-ahead logging. Every row is decoded when the study is opened,
so a damaged table is reported at once, as one :class:`StudyFileError` naming the row,
before anyone is asked anything. Files made here (the study during ``create``, exports) are
built under exclusive temporary names (``O_EXCL``, ``O_NOFOLLOW``) and moved into place
atomically; a failure removes them, and a creation killed midway is cleaned up by the next one.

**No torch.** Opening, reading and exporting a study only need the stored configuration as
a dict (:class:`~roial_torch.studies.config.StudyOutline`), so ``roial status`` and
``roial export`` do not load the numerical stack. :attr:`StudyStore.config` (with its action
space) is built on first use; writable stores build it when they open.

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
                                                -- free-form log (sessions, model summaries,
                                                -- warnings, amendments, notes)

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
import errno
import json
import math
import os
import sqlite3
import stat
import tempfile
from collections.abc import Callable, Mapping
from datetime import datetime, timezone
from pathlib import Path
from typing import IO, Any
from urllib.parse import quote

from roial_torch.studies.config import StudyConfig, StudyConfigError, StudyOutline
from roial_torch.vocabulary import PHASES, PREFERENCES, Suggestion, Trial, parse_label, parse_preference

try:
    import fcntl
except ImportError:  # pragma: no cover - Windows: writable opens are refused (see _DatabaseLock)
    fcntl = None

__all__ = ["StudyFileError", "StudyLockedError", "StudyStore", "StudyWriteError"]

FORMAT_MARKER = "roial_torch.study"
SCHEMA_VERSION = 1
APPLICATION_ID = 0x524F4941
_SQLITE_MAGIC = b"SQLite format 3\x00"
_UNSET: Any = object()
_SIBLINGS = ("-wal", "-shm", "-journal")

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


class StudyWriteError(StudyFileError):
    """A write to the study failed: nothing of it was recorded.

    Attributes:
        cause: ``"disk full"``, ``"read-only"``, ``"locked"``, ``"moved"`` or ``"error"``.
        remedy: What to do about it, as a phrase (``"free some disk space"``).
    """

    def __init__(self, path: str | os.PathLike, problem: str, *, cause: str, remedy: str) -> None:
        self.cause = cause
        self.remedy = remedy
        super().__init__(path, problem)


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds")


def _dumps(value: Any, what: str) -> str:
    try:
        return json.dumps(value, allow_nan=False, sort_keys=True)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{what} must be JSON-serialisable with finite numbers: {e}") from None


# SQLite's primary result codes (https://sqlite.org/rescode.html) that name a cause.
_SQLITE_BUSY, _SQLITE_LOCKED, _SQLITE_READONLY, _SQLITE_IOERR = 5, 6, 8, 10
_SQLITE_FULL, _SQLITE_CANTOPEN = 13, 14


def _sqlite_code(err: sqlite3.Error) -> int:
    return (getattr(err, "sqlite_errorcode", None) or 0) & 0xFF


def _disk_full(path: str | os.PathLike) -> bool:
    """Whether the file system of ``path`` has less than 64 KiB left (a few SQLite pages)."""
    try:
        st = os.statvfs(os.path.dirname(os.path.abspath(path)))
    except OSError:
        return False
    return st.f_bavail * st.f_frsize < 65536


def _write_error(path: str | os.PathLike, err: sqlite3.Error) -> StudyWriteError:
    """The :class:`StudyWriteError` naming the real cause of a failed SQLite write.

    SQLite says ``SQLITE_FULL`` when a write finds no room, but only ``SQLITE_IOERR`` when it
    cannot grow its shared-memory index on a full disk: both are reported as a full disk.
    """
    code = _sqlite_code(err)
    if code == _SQLITE_FULL or (code == _SQLITE_IOERR and _disk_full(path)):
        return StudyWriteError(path, f"cannot write: the disk is full ({err})", cause="disk full",
                               remedy="free some disk space")
    if code in (_SQLITE_READONLY, _SQLITE_CANTOPEN):
        return StudyWriteError(path, f"cannot write: the file or its folder is read-only ({err})", cause="read-only",
                               remedy="make the study file and its folder writable")
    if code in (_SQLITE_BUSY, _SQLITE_LOCKED):
        return StudyWriteError(path, f"cannot write: another program holds the database locked ({err})",
                               cause="locked", remedy="close the other program that has the study open")
    return StudyWriteError(path, f"cannot write: {err}", cause="error",
                           remedy="check the disk and the file (roial status)")


def _uri(path: Path, mode: str, *extra: str) -> str:
    # A URI takes the path's bytes (%-encoded), so names that are not UTF-8 work too.
    return f"file:{quote(os.fsencode(path))}?" + "&".join((f"mode={mode}", *extra))


def _resolve(path: str | os.PathLike) -> Path:
    """The real path of ``path`` (symlinks resolved once, here, never again)."""
    return Path(os.path.realpath(path))


def _read_header(path: str | os.PathLike, fd: int | None = None) -> None:
    """Refuse anything but a roial_torch study from its first 100 bytes, without SQLite."""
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


def _single_name(path: str | os.PathLike, st: os.stat_result) -> None:
    if not stat.S_ISREG(st.st_mode):
        raise StudyFileError(path, "is not a regular file")
    if st.st_nlink > 1:
        raise StudyFileError(
            path,
            f"has {st.st_nlink} names (hard links); SQLite keeps one write-ahead log per name, so each name would "
            "read differently: remove the other names (copy the file with cp instead of ln) and open it again",
        )


def _lock_holder(st: os.stat_result) -> str:
    """``"pid N"`` of the process holding a flock on the file (Linux ``/proc/locks``), else ``""``."""
    want = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"
    try:
        with open("/proc/locks", encoding="ascii", errors="replace") as fh:
            lines = fh.read().splitlines()
    except OSError:
        return ""
    for line in lines:
        parts = line.split()
        if "FLOCK" in parts and "->" not in parts and want in parts:
            return f"pid {parts[parts.index(want) - 1]}"
    return ""


class _DatabaseLock:
    """Exclusive ``flock`` on the study file itself, released by the kernel when the process dies.

    The descriptor is opened read-write without following symlinks: it proves the file is
    writable and pins the file's identity (device, inode), against which :meth:`check`
    compares the path before every write.

    One caution, from SQLite's documentation: closing any descriptor of a database drops the
    process's POSIX locks on it, so :meth:`release` runs after the store's connection is
    closed; a read-only store of the same study in the same process may lose its read lock
    for that moment.
    """

    def __init__(self, path: Path, fd: int) -> None:
        self.path, self.fd = path, fd
        st = os.fstat(fd)
        self.identity = (st.st_dev, st.st_ino)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            holder = _lock_holder(st)
            who = f" ({holder})" if holder else ""
            raise StudyLockedError(
                path,
                f"is already open for writing by another process or store{who}; close it there "
                "first, or open it with writable=False to read it",
            ) from None
        except OSError as e:
            os.close(fd)
            raise StudyFileError(path, f"cannot be locked for writing: {e.strerror}") from None

    @classmethod
    def open(cls, path: Path, shown: str | os.PathLike) -> _DatabaseLock:
        if fcntl is None:  # pragma: no cover - platforms without flock (Windows)
            # Refuse rather than write without a lock: two writers could interleave trials.
            raise StudyFileError(
                shown,
                "cannot be opened for writing on this platform: the exclusive writer lock needs "
                "fcntl.flock (POSIX); open it with writable=False to read it",
            )
        try:
            fd = os.open(path, os.O_RDWR | os.O_NOFOLLOW | os.O_CLOEXEC)
        except FileNotFoundError:
            raise FileNotFoundError(f"{shown}: no study file there.") from None
        except OSError as e:
            if e.errno in (errno.EROFS, errno.EACCES, errno.EPERM):
                raise StudyWriteError(
                    shown, f"is read-only ({e.strerror}): answers cannot be recorded", cause="read-only",
                    remedy="make the study file and its folder writable, or read it with roial status",
                ) from None
            if e.errno == errno.ELOOP:
                raise StudyFileError(shown, "changed into a symlink while it was opened; open it again") from None
            raise StudyFileError(shown, f"cannot be opened for writing: {e.strerror}") from None
        return cls(path, fd)

    def check(self, shown: str | os.PathLike) -> None:
        """Refuse to write unless the path still names the locked file, under one name."""
        moved = StudyWriteError(
            shown, "cannot write: the study file was renamed, moved, replaced or deleted while it was open",
            cause="moved", remedy="put the file back under this name (or open it under its new name)",
        )
        try:
            st = os.lstat(self.path)
        except FileNotFoundError:
            raise moved from None
        if (st.st_dev, st.st_ino) != self.identity:
            raise moved
        links = os.fstat(self.fd).st_nlink
        if links != 1:
            raise StudyWriteError(
                shown, f"cannot write: the study file now has {links} names (hard links)", cause="moved",
                remedy="remove the other names",
            )

    def release(self) -> None:
        if self.fd is not None:
            try:
                fcntl.flock(self.fd, fcntl.LOCK_UN)
            finally:
                os.close(self.fd)
                self.fd = None


def _umask() -> int:
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass  # not Linux: the usual default below
    return 0o022


def _exclusive_temp(directory: Path, prefix: str) -> tuple[int, Path]:
    """A new file ``directory/prefix<random>`` created with ``O_EXCL | O_NOFOLLOW``, mode 0666 & ~umask."""
    fd, name = tempfile.mkstemp(prefix=prefix, dir=directory)  # O_EXCL | O_NOFOLLOW, mode 0600
    try:
        os.fchmod(fd, 0o666 & ~_umask())
    except BaseException:
        os.close(fd)
        os.unlink(name)
        raise
    return fd, Path(name)


def _place(tmp: Path, target: Path, *, overwrite: bool) -> None:
    """Move a finished file into place atomically; without ``overwrite`` never replace anything."""
    if overwrite:
        os.replace(tmp, target)
        return
    try:
        os.link(tmp, target)  # fails if target exists, even as a dangling symlink
    except FileExistsError:
        raise FileExistsError(f"{target}: a file already exists there; refusing to overwrite it.") from None
    except OSError:  # file systems without hard links
        if os.path.lexists(target):
            raise FileExistsError(f"{target}: a file already exists there; refusing to overwrite it.") from None
        os.replace(tmp, target)


def _unlink_with_siblings(path: Path) -> None:
    for p in (path, *(Path(f"{path}{s}") for s in _SIBLINGS)):
        try:
            os.unlink(p)
        except FileNotFoundError:
            pass


def _remove_stale_creations(directory: Path, name: str) -> None:
    """Remove what creations of ``name`` killed midway left behind (their creator's lock is gone)."""
    prefix = f".{name}.creating-"
    try:
        entries = [e.name for e in os.scandir(directory)]
    except OSError:
        return  # the creation itself will report the folder's problem
    for entry in entries:
        if not entry.startswith(prefix) or entry.endswith(_SIBLINGS):
            continue
        path = directory / entry
        try:
            fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            continue  # being created right now
        finally:
            os.close(fd)
        _unlink_with_siblings(path)


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:  # pragma: no cover
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover - file systems that cannot sync a folder
        pass
    finally:
        os.close(fd)


def _is_finite_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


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
        outline: StudyOutline, lock: _DatabaseLock | None,
    ) -> None:
        self.path = path
        self._real = real
        self._config_data = config_data
        self.outline = outline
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

        Raises:
            FileExistsError: if ``path`` exists (even as a dangling symlink).
        """
        if not isinstance(config, StudyConfig):
            raise TypeError(f"config must be a StudyConfig, got {type(config).__name__}.")
        path = Path(path)
        if os.path.lexists(path):
            raise FileExistsError(f"{path}: a file already exists there; refusing to overwrite it.")
        if fcntl is None:  # pragma: no cover
            raise StudyFileError(path, "cannot be created on this platform: the writer lock needs fcntl.flock")
        real = _resolve(path.parent) / path.name
        _remove_stale_creations(real.parent, real.name)
        fd, tmp = _exclusive_temp(real.parent, f".{real.name}.creating-")
        try:
            lock = _DatabaseLock(tmp, fd)  # held by the new file from its first byte
        except BaseException:
            _unlink_with_siblings(tmp)
            raise
        try:
            from roial_torch import __version__

            conn = sqlite3.connect(_uri(tmp, "rw"), uri=True, isolation_level=None)
            try:
                conn.execute("PRAGMA synchronous = FULL")
                conn.executescript(_SCHEMA)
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
            _place(tmp, real, overwrite=False)
            lock.path = real
        except sqlite3.Error as e:
            lock.release()
            raise _write_error(path, e) from None
        except BaseException:
            lock.release()
            raise
        finally:
            _unlink_with_siblings(tmp)
        _fsync_dir(real.parent)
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
        real = _resolve(path)
        try:
            st = os.lstat(real)
        except FileNotFoundError:
            raise FileNotFoundError(f"{path}: no study file there.") from None
        except OSError as e:
            raise StudyFileError(path, f"cannot be read: {e.strerror}") from None
        _single_name(path, st)
        _read_header(real)  # before anything else touches the file
        if not writable:
            return cls._connect(path, real, None)
        lock = _DatabaseLock.open(real, path)
        try:
            _read_header(real, lock.fd)  # the very file that is locked
            _single_name(path, os.fstat(lock.fd))
            return cls._connect(path, real, lock)
        except BaseException:
            lock.release()
            raise

    @classmethod
    def _connect(cls, path: Path, real: Path, lock: _DatabaseLock | None) -> StudyStore:
        conn = None
        try:
            if lock is not None:
                conn = sqlite3.connect(_uri(real, "rw"), uri=True, isolation_level=None)
            else:
                conn = _connect_read_only(path, real)
            conn.execute("PRAGMA busy_timeout = 5000")
            conn.execute("PRAGMA synchronous = FULL")
            data, outline = _verify(path, conn)
            store = cls(path, real, conn, data, outline, lock)
            store._check_rows()
            if lock is not None:
                lock.check(path)  # SQLite opened the file that is locked
                conn.execute("PRAGMA journal_mode = WAL")  # only now that it is known to be a study
                store.config  # the writer needs it: fail now, not at the first answer
        except sqlite3.Error as e:
            if conn is not None:
                conn.close()
            code = _sqlite_code(e)
            if lock is not None and (code in (_SQLITE_READONLY, _SQLITE_CANTOPEN, _SQLITE_FULL)
                                     or (code == _SQLITE_IOERR and _disk_full(real))):
                raise _write_error(path, e) from None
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
                raise _write_error(self.path, err) from None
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

    def _check_label(self, label: Any) -> int | None:
        names = self.outline.category_names
        return parse_label(label, num_categories=len(names), category_names=names)

    @staticmethod
    def _check_preference(preference: Any, index: int) -> str | None:
        pref = parse_preference(preference)
        if pref is not None and index == 0:
            raise ValueError("the first trial has no previous action: its preference must be None.")
        return pref

    # -- decoding (every row is checked: a damaged one is one clear error) ----------------
    def _damaged(self, what: str, problem: str) -> StudyFileError:
        return StudyFileError(self.path, f"is damaged: {what} {problem}")

    def _json(self, text: Any, what: str) -> Any:
        if text is None:
            return None
        try:
            return json.loads(text)
        except (TypeError, ValueError):
            raise self._damaged(what, f"is not valid JSON ({str(text)[:60]!r})") from None

    def _decode_action(self, text: Any, what: str) -> tuple[float, ...]:
        value = self._json(text, f"the action of {what}")
        o = self.outline
        if not isinstance(value, list) or len(value) != o.dim or not all(_is_finite_number(v) for v in value):
            raise self._damaged(
                f"the action of {what}",
                f"is {str(text)[:80]}, not a list of {o.dim} finite numbers ({', '.join(o.parameter_names)})",
            )
        return tuple(float(v) for v in value)

    def _decode_metadata(self, text: Any, what: str) -> dict[str, Any] | None:
        value = self._json(text, what)
        if value is not None and not isinstance(value, dict):
            raise self._damaged(what, f"is {str(text)[:60]!r}, not a JSON object")
        return value

    def _row_to_trial(self, row: tuple) -> Trial:
        idx, phase, action, label, preference, timestamp, suggestion = row
        what = f"trial {idx}"
        names = self.outline.category_names
        if phase not in PHASES:
            raise self._damaged(what, f"has phase {phase!r}, not one of {list(PHASES)}")
        if label is not None and not (isinstance(label, int) and 0 <= label < len(names)):
            raise self._damaged(what, f"has label {label!r}, not one of 0..{len(names) - 1} or empty")
        if preference is not None and preference not in PREFERENCES:
            raise self._damaged(what, f"has preference {preference!r}, not one of {list(PREFERENCES)} or empty")
        return Trial(
            index=idx,
            phase=phase,
            action=self._decode_action(action, what),
            label=label,
            preference=preference,
            label_name=None if label is None else names[label],
            timestamp=timestamp,
            suggestion=self._decode_metadata(suggestion, f"the suggestion metadata of {what}"),
        )

    def _row_to_suggestion(self, row: tuple) -> Suggestion:
        rowid, index, action, meta, timestamp = row
        what = f"suggestion {rowid}"
        if not isinstance(index, int) or index < 0:
            raise self._damaged(what, f"is for trial {index!r}, not a trial number")
        x = self._decode_action(action, what)
        m = self._decode_metadata(meta, f"the metadata of {what}")
        try:
            return Suggestion.from_metadata(index, x, m, phase=self.outline.phase_of(index), timestamp=timestamp)
        except (TypeError, ValueError) as e:
            raise self._damaged(f"the metadata of {what}", f"cannot be read: {e}") from None

    def _check_rows(self) -> None:
        """Decode every row once, so that a damaged study is refused when it is opened."""
        n, lo, hi = self.conn.execute("SELECT COUNT(*), MIN(idx), MAX(idx) FROM trials").fetchone()
        if n and (lo != 0 or hi != n - 1):
            have = {r[0] for r in self.conn.execute("SELECT idx FROM trials")}
            missing = sorted(set(range(hi + 1)) - have)[:5]
            raise self._damaged("the trials table", f"does not number its trials 0..{n - 1} (missing {missing})")
        self.trials()
        self.suggestions()
        self.events()

    # -- trials ------------------------------------------------------------------------
    _TRIAL_COLUMNS = "SELECT idx, phase, action, label, preference, timestamp, suggestion FROM trials"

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
            rows = self._read(self._TRIAL_COLUMNS + " ORDER BY idx")
        else:
            rows = self._read(self._TRIAL_COLUMNS + " WHERE phase = ? ORDER BY idx", (phase,))
        return [self._row_to_trial(r) for r in rows]

    def trial(self, index: int) -> Trial:
        """Trial number ``index`` (from 0)."""
        rows = self._read(self._TRIAL_COLUMNS + " WHERE idx = ?", (index,))
        if not rows:
            raise IndexError(f"no trial {index}: the study has {self.num_trials} trials.")
        return self._row_to_trial(rows[0])

    def actions(self):
        """Actions of all trials, ``n x d`` float64 tensor in user units."""
        import torch

        t = self.trials()
        return torch.tensor([tr.action for tr in t], dtype=torch.float64).reshape(len(t), self.outline.dim)

    def append_trial(
        self,
        action: Any,
        *,
        label: int | str | None = None,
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
            label: Ordinal label ``0..r-1``, a category name, or ``None`` (declined).
            preference: ``"better"`` / ``"worse"``: this action compared with the previous
                trial's; ``None`` when declined (and always for the first trial).
            phase: ``"training"`` or ``"validation"``; default from the trial count and
                ``config.training_trials``. A training trial cannot follow a validation one.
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
        y = self._check_label(label)
        pref = self._check_preference(preference, n)
        if phase is None:
            phase = self.outline.phase_of(n)
        if phase not in PHASES:
            raise ValueError(f"phase must be 'training' or 'validation', got {phase!r}.")
        if phase == "training" and n > 0 and self.trial(n - 1).phase == "validation":
            raise ValueError(f"trial {n}: a training trial cannot follow a validation trial.")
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
            raise self._damaged(f"the suggestion for trial {suggestion.trial_index}", f"cannot be shown: {e}") from None

    _SUGGESTION_COLUMNS = "SELECT id, trial_index, action, metadata, timestamp FROM suggestions"

    def suggestions(self) -> list[Suggestion]:
        """All recorded suggestions, oldest first."""
        return [self._row_to_suggestion(r) for r in self._read(self._SUGGESTION_COLUMNS + " ORDER BY id")]

    def pending_suggestion(self) -> Suggestion | None:
        """The latest suggestion for the next, not yet recorded, trial (or ``None``)."""
        rows = self._read(self._SUGGESTION_COLUMNS + " WHERE trial_index = ? ORDER BY id DESC LIMIT 1",
                          (self.num_trials,))
        return self._row_to_suggestion(rows[0]) if rows else None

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
            {"id": i, "timestamp": ts, "kind": k, "data": self._json(d, f"the data of event {i}")}
            for i, ts, k, d in self._read(sql + " ORDER BY id", args)
        ]

    # -- export ------------------------------------------------------------------------
    def _export(self, path: str | os.PathLike, overwrite: bool, write: Callable[[IO[str]], None]) -> Path:
        p = Path(path)
        study = self._real
        protected = {study, *(Path(f"{study}{s}") for s in (*_SIBLINGS, ".lock"))}
        if _resolve(p) in protected:
            raise ValueError(f"{p}: refusing to export over the study file itself.")
        if os.path.lexists(p) and not overwrite:
            raise FileExistsError(f"{p}: a file already exists there; pass overwrite=True to replace it.")
        fd, tmp = _exclusive_temp(_resolve(p.parent), f".{p.name}.")
        try:
            with os.fdopen(fd, "w", newline="", encoding="utf-8") as fh:
                write(fh)
                fh.flush()
                os.fsync(fh.fileno())
            _place(tmp, p, overwrite=overwrite)
        finally:
            try:
                os.unlink(tmp)
            except FileNotFoundError:
                pass
        return p

    def _column_names(self) -> list[str]:
        o = self.outline
        return [f"{n} ({u})" if u else n for n, u in zip(o.parameter_names, o.units)]

    def export_csv(self, path: str | os.PathLike, *, overwrite: bool = False) -> Path:
        """Write the trials as CSV.

        Columns: ``index, phase, <parameter> (<units>)..., label, label_name, preference,
        timestamp, suggestion`` (suggestion metadata as JSON). Declined answers are empty.
        The file appears complete or not at all.
        """
        trials = self.trials()

        def write(fh: IO[str]) -> None:
            w = csv.writer(fh)
            w.writerow(["index", "phase", *self._column_names(), "label", "label_name", "preference", "timestamp",
                        "suggestion"])
            for t in trials:
                w.writerow(
                    [t.index, t.phase, *[repr(v) for v in t.action],
                     "" if t.label is None else t.label, t.label_name or "", t.preference or "", t.timestamp,
                     "" if t.suggestion is None else json.dumps(t.suggestion, sort_keys=True)]
                )

        return self._export(path, overwrite, write)

    def export_json(self, path: str | os.PathLike, *, overwrite: bool = False) -> Path:
        """Write the configuration and the trials as JSON.

        Layout: ``{"format", "config", "parameters": [{"name", "units"}], "categories",
        "trials": [{"index", "phase", "action": {name: value}, "label", "label_name",
        "preference", "timestamp", "suggestion"}]}``. The file appears complete or not at all.
        """
        o = self.outline
        doc = {
            "format": "roial_torch.study-export",
            "schema_version": SCHEMA_VERSION,
            "config": self.config_dict,
            "parameters": [{"name": n, "units": u} for n, u in zip(o.parameter_names, o.units)],
            "categories": list(o.category_names),
            "trials": [
                {
                    "index": t.index,
                    "phase": t.phase,
                    "action": dict(zip(o.parameter_names, t.action)),
                    "label": t.label,
                    "label_name": t.label_name,
                    "preference": t.preference,
                    "timestamp": t.timestamp,
                    "suggestion": t.suggestion,
                }
                for t in self.trials()
            ],
        }

        def write(fh: IO[str]) -> None:
            json.dump(doc, fh, indent=2)
            fh.write("\n")

        return self._export(path, overwrite, write)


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
        code = _sqlite_code(e)
        if code not in (_SQLITE_CANTOPEN, _SQLITE_READONLY, _SQLITE_IOERR):
            raise
        if os.path.lexists(f"{real}-wal"):
            raise StudyFileError(
                path,
                f"cannot be read here: it has an unmerged write-ahead log ({real.name}-wal) and its folder is not "
                "writable; copy the study together with its -wal file to a writable folder and read it there",
            ) from None
    return sqlite3.connect(_uri(real, "ro", "immutable=1"), uri=True, isolation_level=None)


def _verify(path: Path, conn: sqlite3.Connection) -> tuple[dict[str, Any], StudyOutline]:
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
