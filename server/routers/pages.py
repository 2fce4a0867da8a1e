"""HTML pages: leaderboard, submission page, upload form, login, my submissions. Usable without
JavaScript (forms, links, server-rendered SVG); leaderboard.js adds client-side sorting."""

from __future__ import annotations

from typing import Any
from urllib.parse import urlencode

import numpy as np
from fastapi import APIRouter, HTTPException, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import HTMLResponse, RedirectResponse, Response
from lidarbench.pipeline.diagnostics import InputError
from lidarbench.server import leaderboard as lb
from lidarbench.server import svg
from lidarbench.server.accounts import user_for_token
from lidarbench.server.catalog import Catalog, hidden_sequences, lidar_keys
from lidarbench.server.deps import TOKEN_COOKIE, CatalogDep, IdPath, SessionDep, SettingsDep, request_token
from lidarbench.server.forms import meta_from_fields, read_limited
from lidarbench.server.models import User
from lidarbench.server.pages import templates
from lidarbench.server.routers.leaderboard import parse_query, row_out
from lidarbench.server.schemas import SubmissionMeta
from lidarbench.server.scoring import FRAMES, Upload, read_upload
from lidarbench.server.submitting import (
    FieldErrors,
    LimitExceeded,
    NotAllowed,
    check_owner,
    create_submission,
    file_errors,
    list_for,
    soft_delete,
)
from lidarbench.server.views import submission_or_404, submission_out

router = APIRouter(tags=["pages"], include_in_schema=False)
TEMPLATES = templates()
ENVIRONMENTS = ("indoor", "forest", "road")
MODALITIES = ("spinning", "solid-state")


def page_user(request: Request, session: SessionDep) -> User | None:
    token = request_token(request)
    return user_for_token(session, token) if token else None


def render(request: Request, name: str, status: int = 200, **context: Any) -> HTMLResponse:
    return TEMPLATES.TemplateResponse(request, name, context, status_code=status)


@router.get("/", response_class=HTMLResponse)
@router.get("/leaderboard", response_class=HTMLResponse)
def leaderboard_page(request: Request, session: SessionDep, settings: SettingsDep, catalog: CatalogDep,
                     sequence: str = lb.OVERALL, environment: str = "", modality: str = "", sort: str = "ape_mean",
                     order: str = "asc", platform: str = "Intel PC") -> HTMLResponse:
    if environment and environment not in ENVIRONMENTS:
        raise HTTPException(422, f"environment must be one of {', '.join(ENVIRONMENTS)}")
    if modality and modality not in MODALITIES:
        raise HTTPException(422, f"modality must be one of {', '.join(MODALITIES)}")
    if sort not in lb.SORTABLE:
        raise HTTPException(422, f"sort must be one of {', '.join(lb.SORTABLE)}")
    if order not in ("asc", "desc"):
        raise HTTPException(422, "order must be asc or desc")
    q = parse_query(catalog, sequence, environment, modality, sort, order, platform)
    names, rows = lb.build(session, catalog, q)
    base = {"sequence": q.sequence, "environment": environment, "modality": modality, "platform": platform}

    def sort_link(column: str) -> str:
        flip = "desc" if q.sort == column and q.order == "asc" else "asc"
        return "/leaderboard?" + urlencode({**{k: v for k, v in base.items() if v}, "sort": column, "order": flip})

    choices = [lb.OVERALL] + [s.name for s in catalog.sequences if s.ground_truth.files]
    return render(request, "leaderboard.html", q=q, rows=[(r, row_out(r, settings)) for r in rows], names=names,
                  choices=choices, environments=ENVIRONMENTS, modalities=MODALITIES, platforms=lb.PLATFORMS,
                  sort_link=sort_link, user=page_user(request, session),
                  viewer=bool(settings.viewer_url), is_seq=q.sequence != lb.OVERALL,
                  measured_tables=lb.measured_tables(settings.data_dir))


