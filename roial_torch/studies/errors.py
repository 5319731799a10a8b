"""What can go wrong with a study, the one-line description a person is shown, and the SQLite
result codes that say which.

Every failure of the store is one of three exceptions, each naming the file and the problem
in one line:

- :class:`StudyFileError`: the file is not a usable study (not SQLite, a foreign database,
  damaged, a newer schema, closed, read-only for a writer);
- :class:`StudyLockedError`: another writer holds the study;
- :class:`StudyWriteError`: a write failed and recorded nothing; its ``cause`` and ``remedy``
  say why and what to do, from the SQLite result code (:func:`write_error`).

A study in progress adds two: :class:`StudyReplayError` (the stored trials cannot be replayed
into the loop) and :class:`StudyCompleteError` (every trial is recorded: nothing to suggest or
answer). :func:`describe_study_error` is the message the command line and the server show for
each of these errors, for a person rather than a Python caller (a locked study names
``roial status``, not ``writable=False``).
"""

from __future__ import annotations

import os
import sqlite3

from roial_torch.studies.outline import StudyConfigError
from roial_torch.vocabulary import TrialConflictError

__all__ = [
    "SQLITE_BUSY",
    "SQLITE_CANTOPEN",
    "SQLITE_FULL",
    "SQLITE_IOERR",
    "SQLITE_LOCKED",
    "SQLITE_READONLY",
    "StudyCompleteError",
    "StudyFileError",
    "StudyLockedError",
    "StudyReplayError",
    "StudyWriteError",
    "describe_study_error",
    "disk_full",
    "sqlite_code",
    "write_error",
]

# SQLite's primary result codes (https://sqlite.org/rescode.html) that name a cause.
SQLITE_BUSY, SQLITE_LOCKED, SQLITE_READONLY, SQLITE_IOERR = 5, 6, 8, 10
SQLITE_FULL, SQLITE_CANTOPEN = 13, 14


class StudyFileError(Exception):
    """The file is not a usable study (not SQLite, foreign, damaged, newer schema, read-only)."""

    def __init__(self, path: str | os.PathLike, problem: str) -> None:
        self.path = os.fspath(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


class StudyLockedError(StudyFileError):
    """Another process (or another store in this process) has the study open for writing.

    Attributes:
        holder: Who holds it (``"pid 1234"``), when the system says; else ``None``.
    """

    def __init__(self, path: str | os.PathLike, problem: str, *, holder: str | None = None) -> None:
        self.holder = holder
        super().__init__(path, problem)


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


class StudyReplayError(ValueError):
    """The trials stored in a study cannot be replayed into the loop."""


class StudyCompleteError(TrialConflictError):
    """Every trial of the study is recorded: there is nothing to suggest or answer."""


def describe_study_error(err: BaseException, study: str | os.PathLike) -> str | None:
    """The one line a person is shown for an error of a study, or ``None`` for any other error.

    What the command line prints and the server sends for these errors: a locked study says
    that another process holds it and how to read it meanwhile (``roial status``, read-only);
    a failed write adds its remedy; a damaged database names ``study``; the others are their
    own message.
    """
    if isinstance(err, StudyLockedError):
        who = f" ({err.holder})" if err.holder else ""
        return (f"{err.path}: another process holds the study open for writing{who}; stop it (a roial run or "
                "roial serve of this study), or read the study meanwhile with roial status (read-only)")
    if isinstance(err, StudyWriteError):
        return f"{err}; {err.remedy}"
    if isinstance(err, (StudyFileError, StudyConfigError, StudyReplayError)):
        return str(err)
    if isinstance(err, sqlite3.DatabaseError):
        return f"{os.fspath(study)}: the study database is damaged or unreadable ({err})"
    return None


def sqlite_code(err: sqlite3.Error) -> int:
    """The primary SQLite result code of ``err`` (0 when it carries none)."""
    return (getattr(err, "sqlite_errorcode", None) or 0) & 0xFF


def disk_full(path: str | os.PathLike) -> bool:
    """Whether the file system of ``path`` has less than 64 KiB left (a few SQLite pages)."""
    try:
        st = os.statvfs(os.path.dirname(os.path.abspath(path)))
    except OSError:
        return False
    return st.f_bavail * st.f_frsize < 65536


def write_error(path: str | os.PathLike, err: sqlite3.Error) -> StudyWriteError:
    """The :class:`StudyWriteError` naming the real cause of a failed SQLite write.

    SQLite says ``SQLITE_FULL`` when a write finds no room, but only ``SQLITE_IOERR`` when it
    cannot grow its shared-memory index on a full disk: both are reported as a full disk.
    """
    code = sqlite_code(err)
    if code == SQLITE_FULL or (code == SQLITE_IOERR and disk_full(path)):
        return StudyWriteError(path, f"cannot write: the disk is full ({err})", cause="disk full",
                               remedy="free some disk space")
    if code in (SQLITE_READONLY, SQLITE_CANTOPEN):
        return StudyWriteError(path, f"cannot write: the file or its folder is read-only ({err})", cause="read-only",
                               remedy="make the study file and its folder writable")
    if code in (SQLITE_BUSY, SQLITE_LOCKED):
        return StudyWriteError(path, f"cannot write: another program holds the database locked ({err})",
                               cause="locked", remedy="close the other program that has the study open")
    return StudyWriteError(path, f"cannot write: {err}", cause="error",
                           remedy="check the disk and the file (roial status)")
