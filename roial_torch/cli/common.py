"""What every ``roial`` subcommand shares: exit codes, the one-line error and opening a study (no torch here).

Exit codes (also in ``roial --help``):

===  ===================================================================================
0    success, or stopped by the user (``q``, end of input)
1    the study file is unusable (missing, damaged, not a study) or an output file cannot be
     written
2    bad arguments or study file (TOML)
3    the study is open for writing by another process
4    the study cannot be written (read-only, disk full, moved while open): the pending
     trial's answer was not recorded
130  interrupted (Ctrl-C)
141  the output was closed early (``roial status s.db | head -1``)
===  ===================================================================================
"""

from __future__ import annotations

import os

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from roial_torch.studies import StudyStore

__all__ = [
    "EXIT_BROKEN_PIPE",
    "EXIT_CANNOT_WRITE",
    "EXIT_FILE",
    "EXIT_INTERRUPTED",
    "EXIT_LOCKED",
    "EXIT_OK",
    "EXIT_USAGE",
    "CLIError",
    "configure_torch",
    "describe_library_error",
    "open_store",
]

EXIT_OK = 0
EXIT_FILE = 1
EXIT_USAGE = 2
EXIT_LOCKED = 3
EXIT_CANNOT_WRITE = 4
EXIT_INTERRUPTED = 130
EXIT_BROKEN_PIPE = 141

#: One line per exit code, for ``roial --help``.
EXIT_CODES = (
    "exit codes: 0 done or stopped by the user, 1 unusable study or output file, 2 bad arguments or study "
    "file, 3 study locked by another process, 4 study cannot be written (answer not recorded), "
    "130 interrupted, 141 output closed"
)


class CLIError(Exception):
    """An error shown to the user as one line, with an exit code (no traceback)."""

    def __init__(self, message: str, code: int = EXIT_FILE) -> None:
        super().__init__(message)
        self.code = code


def configure_torch() -> None:
    """Import torch with the thread count of ``ROIAL_NUM_THREADS`` (checked by ``main``; default 1)."""
    import torch

    torch.set_num_threads(int(os.environ.get("ROIAL_NUM_THREADS", "1")))


def describe_library_error(err: BaseException, study: str) -> tuple[str, int] | None:
    """The one-line message (:func:`~roial_torch.studies.errors.describe_study_error`) and exit
    code of a library error the command line expects, else ``None``."""
    from roial_torch.studies.errors import (StudyConfigError, StudyLockedError, StudyWriteError,
                                            describe_study_error)

    message = describe_study_error(err, study)
    if message is None:
        return None
    if isinstance(err, StudyLockedError):
        return message, EXIT_LOCKED
    if isinstance(err, StudyWriteError):
        return message, EXIT_CANNOT_WRITE
    if isinstance(err, StudyConfigError):
        return message, EXIT_USAGE
    return message, EXIT_FILE


def open_store(path: str, *, writable: bool) -> StudyStore:
    """:meth:`StudyStore.open`, its errors as :class:`CLIError` with their exit codes."""
    from roial_torch.studies import StudyConfigError, StudyFileError, StudyStore

    try:
        return StudyStore.open(path, writable=writable)
    except FileNotFoundError as e:
        raise CLIError(str(e), EXIT_FILE) from None
    except (StudyFileError, StudyConfigError) as e:
        message, code = describe_library_error(e, path)
        raise CLIError(message, code) from None
    except OSError as e:
        raise CLIError(f"{path}: cannot open: {e.strerror or e}", EXIT_FILE) from None