@router.get("/submissions/{submission_id}", response_class=HTMLResponse)
def submission_page(submission_id: IdPath, request: Request, session: SessionDep, settings: SettingsDep,
                    catalog: CatalogDep) -> HTMLResponse:
    sub = submission_or_404(session, submission_id)
    hidden = sub.sequence.lower() in hidden_sequences(session)
    plots = {}
    score = sub.score or {}
    if not hidden and score.get("errors"):
        stamps, errors = np.asarray(score["stamps"]), np.asarray(score["errors"])
        plots["errors"] = svg.error_over_time(stamps, errors)
        plots["paths"] = svg.xy_paths(np.asarray(score["ref_positions"]), np.asarray(score["est_positions"]))
    user = page_user(request, session)
    can_edit = user is not None and (user.is_admin or user.id == sub.user_id)
    stats = {k: score.get(k) for k in ("rmse", "mean", "median", "std", "min", "max")}
    return render(request, "submission.html", sub=sub, out=submission_out(sub, settings), hidden=hidden,
                  plots=plots, stats=stats, score=score, user=user, can_edit=can_edit,
                  seq=catalog.find(sub.sequence))  # None once a twin's folder is gone


def _form_context(catalog: Catalog, values: dict[str, Any], user: User | None) -> dict[str, Any]:
    from lidarbench.pipeline.trajectory.formats import FORMAT_NAMES

    manifest = catalog.manifest
    return dict(values=values, user=user, sequences=[s for s in catalog.sequences if s.ground_truth.files],
                sensors=[manifest.sensor(k) for k in lidar_keys(manifest)], frames=FRAMES, formats=FORMAT_NAMES,
                errors={}, lines=[])


@router.get("/submit", response_class=HTMLResponse)
def submit_form(request: Request, session: SessionDep, catalog: CatalogDep, sequence: str = "") -> HTMLResponse:
    ctx = _form_context(catalog, {"sequence": sequence, "frame": "sensor"}, page_user(request, session))
    return render(request, "submit.html", **ctx)


@router.post("/submit", response_class=HTMLResponse)
async def submit_post(request: Request, session: SessionDep, settings: SettingsDep,
                      catalog: CatalogDep) -> Response:
    form = await request.form()
    values = {k: v for k, v in form.items() if isinstance(v, str)}
    token = (values.get("token") or "").strip() or request_token(request)
    user = user_for_token(session, token) if token else None
    ctx = _form_context(catalog, values, user)
    try:
        meta, filename, data = await _checked_form(form, values, token, user, settings.max_upload_bytes)
        sub = await run_in_threadpool(create_submission, session, settings, catalog.manifest, user, meta, filename,
                                      data)
    except FieldErrors as e:
        return render(request, "submit.html", status=422, **{**ctx, "errors": e.fields, "lines": e.lines})
    except LimitExceeded as e:
        return render(request, "submit.html", status=429, **{**ctx, "errors": {"form": str(e)}})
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


@router.get("/login", response_class=HTMLResponse)
def login_form(request: Request, session: SessionDep, next: str = "/my") -> HTMLResponse:
    return render(request, "login.html", user=page_user(request, session), next=_safe_next(next), error=None)


@router.post("/login", response_class=HTMLResponse)
async def login_post(request: Request, session: SessionDep) -> Response:
    form = await request.form()
    token = str(form.get("token") or "").strip()
    target = _safe_next(str(form.get("next") or "/my"))
    if not token or user_for_token(session, token) is None:
        return render(request, "login.html", status=401, user=None, next=target,
                      error="that token is not valid; ask an admin for one (`lidarbench user add NAME`)")
    response = RedirectResponse(target, status_code=303)
    response.set_cookie(TOKEN_COOKIE, token, httponly=True, samesite="lax")
    return response


@router.post("/logout")
def logout() -> Response:
    response = RedirectResponse("/leaderboard", status_code=303)
    response.delete_cookie(TOKEN_COOKIE)
    return response


@router.get("/my", response_class=HTMLResponse)
def my_submissions(request: Request, session: SessionDep, settings: SettingsDep) -> Response:
    user = page_user(request, session)
    if user is None:
        return RedirectResponse("/login?next=/my", status_code=303)
    subs = [submission_out(s, settings) for s in list_for(session, user, everyone=user.is_admin)
            if s.deleted_at is None]
    return render(request, "my.html", user=user, subs=subs)


@router.post("/submissions/{submission_id}/delete")
def delete_from_page(submission_id: IdPath, request: Request, session: SessionDep) -> Response:
    user = page_user(request, session)
    if user is None:
        raise HTTPException(401, "log in to delete a submission")
    try:
        soft_delete(session, user, submission_or_404(session, submission_id))
    except NotAllowed as e:
        raise HTTPException(403, str(e)) from None
    return RedirectResponse("/my", status_code=303)


