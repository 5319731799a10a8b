r"""Files on disk: one writer per study by the file's identity, and files that appear whole.

**One writer, by the file's identity.** Opening a study writable takes an exclusive
``fcntl.flock`` on the study file itself (:class:`DatabaseLock`, opened without following
symlinks), held until the store closes and released by the kernel when the process dies, even
by ``SIGKILL``. The lock belongs to the file, not to the spelling of its path: a symlink, a
renamed file or a deleted sidecar cannot let a second writer in
(:class:`~roial_torch.studies.errors.StudyLockedError`). A symlinked path is resolved once
(:func:`resolve`), so SQLite's log sits next to the real file. A file with several names (hard
links) is refused (:func:`single_name`), because SQLite keeps one log per name and each name
would read differently. Before every write the store checks (:meth:`DatabaseLock.check`) that
its path still names the file it locked; a study renamed, replaced or deleted while open
refuses to write (:class:`~roial_torch.studies.errors.StudyWriteError`) instead of leaving
answers in a log that no name will find. The lock needs a local file system (SQLite's own
locking does too).

**Files that appear complete or not at all.** Files made here (a study during its creation,
exports, a sweep's cell and result tables) are built under exclusive temporary names in the
target's folder (:func:`exclusive_temp`: ``O_EXCL | O_NOFOLLOW``, so a planted file or
symlink is never written through), synced, and moved into place atomically (:func:`place`):
replacing the target, or, without ``overwrite``, refusing to replace anything, even a dangling
symlink. A failure removes the temporary file. :func:`write_atomically` is the one helper that
does all of this for a file written in one go.
"""

from __future__ import annotations

import errno
import os
import stat
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO

from roial_torch.studies.errors import StudyFileError, StudyLockedError, StudyWriteError

try:
    import fcntl
except ImportError:  # pragma: no cover - Windows: writable opens are refused (see DatabaseLock)
    fcntl = None

__all__ = [
    "SIBLINGS",
    "DatabaseLock",
    "exclusive_temp",
    "fsync_dir",
    "have_flock",
    "place",
    "remove_stale_creations",
    "resolve",
    "single_name",
    "unlink_with_siblings",
    "write_atomically",
]

#: The files SQLite keeps beside a database (write-ahead log, its index, a rollback journal).
SIBLINGS = ("-wal", "-shm", "-journal")


def have_flock() -> bool:
    """Whether this platform has ``fcntl.flock`` (POSIX), which the writer lock needs."""
    return fcntl is not None


def resolve(path: str | os.PathLike) -> Path:
    """The real path of ``path`` (symlinks resolved once, here, never again)."""
    return Path(os.path.realpath(path))


def single_name(path: str | os.PathLike, st: os.stat_result) -> None:
    """Refuse anything but a regular file with one name (``st`` is its ``stat``)."""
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


class DatabaseLock:
    """Exclusive ``flock`` on the study file itself, released by the kernel when the process dies.

    The descriptor is opened read-write without following symlinks: it proves the file is
    writable and pins the file's identity (device, inode), against which :meth:`check`
    compares the path before every write.

    One caution, from SQLite's documentation: closing any descriptor of a database drops the
    process's POSIX locks on it, so :meth:`release` runs after the store's connection is
    closed; a read-only store of the same study in the same process may lose its read lock
    for that moment.

    Args:
        path: The file (its real path).
        fd: A read-write descriptor of it; the lock owns it from here on (closed on failure).

    Raises:
        StudyLockedError: if another descriptor holds the lock (naming the process on Linux).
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
                holder=holder or None,
            ) from None
        except OSError as e:
            os.close(fd)
            raise StudyFileError(path, f"cannot be locked for writing: {e.strerror}") from None

    @classmethod
    def open(cls, path: Path, shown: str | os.PathLike) -> DatabaseLock:
        """Lock the existing file at ``path`` (its real path); errors name it as ``shown``."""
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
        """Unlock and close the descriptor (idempotent)."""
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


def exclusive_temp(directory: Path, prefix: str) -> tuple[int, Path]:
    """A new file ``directory/prefix<random>`` created with ``O_EXCL | O_NOFOLLOW``, mode 0666 & ~umask."""
    fd, name = tempfile.mkstemp(prefix=prefix, dir=directory)  # O_EXCL | O_NOFOLLOW, mode 0600
    try:
        os.fchmod(fd, 0o666 & ~_umask())
    except BaseException:
        os.close(fd)
        os.unlink(name)
        raise
    return fd, Path(name)


def place(tmp: Path, target: Path, *, overwrite: bool) -> None:
    """Move a finished file into place atomically; without ``overwrite`` never replace anything.

    Raises:
        FileExistsError: without ``overwrite``, if anything (even a dangling symlink) is at ``target``.
    """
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


def fsync_dir(directory: Path) -> None:
    """Make a folder's entries (a file just placed there) durable, where the file system can."""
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


def write_atomically(
    path: str | os.PathLike,
    write: Callable[[IO], None],
    *,
    overwrite: bool = True,
    text: bool = False,
    prefix: str | None = None,
) -> Path:
    """Write a file so that readers see the old one (or none) or the complete new one.

    ``write(fh)`` writes the content to ``fh``, a new file under an exclusive temporary name
    in the target's folder (:func:`exclusive_temp`); the file is then flushed and synced,
    moved onto ``path`` (:func:`place`) and the folder synced. On any failure the temporary
    file is removed and ``path`` is left as it was.

    Args:
        path: The file to write. A symlink there is replaced, never written through.
        write: Writes the content to the open file.
        overwrite: Replace a file at ``path``; ``False`` refuses (``FileExistsError``).
        text: Open the file as UTF-8 text with ``newline=""`` (``csv`` and pandas write their
            own line ends), else binary.
        prefix: The temporary name's prefix (default ``".<name>."``); a caller that cleans up
            after killed writes looks for it.

    Returns:
        ``path`` as a :class:`~pathlib.Path`.

    Raises:
        FileExistsError: without ``overwrite``, if anything is at ``path``.
        OSError: if the file cannot be written (the disk is full, the folder is read-only).
    """
    target = Path(path)
    fd, tmp = exclusive_temp(resolve(target.parent), f".{target.name}." if prefix is None else prefix)
    try:
        options = {"encoding": "utf-8", "newline": ""} if text else {}
        with os.fdopen(fd, "w" if text else "wb", **options) as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        place(tmp, target, overwrite=overwrite)
    finally:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
    fsync_dir(target.parent)
    return target


def unlink_with_siblings(path: Path) -> None:
    """Remove ``path`` and SQLite's files beside it (:data:`SIBLINGS`), those that exist."""
    for p in (path, *(Path(f"{path}{s}") for s in SIBLINGS)):
        try:
            os.unlink(p)
        except FileNotFoundError:
            pass


def remove_stale_creations(directory: Path, name: str) -> None:
    """Remove what creations of ``name`` killed midway left behind (their creator's lock is gone)."""
    prefix = f".{name}.creating-"
    try:
        entries = [e.name for e in os.scandir(directory)]
    except OSError:
        return  # the creation itself will report the folder's problem
    for entry in entries:
        if not entry.startswith(prefix) or entry.endswith(SIBLINGS):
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
        unlink_with_siblings(path)
