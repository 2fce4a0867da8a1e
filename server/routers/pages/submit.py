"""The upload form: every problem shown next to its field, the file's failing lines in a table."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import HTMLResponse, RedirectResponse, Response
from lidarbench.pipeline.diagnostics import InputError
from lidarbench.server.accounts import user_for_token
from lidarbench.server.catalog import Catalog, lidar_keys
from lidarbench.server.deps import TOKEN_COOKIE, CatalogDep, SessionDep, SettingsDep, request_token
from lidarbench.server.forms import meta_from_fields, read_limited
from lidarbench.server.models import User
from lidarbench.server.page_deps import PageUser
from lidarbench.server.schemas import SubmissionMeta
from lidarbench.server.scoring import FRAMES, Upload, read_upload
from lidarbench.server.submitting import FieldErrors, LimitExceeded, create_submission, file_errors
from lidarbench.server.templating import render

router = APIRouter(tags=["pages"])


def _form_context(catalog: Catalog, values: dict[str, Any], user: User | None) -> dict[str, Any]:
    from lidarbench.pipeline.trajectory.formats import FORMAT_NAMES

    manifest = catalog.manifest
    return dict(values=values, user=user, sequences=[s for s in catalog.sequences if s.ground_truth.files],
                sensors=[manifest.sensor(k) for k in lidar_keys(manifest)], frames=FRAMES, formats=FORMAT_NAMES,
                errors={}, lines=[])


@router.get("/submit", response_class=HTMLResponse)
def submit_form(request: Request, user: PageUser, catalog: CatalogDep, sequence: str = "") -> HTMLResponse:
    ctx = _form_context(catalog, {"sequence": sequence, "frame": "sensor"}, user)
    return render(request, "submit.html", **ctx)


@router.post("/submit", response_class=HTMLResponse)
async def submit_post(request: Request, session: SessionDep, settings: SettingsDep,
                      catalog: CatalogDep) -> Response:
    form = await request.form()
    values = {k: v for k, v in form.items() if isinstance(v, str)}
    # A token typed into the form wins over the login cookie (and logs the browser in, see below).
    token = (values.get("token") or "").strip() or request_token(request)
    user = user_for_token(session, token) if token else None
    ctx = _form_context(catalog, values, user)
    try:
        meta, filename, data = await _checked_form(form, values, token, user, settings.max_upload_bytes)
        sub = await run_in_threadpool(create_submission, session, settings, catalog.manifest, user, meta, filename,
                                      data)
    except FieldErrors as e:
        return render(request, "submit.html", status_code=422, **{**ctx, "errors": e.fields, "lines": e.lines})
    except LimitExceeded as e:
        return render(request, "submit.html", status_code=429, **{**ctx, "errors": {"form": str(e)}})
    response = RedirectResponse(f"/submissions/{sub.id}", status_code=303)
    if values.get("token"):
        response.set_cookie(TOKEN_COOKIE, values["token"].strip(), httponly=True, samesite="lax")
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
