r"""The server's log: one line per request, and nothing a client sent can start a line.

**The request log** (:data:`request_log`) has one line per request, written as the end of its
reply is sent (so a client that has its reply finds its line):

.. code-block:: text

    2026-12-23 10:00:00,123 roial serve: 127.0.0.1:50312 GET /api/status 200 3.1 ms
    2026-12-23 10:00:00,456 roial serve: 127.0.0.1:50312 DELETE /api/trials 405 1.2 ms refused: no such method

the client's address, the method, the path (its first :data:`LOGGED_PATH_CHARS` characters,
without the query, percent-encoded as in a URL: ``/api/x%0A10:00``), the status (``-`` when the
client went away before a reply), the time from the request to its reply's last part, and for
a status of 400 or more ``refused:`` and a short reason that names no value the request sent.
Never a body, a query, a header (so never the token). The method and the path are the only
text of the client's in it, and neither can break the line: the path is percent-encoded (no
space either), and :func:`escape` writes each character of the method (and of the reason) that
is not printable ASCII as an escape (``\n``, ``\x1b``, ``\u2028``).

**Every record** of the server's loggers (the request log, the study's warnings, uvicorn's
errors with their tracebacks) goes through :class:`LogFormatter`: a record of several lines has
every line after its first indented by ``    | ``, so no text in it can start a line that
looks like one of the server's own. :func:`write_log_to` sends all of them to a stream
(``roial serve``: standard error).
"""

from __future__ import annotations

import logging
from typing import Any, TextIO
from urllib.parse import quote

__all__ = ["CONTINUATION", "LOGGED_PATH_CHARS", "PATH_SAFE", "LogFormatter", "escape", "request_line",
           "request_log", "write_log_to"]

#: One line per request (see the module docstring).
request_log = logging.getLogger("roial_torch.server.requests")
#: The most characters of a path the request log shows.
LOGGED_PATH_CHARS = 80
#: The characters of a path left as they are in the log (RFC 3986's of a path segment, and ``/``).
PATH_SAFE = "/:@!$&'()*+,;=-._~"
#: What starts every line of a record after its first (a traceback's).
CONTINUATION = "    | "
#: The loggers :func:`write_log_to` writes: the server's own (the request log is one of them)
#: and uvicorn's (its errors, with the traceback of an unexpected one).
_LOGGERS = ("roial_torch.server", "uvicorn")


def escape(text: str) -> str:
    r"""``text`` with every character that is not printable ASCII written as a Python escape
    (``\n``, ``\x1b``, ``\u2028``) and every backslash doubled: printable ASCII on one line,
    from which the text can be read back exactly.

    Example:
        >>> escape("x\n10:00:00 roial serve: SPOOFED")
        'x\\n10:00:00 roial serve: SPOOFED'
    """
    out = []
    for c in text:
        if c == "\\":
            out.append("\\\\")
        elif " " <= c <= "~":
            out.append(c)
        else:
            out.append(c.encode("unicode_escape").decode("ascii"))
    return "".join(out)


def request_line(client: tuple[str, int] | None, method: str, path: str, status: int | None, seconds: float,
                 reason: str | None = None) -> str:
    """The request log's line of one request (see the module docstring).

    Args:
        client: The client's ``(host, port)``, if known.
        method: The request's method.
        path: The request's path (no query), as the application reads it (percent-decoded).
        status: The reply's status, ``None`` when no reply was sent.
        seconds: From the request to the end of its reply.
        reason: Why a request with a status of 400 or more was refused (text of the server's,
            escaped all the same).
    """
    who = f"{client[0]}:{client[1]}" if client else "-"
    shown = quote(path[:LOGGED_PATH_CHARS], safe=PATH_SAFE, errors="backslashreplace")
    if len(path) > LOGGED_PATH_CHARS:
        shown += f"... ({len(path)} characters)"
    line = f"{escape(who)} {escape(method)} {shown} {'-' if status is None else status} {seconds * 1000:.1f} ms"
    if status is None:
        return line + " no reply: the client closed the connection"
    if status >= 400:
        return line + f" refused: {escape(reason or 'error')}"
    return line


class LogFormatter(logging.Formatter):
    """``TIME roial serve: MESSAGE`` (``TIME roial serve: warning: MESSAGE`` for a record of
    another logger than the request log), every line after the first (a traceback's) indented
    by :data:`CONTINUATION`."""

    def __init__(self) -> None:
        super().__init__("%(asctime)s roial serve: %(message)s")

    def format(self, record: logging.LogRecord) -> str:
        text = super().format(record)
        if record.name != request_log.name:
            head, _, rest = text.partition(" roial serve: ")
            text = f"{head} roial serve: {record.levelname.lower()}: {rest}"
        first, *more = text.splitlines() or [""]
        return "\n".join([first, *(CONTINUATION + line for line in more)])


def write_log_to(stream: TextIO) -> logging.Handler:
    """Write the request log and the server's other records (see the module docstring) to
    ``stream``, each through :class:`LogFormatter`; returns the handler."""
    handler = logging.StreamHandler(stream)
    handler.setFormatter(LogFormatter())
    for name in _LOGGERS:
        logger: Any = logging.getLogger(name)
        logger.handlers = [handler]
        logger.propagate = False
    logging.getLogger("roial_torch.server").setLevel(logging.INFO)
    request_log.setLevel(logging.INFO)
    return handler
