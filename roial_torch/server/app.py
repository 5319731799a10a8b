r"""The FastAPI application of ``roial serve``: the JSON API, the live page and its guards.

Routes only translate: a request in, one call of :class:`~roial_torch.server.study.StudyService`,
JSON out. Every error is one line ``{"error": "..."}`` with the status below, never a
traceback; the study's own errors carry the message ``roial`` prints for them.

======  ==========================================================================
status  when
======  ==========================================================================
400     a ``Host`` header that does not name this machine's loopback (a loopback server only)
401     the server has a token and the request does not send it
         (``Authorization: Bearer TOKEN``)
404     no such route (405: no such method)
409     an answer that conflicts with the records (another answer for a recorded trial,
         a trial that is not the pending one), or no suggestion: the study is complete
413     a request body larger than :data:`MAX_BODY_BYTES`
422     a bad body or query, naming the field
500     the study file is damaged, or an unexpected error (logged by the server)
503     the study cannot be written (disk full, read-only, moved): nothing was recorded
======  ==========================================================================

**Guards.** A server on a loopback address answers only requests whose ``Host`` is a
loopback name (``127.0.0.1``, ``localhost``, ``[::1]``), so that a web page in the operator's
browser cannot reach it through a DNS name of its own (DNS rebinding); a body must be sent as
``application/json`` (FastAPI's strict content type: a cross-site form cannot post an answer);
with a token, every ``/api`` request must send it, compared in constant time. Nothing a request
sends can change a setting: the acquisition and the schedule come from the study file only.

**The page.** ``/`` serves ``static/index.html``, a client of the same API (plain HTML, CSS
and JavaScript, no build step, nothing loaded from elsewhere: its Content-Security-Policy
allows this server only). ``/docs`` is an offline reference of the OpenAPI schema served at
``/openapi.json`` (FastAPI's default Swagger UI would load its scripts from a CDN).
"""

from __future__ import annotations

import secrets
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
from roial_torch.server.schema import Answer, AnswerResult, Error, Status, SuggestionOut, TrialOut
from roial_torch.server.errors import InvalidRequestError
from roial_torch.server.study import StudyService
from roial_torch.vocabulary import TrialConflictError
from roial_torch.studies.errors import StudyFileError, StudyWriteError, describe_study_error

__all__ = ["LOOPBACK_HOSTS", "MAX_BODY_BYTES", "STATIC", "create_app", "one_line"]

#: Largest request body accepted (an answer is under 100 bytes).
MAX_BODY_BYTES = 16 * 1024
#: ``Host`` names a loopback server answers to (with any port).
LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "[::1]")
#: The live page and the API reference: package data, shipped with the wheel.
STATIC = Path(__file__).resolve().parent / "static"
_PAGE_HEADERS = {
    "Content-Security-Policy": "default-src 'self'; img-src 'self' data:; base-uri 'none'; form-action 'none'; "
                               "frame-ancestors 'none'",
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    "Cache-Control": "no-cache",
}
_ERRORS = {code: {"model": Error} for code in (401, 409, 422, 503)}
_BODY_FIELDS = tuple(Answer.model_fields)


def one_line(message: str) -> str:
    """``message`` on one line (newlines and runs of spaces become one space)."""
    return " ".join(str(message).split())


def _error(status: int, message: str, headers: dict[str, str] | None = None) -> JSONResponse:
    return JSONResponse({"error": one_line(message)}, status_code=status, headers=headers)


