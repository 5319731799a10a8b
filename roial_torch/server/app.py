r"""The FastAPI application of ``roial serve``: the JSON API, the live page and its guards.

Routes only translate: a request in, one call of :class:`~roial_torch.server.study.StudyService`,
JSON out. Every error is one line ``{"error": "..."}`` with a status of :data:`STATUS_TEXT`,
never a traceback; the study's own errors carry the message ``roial`` prints for them
(:func:`~roial_torch.studies.errors.describe_study_error`). A message quotes at most
:data:`~roial_torch.server.errors.QUOTE_CHARS` characters of a value the request sent.

**Guards.** A server on a loopback address answers only requests whose ``Host`` is a
loopback name (``127.0.0.1``, ``localhost``, ``[::1]``), so that a web page in the operator's
browser cannot reach it through a DNS name of its own (DNS rebinding); a body must be sent as
``application/json`` (FastAPI's strict content type: a cross-site form cannot post an answer);
with a token, every ``/api`` request must send it, compared in constant time
(:func:`hmac.compare_digest`). Nothing a request sends can change a setting: the acquisition
and the schedule come from the study file only.

**The request log.** Every request is one line of
:data:`~roial_torch.server.log.request_log` (``roial serve`` writes it to standard error):
the client, method, path, status, duration and, when it is refused, a short reason; never a
body, a query or a header, and nothing the client sent can start a line
(:mod:`roial_torch.server.log`).

**HTTP.** ``HEAD`` of every ``GET`` route is answered as the ``GET`` without its body; a query
parameter a route does not take, or one given twice, is refused (422) as an unknown field of an
answer is; ``/favicon.ico`` is ``204 No Content`` (there is no icon), so a browser's request for
it is no refusal.

**The page.** ``/`` serves ``static/index.html``, a client of the same API (plain HTML, CSS
and JavaScript, no build step, nothing loaded from elsewhere: its Content-Security-Policy
allows this server only). ``/docs`` is an offline reference of the OpenAPI schema served at
``/openapi.json`` (FastAPI's default Swagger UI would load its scripts from a CDN).
"""

from __future__ import annotations

import hmac
import logging
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from fastapi import APIRouter, Depends, FastAPI, Query, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse, Response
from fastapi.security import HTTPBearer
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException as StarletteHTTPException

from roial_torch import __version__
from roial_torch.server.errors import (QUOTE_CHARS, InvalidRequestError, QueryError, StudyCompleteError, quote,
                                       shorten_quoted)
from roial_torch.server.log import escape, request_line, request_log
from roial_torch.server.schema import (Answer, AnswerResult, Error, Landscape, Status, SuggestionOut,
                                       TrialOut)
from roial_torch.server.study import StudyService
from roial_torch.studies.errors import StudyFileError, StudyWriteError, describe_study_error
from roial_torch.vocabulary import TrialConflictError

__all__ = ["LOOPBACK_HOSTS", "MAX_BODY_BYTES", "STATIC", "STATUS_TEXT", "create_app", "one_line", "request_log"]

#: Largest request body accepted (an answer is under 100 bytes).
MAX_BODY_BYTES = 16 * 1024
#: ``Host`` names a loopback server answers to (with any port).
LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "[::1]")
#: The live page and the API reference: package data, shipped with the wheel.
STATIC = Path(__file__).resolve().parent / "static"
_NOTE = "roial.log"  # the scope key of a dict where a handler leaves the short reason for the request log
_METHOD = "roial.method"  # the scope key of the request's own method (HEAD is served as GET)
_PAGE_HEADERS = {
    "Content-Security-Policy": "default-src 'self'; img-src 'self' data:; base-uri 'none'; form-action 'none'; "
                               "frame-ancestors 'none'",
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    "Cache-Control": "no-cache",
}
_BODY_FIELDS = tuple(Answer.model_fields)
#: The most names (unknown fields, query parameters) one message lists.
MAX_LISTED = 3
_METHODS = ("GET", "HEAD", "POST", "PUT", "PATCH", "DELETE", "OPTIONS")

