"""Exception handlers: every error a client can cause becomes a 4xx with a message a person can act on."""

from __future__ import annotations

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from lidarbench.pipeline.diagnostics import InputError
from lidarbench.server.jobs.store import JobStateError
from lidarbench.server.scoring import NotScorable
from lidarbench.server.submitting import DuplicateSubmission, FieldErrors, LimitExceeded, NotAllowed
from lidarbench.server.templating import render
from starlette.exceptions import HTTPException as StarletteHTTPException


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


def _input_error(_: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, InputError)
    return _json(422, str(exc), [f.to_dict() for f in exc.findings])


def _field_errors(_: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, FieldErrors)
    errors: list[dict[str, object]] = [{"field": k, "message": v} for k, v in exc.fields.items()]
    errors += [{"field": "file", **line} for line in exc.lines]
    return _json(422, str(exc), errors)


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


def install(app: FastAPI) -> None:
    app.add_exception_handler(RequestValidationError, _validation)
    app.add_exception_handler(InputError, _input_error)
    app.add_exception_handler(FieldErrors, _field_errors)
    app.add_exception_handler(StarletteHTTPException, _http)
    app.add_exception_handler(LimitExceeded, lambda r, e: _json(429, str(e), None, r))
    app.add_exception_handler(NotAllowed, lambda r, e: _json(403, str(e), None, r))
    app.add_exception_handler(JobStateError, lambda r, e: _json(409, str(e), None, r))
    app.add_exception_handler(DuplicateSubmission, _duplicate)
    app.add_exception_handler(NotScorable, lambda r, e: _json(409, str(e), None, r))
