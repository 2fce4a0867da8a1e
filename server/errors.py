"""Exception handlers: every error a client can cause becomes a 4xx with a message a person can act on."""

from __future__ import annotations

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from lidarbench.pipeline.diagnostics import InputError
from lidarbench.pipeline.errors import LidarbenchError, UnknownNameError
from lidarbench.pipeline.evaluation.errors import EvaluationError
from lidarbench.server.jobs.store import JobStateError
from lidarbench.server.scoring import NotScorable
from lidarbench.server.submitting import DuplicateSubmission, FieldErrors, LimitExceeded, NotAllowed
from lidarbench.server.templating import render
from sqlalchemy.exc import TimeoutError as PoolTimeout
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import ClientDisconnect


def _json(status: int, detail: str, errors: list[dict[str, object]] | None = None,
          request: Request | None = None, headers: dict[str, str] | None = None) -> Response:
    if request is not None and _wants_html(request):
        return render(request, "error.html", status, headers, status=status, detail=detail)
    return JSONResponse({"detail": detail, "errors": errors or []}, status_code=status, headers=headers)


def _wants_html(request: Request) -> bool:
    """Pages get an HTML error page; the API (and clients that do not ask for HTML) get JSON."""
    path = request.url.path
    return not path.startswith(("/api", "/docs", "/openapi", "/static")) and "text/html" in request.headers.get(
        "accept", "")


def _validation(request: Request, exc: Exception) -> Response:
    assert isinstance(exc, RequestValidationError)
    errors = []
    for e in exc.errors():
        where = ".".join(str(p) for p in e.get("loc", ()) if p not in ("body", "query", "path", "form"))
        errors.append({"field": where, "message": e.get("msg", "invalid")})
    text = "; ".join(f"{e['field'] or 'request'}: {e['message']}" for e in errors)
    return _json(422, f"invalid request: {text}", errors, request)


# The HTTP status of every user-facing error, most specific class first; any other LidarbenchError is a 422.
STATUS: tuple[tuple[type[LidarbenchError], int], ...] = (
    (InputError, 422),
    (FieldErrors, 422),
    (LimitExceeded, 429),
    (NotAllowed, 403),
    (JobStateError, 409),
    (NotScorable, 409),
    (EvaluationError, 409),  # valid files that cannot be scored as asked, as NotScorable
    (UnknownNameError, 404),
    (LidarbenchError, 422),
)


def status_of(exc: LidarbenchError) -> int:
    return next(status for cls, status in STATUS if isinstance(exc, cls))


def _domain(request: Request, exc: Exception) -> Response:
    """Errors with per-line or per-field details answer JSON (the upload form reads them); the others an
    HTML page to a browser."""
    assert isinstance(exc, LidarbenchError)
    if isinstance(exc, InputError):
        return _json(422, str(exc), [f.to_dict() for f in exc.findings])
    if isinstance(exc, FieldErrors):
        errors: list[dict[str, object]] = [{"field": k, "message": v} for k, v in exc.fields.items()]
        errors += [{"field": "file", **line} for line in exc.lines]
        return _json(422, str(exc), errors)
    headers = {"Retry-After": str(exc.retry_after)} if isinstance(exc, LimitExceeded) else None
    return _json(status_of(exc), str(exc), None, request, headers)


def _duplicate(request: Request, exc: Exception) -> Response:
    assert isinstance(exc, DuplicateSubmission)
    return _json(409, str(exc), [{"field": "file", "message": str(exc), "submission_id": exc.submission_id,
                                  "submission_url": exc.url}], request)


def _http(request: Request, exc: Exception) -> Response:
    assert isinstance(exc, StarletteHTTPException)
    detail = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
    if exc.status_code == 404 and detail == "Not Found":
        detail = "no such page or API route; the API is described at /docs"
    if exc.status_code == 405:
        detail = "this route does not accept that HTTP method; see /docs for the methods it takes"
    return _json(exc.status_code, detail, None, request, getattr(exc, "headers", None))


def _busy(request: Request, exc: Exception) -> Response:
    """No database connection came free in time: the server is overloaded, not the request wrong."""
    return _json(503, "the server is busy; try again in a few seconds", None, request, {"Retry-After": "5"})


def _gone(_: Request, exc: Exception) -> Response:
    """The client went away mid-request (or was cut off by the read deadline): nobody reads this answer."""
    return Response(status_code=400)


def install(app: FastAPI) -> None:
    app.add_exception_handler(RequestValidationError, _validation)
    app.add_exception_handler(LidarbenchError, _domain)
    app.add_exception_handler(StarletteHTTPException, _http)
    app.add_exception_handler(PoolTimeout, _busy)
    app.add_exception_handler(ClientDisconnect, _gone)
    app.add_exception_handler(DuplicateSubmission, _duplicate)