#: Every error status of the API and when it is sent (the OpenAPI schema lists them per route).
STATUS_TEXT = {
    400: "The Host header is not a loopback name (127.0.0.1, localhost, [::1]), on a server that listens on "
         "a loopback address.",
    401: "The server has a token and the request does not send it as Authorization: Bearer TOKEN.",
    404: "No such route.",
    405: "No such method for the route (the Allow header lists those it takes).",
    409: "The answer conflicts with the records (another answer is recorded for the trial, or the trial is "
         "not the pending one), or the study is complete: nothing is pending.",
    413: f"The request body is larger than {MAX_BODY_BYTES} bytes (refused before it is read).",
    422: "A bad body or query, naming the field; a query parameter the route does not take, or one given twice; "
         "or a body not sent as Content-Type: application/json.",
    500: "The study file is damaged (the message roial prints for it), or an unexpected error (the server's log "
         "has the traceback).",
    503: "The study cannot be written (disk full, read-only, renamed while served): nothing was recorded; send "
         "it again once the cause is fixed.",
}
#: The statuses every /api route can return.
_EVERY_ROUTE = (400, 401, 413, 422, 500)


def _responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    return {code: {"model": Error, "description": STATUS_TEXT[code]} for code in sorted({*_EVERY_ROUTE, *codes})}


def one_line(message: str) -> str:
    """``message`` on one line (newlines and runs of spaces become one space)."""
    return " ".join(str(message).split())


def _error(status: int, message: str, headers: dict[str, str] | None = None) -> JSONResponse:
    return JSONResponse({"error": one_line(message)}, status_code=status, headers=headers)


def _note(scope: dict[str, Any], reason: str) -> None:
    """Leave ``reason`` (text of the server's, never the client's) for the request log's line."""
    scope.setdefault(_NOTE, {})["reason"] = reason


def _refuse(request: Request, status: int, message: str, reason: str,
            headers: dict[str, str] | None = None) -> JSONResponse:
    """The one-line error reply, leaving ``reason`` for the request log."""
    _note(request.scope, reason)
    return _error(status, message, headers)


