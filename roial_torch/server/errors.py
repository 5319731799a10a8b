"""The errors of ``roial serve`` beside the library's own, each with its HTTP status in
:mod:`roial_torch.server.app`: an invalid request value (422), a query parameter a route does
not take or one given twice (422). A complete study is the
session's :class:`~roial_torch.studies.errors.StudyCompleteError` (409), named here too.
:func:`quote` is how an error message shows a value the request sent: a short prefix at most."""

from __future__ import annotations

from roial_torch.checks import is_integer
from roial_torch.studies.errors import StudyCompleteError

__all__ = ["QUOTE_CHARS", "InvalidRequestError", "QueryError", "StudyCompleteError", "quote", "shorten_quoted"]

#: The most characters of a value a request sent that an error message shows.
QUOTE_CHARS = 40


def quote(value: object, limit: int = QUOTE_CHARS) -> str:
    """``repr(value)``, or its first ``limit`` characters, ``…`` and the length when it is longer:
    ``'xxxxx'… (10000 characters)``, ``12345…(5000 digits)``."""
    if isinstance(value, str):
        return repr(value) if len(value) <= limit else f"{value[:limit]!r}… ({len(value)} characters)"
    text = repr(value)
    if len(text) <= limit:
        return text
    size = f"{len(text)} digits" if is_integer(value) else f"{len(text)} characters"
    return f"{text[:limit]}… ({size})"


def shorten_quoted(message: str, values: tuple[object, ...]) -> str:
    """``message`` with the ``repr`` of each long one of ``values`` replaced by its :func:`quote`."""
    for value in values:
        text = repr(value)
        if len(text) > QUOTE_CHARS + 2:
            message = message.replace(text, quote(value))
    return message


class InvalidRequestError(ValueError):
    """A request that names something the study does not have (HTTP 422).

    Attributes:
        field: The request field at fault (``"label"``, ``"x"`` ...).
        problem: What is wrong with it.
    """

    def __init__(self, field: str, problem: str) -> None:
        self.field = field
        self.problem = problem
        super().__init__(f"{field}: {problem}")


class QueryError(InvalidRequestError):
    """A query parameter the route does not take, or one given twice (HTTP 422).

    Attributes:
        reason: The request log's short reason (names nothing the request sent).
    """

    def __init__(self, field: str, problem: str, reason: str) -> None:
        super().__init__(field, problem)
        self.reason = reason
