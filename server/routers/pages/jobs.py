"""The jobs page: progress and log tail of every job; admins start, cancel and re-run them."""

from __future__ import annotations

import json
from typing import Annotated, Literal

from fastapi import APIRouter, Form, HTTPException, Request
from fastapi.responses import HTMLResponse, RedirectResponse, Response
from lidarbench.server.deps import CatalogDep, IdPath, SessionDep, SettingsDep
from lidarbench.server.jobs.kinds import job_kinds
from lidarbench.server.jobs.store import ACTIVE, request_cancel, rerun
from lidarbench.server.models import Job
from lidarbench.server.page_deps import FormAdmin, LoggedInPage
from lidarbench.server.routers.jobs import start_job
from lidarbench.server.schemas import JobCreate
from lidarbench.server.templating import render
from lidarbench.server.views import job_out
from sqlalchemy import select

router = APIRouter(tags=["pages"])


@router.get("/jobs", response_class=HTMLResponse)
def jobs_page(request: Request, user: LoggedInPage, session: SessionDep, settings: SettingsDep,
              catalog: CatalogDep) -> HTMLResponse:
    jobs = [job_out(j) for j in session.scalars(select(Job).order_by(Job.id.desc()).limit(50))]
    kinds = [(k, k.available()) for k in job_kinds(settings.extra_job_kinds).values()]
    return render(request, "jobs.html", user=user, jobs=jobs, kinds=kinds, sequences=catalog.sequences,
                  busy=any(j.status in ACTIVE for j in jobs), error=None)


@router.post("/jobs")
def start_job_from_page(request: Request, user: FormAdmin, session: SessionDep, settings: SettingsDep,
                        catalog: CatalogDep, kind: Annotated[str, Form()] = "",
                        sequence: Annotated[str, Form()] = "", params: Annotated[str, Form()] = "{}") -> Response:
    try:
        values = json.loads(params or "{}")
    except json.JSONDecodeError as e:
        raise HTTPException(422, f"params: not JSON (line {e.lineno}, column {e.colno}: {e.msg})") from None
    if not isinstance(values, dict):
        raise HTTPException(422, "params must be a JSON object, e.g. {\"bag\": \"my.bag\"}")
    body = JobCreate(kind=kind, sequence=sequence or None, params=values)
    start_job(body, request, user, session, settings, catalog)
    return RedirectResponse("/jobs", status_code=303)


@router.post("/jobs/{job_id}/{action}")
def job_action_from_page(job_id: IdPath, action: Literal["cancel", "rerun"], request: Request, user: FormAdmin,
                         session: SessionDep) -> Response:
    job = session.get(Job, job_id)
    if job is None:
        raise HTTPException(404, f"no job {job_id}")
    if action == "cancel":
        request_cancel(session, job)
    else:
        rerun(session, job, user.id)
    request.app.state.dispatcher.wake()
    return RedirectResponse("/jobs", status_code=303)