# ---------------------------------------------------------------------- guards
class RequestGuard:
    """ASGI middleware: the request log, ``HEAD``, the ``Host`` check of a loopback server, the
    token and the body size limit.

    Every request, whoever answers it, is one line of :data:`request_log`, written as the end of
    its reply is sent (:func:`~roial_torch.server.log.request_line`; an unexpected error's 500
    too), so a client that has its reply finds its line in the log. A
    ``HEAD`` request is passed on as a ``GET`` and its reply's body dropped. Then, before any of
    the body is read: a request to ``/api`` without the server's token is refused with 401
    whatever its body (compared in constant time). The body is then read here, up to
    ``max_body_bytes`` (a larger one is refused with 413 before the application sees any of
    it), and handed to the application whole.
    """

    def __init__(self, app: Any, *, max_body_bytes: int, allowed_hosts: Sequence[str] | None,
                 token: str | None = None) -> None:
        self.app = app
        self.max_body_bytes = max_body_bytes
        self.allowed_hosts = None if allowed_hosts is None else {h.lower() for h in allowed_hosts}
        self.token = token

    def _token_refusal(self, scope: dict[str, Any]) -> JSONResponse | None:
        """The 401 reply to an ``/api`` request without the token, or ``None``."""
        if self.token is None or not (scope.get("path", "") + "/").startswith("/api/"):
            return None
        header = next((v.decode("latin-1") for k, v in scope.get("headers", ()) if k == b"authorization"), "")
        scheme, _, given = header.strip().partition(" ")
        given = given.strip() if scheme.lower() == "bearer" else ""
        if hmac.compare_digest(given.encode("utf-8"), self.token.encode("utf-8")):
            return None
        _note(scope, "wrong token" if given else "no token")
        problem = "missing or wrong token" if given else "this server needs its token"
        return _error(401, f"{problem}: send the header 'Authorization: Bearer TOKEN' with the server's token",
                      headers={"WWW-Authenticate": "Bearer"})

    def _host_allowed(self, scope: dict[str, Any]) -> bool:
        if self.allowed_hosts is None:
            return True
        host = next((v.decode("latin-1") for k, v in scope.get("headers", ()) if k == b"host"), "")
        name = host.rsplit(":", 1)[0] if not host.endswith("]") else host
        return name.lower() in self.allowed_hosts

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started, status, logged = time.perf_counter(), None, False
        note = scope.setdefault(_NOTE, {})
        head = scope.get("method") == "HEAD"
        # uvicorn reads the method of its own scope to send no body: the application gets a copy
        inner = {**scope, "method": "GET", _METHOD: "HEAD"} if head else scope

        def log(shown: int | None) -> None:
            nonlocal logged
            logged = True
            reason = note.get("reason") or STATUS_TEXT.get(shown or 0, "error").split(" (")[0].rstrip(".")
            line = request_line(scope.get("client"), scope.get("method", "-"), scope.get("path", ""), shown,
                                time.perf_counter() - started, reason)
            request_log.log(logging.WARNING if shown is None or shown >= 400 else logging.INFO, "%s", line)

        async def reply(message: dict[str, Any]) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
            elif message["type"] == "http.response.body":
                if head:
                    message = {**message, "body": b""}
                if not message.get("more_body", False) and not logged:
                    log(status)  # before the reply's end is sent: its line is there when the client has it
            await send(message)

        try:
            await self._guarded(inner, receive, reply)
        except Exception as err:  # the outermost middleware answers 500 and uvicorn logs the traceback
            note.setdefault("reason", f"internal error ({type(err).__name__})")
            if not logged:
                log(500 if status is None else status)
            raise
        except BaseException:  # cancelled: the client went away before the end of its reply
            if not logged:
                log(None)
            raise
        if not logged:  # no reply: the client went away before its body was read
            log(None)

    async def _guarded(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        if not self._host_allowed(scope):
            _note(scope, "Host is not a loopback name")
            await _error(400, "this server answers on its loopback address only (Host: 127.0.0.1 or localhost)")(
                scope, receive, send)
            return
        refusal = self._token_refusal(scope)
        if refusal is not None:
            await refusal(scope, receive, send)
            return
        length = next((v for k, v in scope.get("headers", ()) if k == b"content-length"), None)
        too_large = _error(413, f"the request body is larger than {self.max_body_bytes} bytes")
        if length is not None and (not length.isdigit() or int(length) > self.max_body_bytes):
            _note(scope, f"body over {self.max_body_bytes} bytes")
            await too_large(scope, receive, send)
            return
        chunks, size, more = [], 0, True
        while more:
            message = await receive()
            if message["type"] == "http.disconnect":
                return
            chunk = message.get("body", b"")
            size += len(chunk)
            if size > self.max_body_bytes:
                _note(scope, f"body over {self.max_body_bytes} bytes")
                await too_large(scope, receive, send)
                return
            chunks.append(chunk)
            more = message.get("more_body", False)
        body, delivered = b"".join(chunks), False

        async def replay() -> dict[str, Any]:
            nonlocal delivered
            if not delivered:
                delivered = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        await self.app(scope, replay, send)


#: Declares the bearer token in the OpenAPI schema; :class:`RequestGuard` checks it.
_bearer = HTTPBearer(auto_error=False, description="The token roial serve was given (needed when it has one).")


# ---------------------------------------------------------------------- errors
def _shown_name(name: str) -> str:
    """A name the request sent (a field, a query parameter) as a message shows it: as it is when
    it is a short ASCII identifier, else :func:`~roial_torch.server.errors.quote`'s bounded,
    escaped prefix."""
    return name if name.isascii() and name.isidentifier() and len(name) <= QUOTE_CHARS else quote(name)


def _listed(names: Sequence[str], most: int = MAX_LISTED) -> str:
    """``names`` (each by :func:`_shown_name`), the first ``most`` of them and how many more."""
    shown = ", ".join(_shown_name(n) for n in names[:most])
    return shown + (f" and {len(names) - most} more" if len(names) > most else "")


def _validation_message(request: Request, err: RequestValidationError) -> tuple[str, str]:
    """One line naming the fields at fault (``label: must be ...; trial_index: ...``), at most
    :data:`MAX_LISTED` of them, and the short reason of the request log (the names of the known
    fields at fault and the number of unknown ones: nothing the request sent)."""
    problems: dict[str, str] = {}
    unknown: list[str] = []
    for e in err.errors():
        loc = [str(p) for p in e.get("loc", ()) if p not in ("body", "query")]
        kind = e.get("type", "")
        if kind == "json_invalid":
            return f"the body is not valid JSON ({e.get('ctx', {}).get('error', 'decode error')})", "body not JSON"
        msg = str(e.get("msg", "invalid")).removeprefix("Value error, ")
        if not loc or kind == "model_attributes_type":
            content_type = request.headers.get("content-type", "")
            if "json" not in content_type:
                return ("the body must be a JSON object sent with the header Content-Type: application/json "
                        f"(got {quote(content_type) if content_type else 'no Content-Type'})"), "not application/json"
            return f"the body must be a JSON object with the fields {', '.join(_BODY_FIELDS)}", "body not an object"
        field = loc[0]
        if kind == "extra_forbidden":
            unknown.append(field)
            continue
        if kind == "missing":
            msg = "is required" + (" (null declines the label)" if field == "label" else "")
        elif "got" not in msg and "input" in e:
            msg = f"{msg}, got {quote(e['input'])}"
        else:
            msg = shorten_quoted(msg, (e.get("input"),))
        problems.setdefault(_shown_name(field), msg)
    parts = [f"{field}: {msg}" for field, msg in problems.items()][:MAX_LISTED]
    if unknown:
        what = "is not a field" if len(unknown) == 1 else "are not fields"
        parts.append(f"{_listed(unknown)}: {what} of an answer (the fields: {', '.join(_BODY_FIELDS)})")
    reasons = [f"invalid {', '.join(f for f in problems if f in _BODY_FIELDS) or 'body'}"] if problems else []
    if unknown:
        reasons.append(f"{len(unknown)} unknown field{'s' if len(unknown) > 1 else ''}")
    return "; ".join(parts), "; ".join(reasons)


def _unreadable_body(cause: BaseException | None) -> str:
    """Why FastAPI could not read a JSON body at all (its 400), in words."""
    if isinstance(cause, RecursionError):
        return "the body cannot be read as JSON: it is nested too deeply"
    if isinstance(cause, UnicodeDecodeError):
        return "the body cannot be read as JSON: it is not UTF-8 text"
    if isinstance(cause, ValueError) and "digits" in str(cause):
        return ("the body cannot be read as JSON: a number in it has more than 4300 digits (a trial_index or a "
                "label is a small integer)")
    return f"the body cannot be read as JSON ({type(cause).__name__ if cause else 'unreadable'})"


def _allowed_methods(app: FastAPI, scope: dict[str, Any]) -> list[str]:
    """The methods some route of ``app`` takes at the path of ``scope`` (each method is tried
    against every route, so routes of one path in different routers all count)."""
    from starlette.routing import Match

    allowed = {method for method in _METHODS
               if any(route.matches({**scope, "method": method})[0] == Match.FULL for route in app.router.routes)}
    if "GET" in allowed:
        allowed.add("HEAD")  # RequestGuard answers HEAD as GET
    return [method for method in _METHODS if method in allowed]


def _add_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(RequestValidationError)
    async def invalid(request: Request, err: RequestValidationError) -> JSONResponse:
        message, reason = _validation_message(request, err)
        return _refuse(request, 422, message, reason)

    @app.exception_handler(InvalidRequestError)
    async def invalid_value(request: Request, err: InvalidRequestError) -> JSONResponse:
        return _refuse(request, 422, str(err), err.reason if isinstance(err, QueryError) else f"invalid {err.field}")

    @app.exception_handler(TrialConflictError)
    async def conflict(request: Request, err: TrialConflictError) -> JSONResponse:
        reason = "the study is complete" if isinstance(err, StudyCompleteError) else "conflicts with the records"
        return _refuse(request, 409, str(err), reason)

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, err: StarletteHTTPException) -> JSONResponse:
        status, headers = err.status_code, dict(getattr(err, "headers", None) or {})
        message = err.detail if isinstance(err.detail, str) else "error"
        method, path = escape(request.scope.get(_METHOD, request.method)), request.url.path
        path = escape(path) if len(path) <= QUOTE_CHARS else f"{escape(path[:QUOTE_CHARS])}… ({len(path)} characters)"
        reason = message
        if status == 404:
            message, reason = f"no such route: {method} {path}", "no such route"
        elif status == 405:
            allowed = _allowed_methods(request.app, request.scope)
            headers["Allow"] = ", ".join(allowed)
            message = f"{method} is not a method of {path}" + (f" (it takes {', '.join(allowed)})" if allowed else "")
            reason = "no such method"
        elif status == 400 and err.__cause__ is not None:  # FastAPI could not read the body at all
            status, message = 422, _unreadable_body(err.__cause__)
            reason = "body not readable as JSON"
        return _refuse(request, status, message, reason, headers=headers or None)

    @app.exception_handler(StudyFileError)
    async def study_error(request: Request, err: StudyFileError) -> JSONResponse:
        message = describe_study_error(err, request.app.state.service.path)
        if isinstance(err, StudyWriteError):
            return _refuse(request, 503, f"{message}; nothing was recorded", f"cannot write ({err.cause})")
        return _refuse(request, 500, message, "study file unusable")

    @app.exception_handler(Exception)
    async def failure(request: Request, err: Exception) -> JSONResponse:
        # Starlette raises it again after this response, so that uvicorn logs the traceback
        return _refuse(request, 500, f"internal error ({type(err).__name__}): the server's log has the details",
                       f"internal error ({type(err).__name__})")


