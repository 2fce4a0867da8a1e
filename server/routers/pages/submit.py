"""The upload form: every problem shown next to its field, the file's failing lines in a table."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import HTMLResponse, JSONResponse, RedirectResponse, Response
from lidarbench.pipeline.benchmark.suggest import Span, suggest_sequence
from lidarbench.pipeline.diagnostics import InputError
from lidarbench.server.catalog import Catalog, lidar_keys
from lidarbench.server.deps import CatalogDep, SessionDep, SettingsDep, request_user, start_login, token_login
from lidarbench.server.forms import meta_from_fields, read_limited
from lidarbench.server.models import User
from lidarbench.server.page_deps import PageUser
from lidarbench.server.schemas import SubmissionMeta
from lidarbench.server.scoring import FRAMES, Upload, read_upload
from lidarbench.server.submitting import (
    DuplicateSubmission,
    FieldErrors,
    LimitExceeded,
    create_submission,
    file_errors,
)
from lidarbench.server.templating import render

router = APIRouter(tags=["pages"])


def _form_context(catalog: Catalog, values: dict[str, Any], user: User | None) -> dict[str, Any]:
    from lidarbench.pipeline.trajectory.formats import FORMAT_NAMES

    manifest = catalog.manifest
    return dict(values=values, user=user, sequences=[s for s in catalog.sequences if s.ground_truth.files],
                sensors=[manifest.sensor(k) for k in lidar_keys(manifest)], frames=FRAMES, formats=FORMAT_NAMES,
                errors={}, lines=[], duplicate=None)


@router.get("/submit", response_class=HTMLResponse)
def submit_form(request: Request, user: PageUser, catalog: CatalogDep, sequence: str = "") -> HTMLResponse:
    ctx = _form_context(catalog, {"sequence": sequence, "frame": "sensor", "sensor": "OS0"}, user)
    return render(request, "submit.html", **ctx)


@router.post("/submit/suggest")
async def suggest(request: Request, catalog: CatalogDep, settings: SettingsDep) -> JSONResponse:
    """The sequence whose ground-truth time span the file's stamps fall in (the form asks before the user
    picks one). Any problem with the file is left to the upload itself: no suggestion, and why."""
    form = await request.form()
    try:
        filename, data = await read_limited(form.get("file"), settings.max_upload_bytes)
        trajectory, _, _ = await run_in_threadpool(read_upload, Upload(data, filename, None, "OS0", "sensor"))
    except (FieldErrors, InputError, ValueError) as e:
        return JSONResponse({"sequence": None, "reason": str(e)[:300]})
    if not trajectory.has_stamps or len(trajectory) == 0:
        return JSONResponse({"sequence": None, "reason": "the file has no time stamps (e.g. KITTI): pick the sequence"})
    start, end = float(trajectory.stamps[0]), float(trajectory.stamps[-1])
    spans = await run_in_threadpool(_spans, catalog)
    found = suggest_sequence(start, end, spans)
    if found is None:
        return JSONResponse({"sequence": None, "start": start, "end": end,
                             "reason": "the stamps fall in no sequence's ground-truth span: pick the sequence"})
    return JSONResponse({"sequence": found.sequence, "overlap": found.overlap, "start": start, "end": end})


def _spans(catalog: Catalog) -> list[Span]:
    out = []
    for seq in catalog.sequences:
        if not seq.ground_truth.files:
            continue
        try:
            gt = catalog.benchmark(seq.name).ground_truth.load()
        except (OSError, ValueError):  # a twin folder removed meanwhile: not a candidate
            continue
        if len(gt):
            out.append(Span(seq.name, float(gt.stamps[0]), float(gt.stamps[-1])))
    return out


@router.post("/submit", response_class=HTMLResponse)
async def submit_post(request: Request, session: SessionDep, settings: SettingsDep,
                      catalog: CatalogDep) -> Response:
    form = await request.form()
    values = {k: v for k, v in form.items() if isinstance(v, str) and k != "token"}  # never written back
    # A token typed into the form wins over the login session (and logs the browser in, see below).
    token = str(form.get("token") or "").strip() or None
    user = token_login(request, session, token) if token else request_user(request, session)
    ctx = _form_context(catalog, values, user)
    try:
        meta, filename, data = await _checked_form(form, values, token, user, settings.max_upload_bytes)
        sub = await run_in_threadpool(create_submission, session, settings, catalog.manifest, user, meta, filename,
                                      data)
    except FieldErrors as e:
        return render(request, "submit.html", status_code=422, **{**ctx, "errors": e.fields, "lines": e.lines})
    except LimitExceeded as e:
        return render(request, "submit.html", status_code=429, **{**ctx, "errors": {"form": str(e)}})
    except DuplicateSubmission as e:
        return render(request, "submit.html", status_code=409, **{**ctx, "errors": {"file": str(e)},
                                                                  "duplicate": e.url})
    response = RedirectResponse(f"/submissions/{sub.id}", status_code=303)
    if token:
        start_login(request, response, session, settings, user)
    return response


async def _checked_form(form: Any, values: dict[str, str], token: str | None, user: User | None,
                        max_bytes: int) -> tuple[SubmissionMeta, str, bytes]:
    """Every problem of the form at once: fields, token, and the file's failing lines."""
    errors: dict[str, str] = {}
    lines: list[dict[str, Any]] = []
    meta = filename = data = None
    if user is None:
        errors["token"] = ("a valid API token is needed (ask an admin: `lidarbench user add NAME`)" if token
                           else "paste your API token, or log in first")
    try:
        meta = meta_from_fields(values)
    except FieldErrors as e:
        errors.update(e.fields)
    try:
        filename, data = await read_limited(form.get("file"), max_bytes)
    except FieldErrors as e:
        errors.update(e.fields)
    if errors and data is not None and filename is not None:
        try:
            read_upload(Upload(data, filename, values.get("format") or None, "OS0", "sensor"))
        except InputError as e:
            found = file_errors(e, data)
            errors.update(found.fields)
            lines = found.lines
        except ValueError:  # an unknown format name: already reported on its field
            pass
    if errors or meta is None or data is None or filename is None:
        raise FieldErrors(errors, lines)
    return meta, filename, data
