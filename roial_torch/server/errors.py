"""The errors of ``roial serve`` beside the library's own, each with its HTTP status in
:mod:`roial_torch.server.app`: an invalid request value (422). A complete study is the
session's :class:`~roial_torch.studies.errors.StudyCompleteError` (409), named here too."""

from __future__ import annotations

from roial_torch.studies.errors import StudyCompleteError

__all__ = ["InvalidRequestError", "StudyCompleteError"]


class InvalidRequestError(ValueError):
    """A request that names something the study does not have (HTTP 422).

    Attributes:
        field: The request field at fault (``"label"``, ``"x"`` ...).
    """

    def __init__(self, field: str, problem: str) -> None:
        self.field = field
        super().__init__(f"{field}: {problem}")