# ---------------------------------------------------------------------- routes
def _query_names(dependant: Any) -> list[str]:
    """The query parameters a route's dependant takes, its sub-dependencies' included."""
    names = [f.alias for f in dependant.query_params]
    for sub in dependant.dependencies:
        names += [n for n in _query_names(sub) if n not in names]
    return names


def _known_query(request: Request) -> None:
    """Refuse a query parameter the route does not take, or one given twice (422, naming them),
    as an unknown field of an answer is refused: nothing a request sends is silently dropped."""
    route = request.scope.get("route")
    known = _query_names(route.dependant) if hasattr(route, "dependant") else []
    given = [name for name, _ in request.query_params.multi_items()]
    names = list(dict.fromkeys(given))
    unknown = [n for n in names if n not in known]
    where = f"{request.scope.get(_METHOD, request.method)} {request.url.path}"
    if unknown:
        takes = f"its query parameters: {', '.join(known)}" if known else "it takes none"
        what = "is not a query parameter" if len(unknown) == 1 else "are not query parameters"
        raise QueryError(_listed(unknown), f"{what} of {where} ({takes})", "unknown query parameter")
    repeated = [n for n in names if given.count(n) > 1]
    if repeated:
        raise QueryError(_listed(repeated), f"given more than once; give each query parameter of {where} once",
                         "query parameter given more than once")


