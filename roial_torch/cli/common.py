"""What every ``roial`` subcommand shares: exit codes and the one-line error (no torch here)."""

from __future__ import annotations

__all__ = ["EXIT_FILE", "EXIT_INTERRUPTED", "EXIT_LOCKED", "EXIT_OK", "EXIT_USAGE", "CLIError", "configure_torch"]

EXIT_OK = 0
EXIT_FILE = 1
EXIT_USAGE = 2
EXIT_LOCKED = 3
EXIT_INTERRUPTED = 130


class CLIError(Exception):
    """An error shown to the user as one line, with an exit code (no traceback)."""

    def __init__(self, message: str, code: int = EXIT_FILE) -> None:
        super().__init__(message)
        self.code = code


def configure_torch() -> None:
    """Import torch with the thread count of ``ROIAL_NUM_THREADS`` (checked by ``main``; default 1)."""
    import os

    import torch

    torch.set_num_threads(int(os.environ.get("ROIAL_NUM_THREADS", "1")))