# ---------------------------------------------------------------------- guards
class RequestGuard:
    """ASGI middleware: the ``Host`` check of a loopback server, the token and the body size limit.

    In that order, before any of the body is read: a request to ``/api`` without the server's
    token is refused with 401 whatever its body (compared in constant time). The body is then
    read here, up to ``max_body_bytes`` (a larger one is refused with 413 before the
    application sees any of it), and handed to the application whole.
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
        if secrets.compare_digest(given.encode("utf-8"), self.token.encode("utf-8")):
            return None
        problem = "missing or wrong token" if given else "this server needs its token"
        return _error(401, f"{problem}: send the header 'Authorization: Bearer TOKEN' with the token roial serve "
                      "printed", headers={"WWW-Authenticate": "Bearer"})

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
        if not self._host_allowed(scope):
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
_bearer = HTTPBearer(auto_error=False, description="The token printed by roial serve (needed when it has one).")


# ---------------------------------------------------------------------- errors
def _validation_message(request: Request, err: RequestValidationError) -> str:
    """One line naming the fields at fault (``label: must be ...; trial_index: ...``)."""
    problems: dict[str, str] = {}
    for e in err.errors():
        loc = [str(p) for p in e.get("loc", ()) if p not in ("body", "query")]
        kind = e.get("type", "")
        if kind == "json_invalid":
            return f"the body is not valid JSON ({e.get('ctx', {}).get('error', 'decode error')})"
        msg = str(e.get("msg", "invalid")).removeprefix("Value error, ")
        if not loc or kind == "model_attributes_type":
            content_type = request.headers.get("content-type", "")
            if "json" not in content_type:
                return ("the body must be a JSON object sent with the header Content-Type: application/json "
                        f"(got {content_type or 'no Content-Type'})")
            return f"the body must be a JSON object with the fields {', '.join(_BODY_FIELDS)}"
        field = loc[0]
        if kind == "extra_forbidden":
            msg = f"is not a field of an answer (the fields: {', '.join(_BODY_FIELDS)})"
        elif kind == "missing":
            msg = "is required" + (" (null declines the label)" if field == "label" else "")
        elif "got" not in msg and "input" in e:
            msg = f"{msg}, got {e['input']!r}"
        problems.setdefault(field, msg)
    return "; ".join(f"{field}: {msg}" for field, msg in problems.items())


def _add_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(RequestValidationError)
    async def invalid(request: Request, err: RequestValidationError) -> JSONResponse:
        return _error(422, _validation_message(request, err))

    @app.exception_handler(InvalidRequestError)
    async def invalid_value(request: Request, err: InvalidRequestError) -> JSONResponse:
        return _error(422, str(err))

    @app.exception_handler(TrialConflictError)
    async def conflict(request: Request, err: TrialConflictError) -> JSONResponse:
        return _error(409, str(err))

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, err: StarletteHTTPException) -> JSONResponse:
        status, headers = err.status_code, getattr(err, "headers", None)
        message = err.detail if isinstance(err.detail, str) else "error"
        if status == 404:
            message = f"no such route: {request.method} {request.url.path}"
        elif status == 405:
            allowed = (headers or {}).get("Allow", "")
            message = f"{request.method} is not a method of {request.url.path}"
            message += f" (it takes {allowed})" if allowed else ""
        elif status == 400 and request.method == "POST":  # FastAPI could not parse the body at all
            status, message = 422, "the body cannot be read as JSON (nested too deeply, or not text)"
        return _error(status, message, headers=headers)

    @app.exception_handler(StudyFileError)
    async def study_error(request: Request, err: StudyFileError) -> JSONResponse:
        message = describe_study_error(err, request.app.state.service.path)
        if isinstance(err, StudyWriteError):
            return _error(503, f"{message}; nothing was recorded")
        return _error(500, message)

    @app.exception_handler(Exception)
    async def failure(request: Request, err: Exception) -> JSONResponse:
        # Starlette raises it again after this response, so that uvicorn logs the traceback
        return _error(500, f"internal error ({type(err).__name__}): the server's log has the details")


# ---------------------------------------------------------------------- routes
def _api(service: StudyService) -> APIRouter:
    api = APIRouter(prefix="/api", dependencies=[Depends(_bearer)], responses={401: _ERRORS[401]})

    @api.get("/status", response_model=Status, summary="Progress, phase, categories and parameters")
    async def status() -> dict[str, Any]:
        return await service.status()

    @api.get("/suggestion", response_model=SuggestionOut, responses={409: _ERRORS[409]},
             summary="The pending suggestion (the same until it is answered)")
    async def suggestion() -> dict[str, Any]:
        """The action to try next, recorded in the study before it is returned. Asking again
        gives the same suggestion, also after a restart. 409 once the study is complete."""
        return await service.suggestion()

    @api.post("/trials", response_model=AnswerResult, responses={409: _ERRORS[409], 422: _ERRORS[422],
                                                                 503: _ERRORS[503]},
              summary="Record the answers to the pending trial")
    async def answer(body: Answer) -> dict[str, Any]:
        """200 once the answer is committed to the study file (an acknowledged answer is never
        lost); the same answer posted again: 200 with ``created: false``, nothing added;
        another answer to a recorded trial, or an answer to a trial that is not the pending
        one: 409 with the reason; a bad body: 422 naming the field; a study that cannot be
        written: 503, nothing recorded (post it again once the cause is fixed)."""
        return await service.answer(body.trial_index, body.label, body.preference)

    @api.get("/trials", response_model=list[TrialOut], summary="The recorded trials, in order")
    async def trials() -> list[dict[str, Any]]:
        return await service.trials()

    @api.get("/export.csv", response_class=Response, summary="The trials as roial export --csv writes them",
             responses={200: {"content": {"text/csv": {}}}})
    async def export_csv() -> Response:
        text = await service.export_csv()
        name = "".join(c if c.isalnum() or c in "-_" else "_" for c in service.path.stem) or "study"
        return Response(text, media_type="text/csv; charset=utf-8",
                        headers={"Content-Disposition": f'attachment; filename="{name}.csv"'})

    @api.get("/landscape", responses={422: _ERRORS[422]},
             summary="Posterior mean, standard deviation and ROI over two parameters")
    async def landscape(
        x: str | None = Query(None, description="Parameter of the horizontal axis (default: the first)."),
        y: str | None = Query(None, description="Parameter of the vertical axis (default: the second)."),
    ) -> dict[str, Any]:
        """Over a grid of values of ``x`` and ``y``, every other parameter at its value in the
        best predicted action: ``mean``, ``std`` and ``roi`` (rows: ``y`` values, columns: ``x``
        values; null where the pair is not an action of the space), the tried actions and the
        pending one (:func:`roial_torch.server.landscape.landscape`)."""
        return await service.landscape(x, y)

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
                    "is acknowledged; every error is one line {\"error\": \"...\"}.",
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

    app.mount("/static", StaticFiles(directory=STATIC), name="static")
    app.add_middleware(RequestGuard, max_body_bytes=max_body_bytes, allowed_hosts=allowed_hosts, token=token)
    return app