def _api(service: StudyService) -> APIRouter:
    api = APIRouter(prefix="/api", dependencies=[Depends(_bearer), Depends(_known_query)])

    @api.get("/status", response_model=Status, responses=_responses(),
             summary="Progress, phase, categories and parameters",
             description="How many trials are recorded of how many, the phase (training, validation or "
                         "complete), the categories and parameters of the study, and what roial status shows of "
                         "the model after the last trial. Read from a read-only connection: it answers while a "
                         "suggestion is being computed.")
    async def status() -> dict[str, Any]:
        return await service.status()

    @api.get("/suggestion", response_model=SuggestionOut, responses=_responses(409, 503),
             summary="The pending suggestion (the same until it is answered)",
             description="The action to try next, recorded in the study before it is returned. Asking again "
                         "gives the same suggestion, also after a restart. 409 once the study is complete; 503 "
                         "when a new suggestion cannot be recorded.")
    async def suggestion() -> dict[str, Any]:
        return await service.suggestion()

    @api.post("/trials", response_model=AnswerResult, responses=_responses(409, 422, 503),
              summary="Record the answers to the pending trial",
              description="200 once the answer is committed to the study file (an acknowledged answer is never "
                          "lost). The same answer posted again: 200 with created false, nothing added. Another "
                          "answer to a recorded trial, or an answer to a trial that is not the pending one: 409 "
                          "with the reason. A bad body: 422 naming the field. A study that cannot be written: "
                          "503, nothing recorded (post it again once the cause is fixed).")
    async def answer(body: Answer) -> dict[str, Any]:
        try:
            return await service.answer(body.trial_index, body.label, body.preference)
        except InvalidRequestError as err:  # a message quotes a short prefix of what was sent
            raise InvalidRequestError(err.field, shorten_quoted(err.problem, (body.label, body.preference))) from None

    @api.get("/trials", response_model=list[TrialOut], responses=_responses(),
             summary="The recorded trials, in order",
             description="Every recorded trial in the layout of roial export --json: index (from 0), "
                         "trial_number (from 1), phase, action, label, label_name, preference, timestamp and "
                         "the metadata of the suggestion that proposed it.")
    async def trials() -> list[dict[str, Any]]:
        return await service.trials()

    @api.get("/export.csv", response_class=Response, summary="The trials as roial export --csv writes them",
             description="The same bytes as the file roial export --csv writes (UTF-8, lines ended with CRLF).",
             responses={200: {"content": {"text/csv": {}}, "description": "The CSV file."}, **_responses()})
    async def export_csv() -> Response:
        text = await service.export_csv()
        name = "".join(c if c.isalnum() or c in "-_" else "_" for c in service.path.stem) or "study"
        return Response(text.encode("utf-8"), media_type="text/csv; charset=utf-8",
                        headers={"Content-Disposition": f'attachment; filename="{name}.csv"'})

    @api.get("/landscape", response_model=Landscape, responses=_responses(422),
             summary="Posterior mean, standard deviation and ROI on a slice through two parameters",
             description="Over a grid of values of x and y, every other parameter at its value in the cut: the "
                         "pending suggestion (at=pending, the default; the best predicted action once nothing is "
                         "pending) or the best predicted action (at=best). Rows are y values, columns x values; "
                         "null where the pair is not an action of the space. Tried actions, the pending one and "
                         "the best predicted one say whether they lie on the slice (each other parameter within "
                         "slice_tolerance of its range of the cut's value).")
    async def landscape(
        x: str | None = Query(None, description="Parameter of the horizontal axis (default: the first)."),
        y: str | None = Query(None, description="Parameter of the vertical axis (default: the second)."),
        at: str | None = Query(None, description="Where the slice is cut: 'pending' (the default) or 'best'."),
    ) -> dict[str, Any]:
        return await service.landscape(x, y, at)

    return api