@router.post("/submissions/{submission_id}/edit")
async def edit_from_page(submission_id: IdPath, request: Request, session: SessionDep) -> Response:
    user = page_user(request, session)
    if user is None:
        raise HTTPException(401, "log in to edit a submission")
    sub = submission_or_404(session, submission_id)
    check_owner(user, sub)
    form = await request.form()
    name = str(form.get("method") or "").strip()
    if not name or len(name) > 80:
        raise HTTPException(422, "the method name must be 1-80 characters")
    sub.method = name
    session.commit()
    return RedirectResponse(f"/submissions/{sub.id}", status_code=303)


def _safe_next(target: str) -> str:
    """Only local paths: a login link must not redirect elsewhere."""
    return target if target.startswith("/") and not target.startswith("//") else "/my"


@router.get("/jobs", response_class=HTMLResponse)
def jobs_page(request: Request, session: SessionDep, settings: SettingsDep, catalog: CatalogDep) -> Response:
    """Jobs with progress and log tail; admins start, cancel and re-run them. Refreshes itself while busy."""
    from lidarbench.server.jobs.kinds import job_kinds
    from lidarbench.server.jobs.store import ACTIVE
    from lidarbench.server.models import Job
    from lidarbench.server.views import job_out
    from sqlalchemy import select

    user = page_user(request, session)
    if user is None:
        return RedirectResponse("/login?next=/jobs", status_code=303)
    jobs = [job_out(j) for j in session.scalars(select(Job).order_by(Job.id.desc()).limit(50))]
    kinds = [(k, k.available()) for k in job_kinds(settings.extra_job_kinds).values()]
    return render(request, "jobs.html", user=user, jobs=jobs, kinds=kinds, sequences=catalog.sequences,
                  busy=any(j.status in ACTIVE for j in jobs), error=None)


@router.post("/jobs")
async def start_job_from_page(request: Request, session: SessionDep, settings: SettingsDep,
                              catalog: CatalogDep) -> Response:
    import json

    from lidarbench.server.routers.jobs import start_job
    from lidarbench.server.schemas import JobCreate

    user = page_user(request, session)
    if user is None or not user.is_admin:
        raise HTTPException(403, "only admins start jobs; log in with an admin token")
    form = await request.form()
    try:
        params = json.loads(str(form.get("params") or "{}"))
    except json.JSONDecodeError as e:
        raise HTTPException(422, f"params: not JSON (line {e.lineno}, column {e.colno}: {e.msg})") from None
    if not isinstance(params, dict):
        raise HTTPException(422, "params must be a JSON object, e.g. {\"bag\": \"my.bag\"}")
    body = JobCreate(kind=str(form.get("kind") or ""), sequence=str(form.get("sequence") or "") or None, params=params)
    start_job(body, request, user, session, settings, catalog)
    return RedirectResponse("/jobs", status_code=303)


@router.post("/jobs/{job_id}/{action}")
def job_action_from_page(job_id: IdPath, action: str, request: Request, session: SessionDep) -> Response:
    from lidarbench.server.jobs.store import request_cancel, rerun
    from lidarbench.server.models import Job

    user = page_user(request, session)
    if user is None or not user.is_admin:
        raise HTTPException(403, "only admins cancel or re-run jobs; log in with an admin token")
    job = session.get(Job, job_id)
    if job is None:
        raise HTTPException(404, f"no job {job_id}")
    if action not in ("cancel", "rerun"):
        raise HTTPException(404, "the job actions are cancel and rerun")
    if action == "cancel":
        request_cancel(session, job)
    else:
        rerun(session, job, user.id)
    request.app.state.dispatcher.wake()
    return RedirectResponse("/jobs", status_code=303)


@router.get("/sequences", response_class=HTMLResponse)
def sequences_page(request: Request, session: SessionDep, settings: SettingsDep, catalog: CatalogDep) -> HTMLResponse:
    """The manifest's sequences, then the digital twins (release "digital twin", the sim config as description)."""
    from lidarbench.server.views import sequences_out

    outs = sequences_out(catalog, settings, hidden_sequences(session))
    rows = list(zip(catalog.sequences, outs, strict=True))
    return render(request, "sequences.html", rows=rows, user=page_user(request, session),
                  viewer=settings.viewer_link)
