r"""A client of ``roial serve`` for the device's software: the standard library only (no torch).

Each method is one request of the API (``roial serve`` documents it at ``/docs``) and returns
its JSON. Errors are one line from the server, raised as :class:`StudyServerError` (with the
HTTP status), :class:`StudyConflictError` for a 409 (an answer that conflicts with the
records, or a study that is complete) and :class:`ServerUnreachableError` when no answer
came (the server is down or restarting).

Posting an answer is idempotent: the same answer to the same trial posted again is
recognised (``created`` is ``False``) and adds nothing. So when a post gets no reply (a
timeout, a restart of the server), post the same answer again; it is recorded once.

Example:
    >>> client = StudyClient("http://127.0.0.1:8765")                 # doctest: +SKIP
    >>> trial = client.suggestion()                                   # doctest: +SKIP
    >>> device.apply(trial["action"])                                 # doctest: +SKIP
    >>> client.answer(trial["trial_index"], "good",                   # doctest: +SKIP
    ...               "better" if trial["ask_preference"] else None)
"""

from __future__ import annotations

import json
import urllib.error
import urllib.parse
import urllib.request
from typing import Any

__all__ = ["ServerUnreachableError", "StudyClient", "StudyConflictError", "StudyServerError"]


class StudyServerError(Exception):
    """The server refused a request.

    Attributes:
        status: The HTTP status (``None`` when no answer came).
        message: The server's one-line message.
    """

    def __init__(self, status: int | None, message: str) -> None:
        self.status = status
        self.message = message
        super().__init__(message if status is None else f"HTTP {status}: {message}")


class StudyConflictError(StudyServerError):
    """409: another answer is recorded for the trial, the trial is not the pending one, or the
    study is complete."""


class ServerUnreachableError(StudyServerError):
    """No answer from the server (not running, restarting, or a timeout): nothing is known to be
    recorded; an answer can be posted again."""


class StudyClient:
    """The API of one ``roial serve``.

    Args:
        url: The server's base URL (what ``roial serve`` prints, without the ``/#token=...``).
        token: The server's token, when it has one.
        timeout: Seconds to wait for each reply.
    """

    def __init__(self, url: str = "http://127.0.0.1:8765", *, token: str | None = None, timeout: float = 30.0) -> None:
        self.url = url.rstrip("/")
        self.token = token
        self.timeout = timeout
        # The study's server is addressed directly, never through a proxy of the environment.
        self._opener = urllib.request.build_opener(urllib.request.ProxyHandler({}))

    def _request(self, method: str, path: str, body: Any = None, *, text: bool = False) -> Any:
        headers = {"Accept": "text/csv" if text else "application/json"}
        data = None
        if body is not None:
            data = json.dumps(body).encode("utf-8")
            headers["Content-Type"] = "application/json"
        if self.token is not None:
            headers["Authorization"] = f"Bearer {self.token}"
        request = urllib.request.Request(self.url + path, data=data, headers=headers, method=method)
        try:
            with self._opener.open(request, timeout=self.timeout) as reply:
                payload = reply.read()
        except urllib.error.HTTPError as e:
            raw = e.read()
            e.close()
            try:
                message = json.loads(raw)["error"]
            except (ValueError, KeyError, TypeError):
                message = raw.decode("utf-8", errors="replace").strip() or e.reason
            kind = StudyConflictError if e.code == 409 else StudyServerError
            raise kind(e.code, str(message)) from None
        except (urllib.error.URLError, OSError) as e:
            reason = getattr(e, "reason", e)
            raise ServerUnreachableError(None, f"no answer from {self.url}: {reason}") from None
        return payload.decode("utf-8") if text else json.loads(payload)

    def status(self) -> dict[str, Any]:
        """``GET /api/status``: name, ``num_trials``, phase, training/validation counts, categories,
        parameters and the last model summary."""
        return self._request("GET", "/api/status")

    def suggestion(self) -> dict[str, Any]:
        """``GET /api/suggestion``: the pending trial (``trial_index``, ``action``, ``phase``,
        ``ask_preference`` ...), the same until it is answered.

        Raises:
            StudyConflictError: when the study is complete.
        """
        return self._request("GET", "/api/suggestion")

    def answer(self, trial_index: int, label: int | str | None, preference: str | None = None) -> dict[str, Any]:
        """``POST /api/trials``: record the answers to trial ``trial_index``.

        Args:
            trial_index: The suggestion's ``trial_index``.
            label: Label ``0..r-1``, a category name, or ``None`` (declined).
            preference: ``"better"`` / ``"worse"`` than the previous action, or ``None``.

        Returns:
            ``{"created": bool, "trial": {...}}``, once the answer is committed to the study.

        Raises:
            StudyConflictError: another answer is recorded for this trial, or it is not the
                pending one.
            StudyServerError: 422 (an invalid answer, the field named), 503 (the study cannot
                be written: nothing recorded) ...
        """
        return self._request("POST", "/api/trials",
                             {"trial_index": trial_index, "label": label, "preference": preference})

    def trials(self) -> list[dict[str, Any]]:
        """``GET /api/trials``: the recorded trials, in order."""
        return self._request("GET", "/api/trials")

    def export_csv(self) -> str:
        """``GET /api/export.csv``: the trials as ``roial export --csv`` writes them."""
        return self._request("GET", "/api/export.csv", text=True)

    def landscape(self, x: str | None = None, y: str | None = None, at: str | None = None) -> dict[str, Any]:
        """``GET /api/landscape``: posterior mean, standard deviation and ROI over parameters
        ``x`` and ``y`` (default: the first two), every other parameter at its value in the
        pending suggestion (``at="pending"``, the default) or the best predicted action
        (``at="best"``)."""
        query = urllib.parse.urlencode({k: v for k, v in (("x", x), ("y", y), ("at", at)) if v is not None})
        return self._request("GET", "/api/landscape" + (f"?{query}" if query else ""))