def create_app(service: StudyService, *, token: str | None = None, allowed_hosts: Sequence[str] | None = None,
               max_body_bytes: int = MAX_BODY_BYTES) -> FastAPI:
    """The application serving ``service``.

    Args:
        service: The opened study.
        token: The token every ``/api`` request must send (``None``: none needed).
        allowed_hosts: The ``Host`` names answered (``None``: any; :data:`LOOPBACK_HOSTS` for a
            loopback server).
        max_body_bytes: The largest request body accepted.
    """
    app = FastAPI(
        title=f"roial serve: {service.about['name']}",
        version=__version__,
        description="Ask/tell API of a stored ROIAL study. Every answer is committed to the study file before it "
                    "is acknowledged; every error is one line {\"error\": \"...\"}. Besides the statuses each "
                    f"route lists, any path may answer 404 ({STATUS_TEXT[404]}) or 405 ({STATUS_TEXT[405]})",
        docs_url=None, redoc_url=None, openapi_url="/openapi.json",
    )
    app.state.service = service
    _add_error_handlers(app)
    app.include_router(_api(service))

    @app.get("/", include_in_schema=False)
    async def page() -> FileResponse:
        return FileResponse(STATIC / "index.html", headers=_PAGE_HEADERS)

    @app.get("/docs", include_in_schema=False)
    async def docs() -> FileResponse:
        return FileResponse(STATIC / "docs.html", headers=_PAGE_HEADERS)

    @app.get("/favicon.ico", include_in_schema=False)
    async def favicon() -> Response:  # no icon: a browser asks for one on every page load
        return Response(status_code=204, headers={"Cache-Control": "max-age=86400"})

    app.mount("/static", StaticFiles(directory=STATIC), name="static")
    app.add_middleware(RequestGuard, max_body_bytes=max_body_bytes, allowed_hosts=allowed_hosts, token=token)
    return app
