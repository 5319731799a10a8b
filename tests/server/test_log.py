"""The server's log (:mod:`roial_torch.server.log`): one line per request, and no text a client
sent can start a line, whatever it holds (issue 29). No server is started here: the request
log's lines of a served study are checked in ``test_api.py``."""

from __future__ import annotations

import io
import logging

from roial_torch.server.log import (CONTINUATION, LOGGED_PATH_CHARS, LogFormatter, escape, request_line,
                                    request_log)

#: Characters Python (and a log reader) may take for the end of a line, and some that a
#: terminal acts on.
BREAKS = "\n\r\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029\x1b\x00"


def test_escape_leaves_printable_ascii_and_writes_everything_else_as_an_escape():
    assert escape("GET /api/status 200") == "GET /api/status 200"
    text = "x" + BREAKS + "é\\"
    escaped = escape(text)
    assert escaped.isascii() and escaped.isprintable() and len(escaped.splitlines()) == 1
    assert escaped == "x\\n\\r\\x0b\\x0c\\x1c\\x1d\\x1e\\x85\\u2028\\u2029\\x1b\\x00\\xe9\\\\"
    assert escaped.encode("ascii").decode("unicode_escape") == text  # read back exactly


def test_a_request_line_is_one_line_whatever_the_client_sent():
    forged = "/api/x\n10:00:00 roial serve: SPOOFED" + BREAKS
    line = request_line(("127.0.0.1", 5000), "GE\nT", forged, 404, 0.0123, "no such route\n10:00")
    assert len(line.splitlines()) == 1 and line.isascii() and line.isprintable()
    assert line == ("127.0.0.1:5000 GE\\nT /api/x%0A10:00:00%20roial%20serve:%20SPOOFED%0A%0D%0B%0C%1C%1D%1E%C2%85"
                    "%E2%80%A8%E2%80%A9%1B%00 404 12.3 ms refused: no such route\\n10:00")
    assert request_line(None, "GET", "/", 200, 0.001) == "- GET / 200 1.0 ms"
    assert request_line(("::1", 1), "GET", "/api/trials", None, 2.0).endswith(
        "- 2000.0 ms no reply: the client closed the connection")
    long = request_line(("h", 1), "GET", "/" + "p" * 200, 404, 0.0, "no such route")
    assert f"/{'p' * (LOGGED_PATH_CHARS - 1)}... (201 characters) 404" in long


def test_every_line_of_a_record_after_its_first_is_indented():
    stream = io.StringIO()
    handler = logging.StreamHandler(stream)
    handler.setFormatter(LogFormatter())
    log = logging.getLogger("roial_torch.server.test-log")
    log.addHandler(handler)
    log.propagate = False
    try:
        try:
            raise ValueError("a value a client sent\n10:00:00 roial serve: SPOOFED\u2028and more")
        except ValueError:
            log.exception("Exception in ASGI application")
        request_log.addHandler(handler)
        request_log.warning("%s", request_line(("127.0.0.1", 1), "GET", "/x", 404, 0.0, "no such route"))
    finally:
        request_log.removeHandler(handler)
        log.removeHandler(handler)
    lines = stream.getvalue().splitlines()
    assert " roial serve: error: Exception in ASGI application" in lines[0]
    assert lines[-1].endswith(" roial serve: 127.0.0.1:1 GET /x 404 0.0 ms refused: no such route")
    traceback = lines[1:-1]
    assert len(traceback) > 3 and all(line.startswith(CONTINUATION) for line in traceback), traceback
    assert f"{CONTINUATION}10:00:00 roial serve: SPOOFED" in traceback
