"""The jobs page: progress and log tail of every job (updated in place from GET /api/jobs by jobs.js); admins
start jobs from one form per kind, generated from the kind's parameter model, and cancel or re-run them."""

from __future__ import annotations

from typing import Any, Literal

from fastapi import APIRouter, HTTPException, Request
from fastapi.responses import HTMLResponse, RedirectResponse, Response
from lidarbench.server.catalog import Catalog
from lidarbench.server.deps import CatalogDep, IdPath, SessionDep, SettingsDep
from lidarbench.server.jobs.kinds import job_kinds
from lidarbench.server.jobs.params import ParamsError, form_fields, missing_inputs, params_from_form, params_model
from lidarbench.server.jobs.store import ACTIVE, request_cancel, rerun
from lidarbench.server.models import Job, User
from lidarbench.server.page_deps import FormAdmin, LoggedInPage
from lidarbench.server.routers.jobs import start_job
from lidarbench.server.schemas import JobCreate
from lidarbench.server.settings import Settings
from lidarbench.server.templating import render
from lidarbench.server.views import job_out
from sqlalchemy import select
from sqlalchemy.orm import Session

router = APIRouter(tags=["pages"])


def _page(request: Request, user: User, session: Session, settings: Settings, catalog: Catalog,
          status_code: int = 200, form: dict[str, Any] | None = None) -> HTMLResponse:
    query = select(Job).order_by(Job.id.desc()).limit(50)
    if not user.is_admin:  # others see only their own jobs, without server paths, PIDs or logs
        query = query.where(Job.user_id == user.id)
    jobs = [job_out(j, admin=user.is_admin) for j in session.scalars(query)]
    kinds = []
    for kind in job_kinds(settings.extra_job_kinds).values():
        model = params_model(kind.name)
        fields = form_fields(model) if model is not None else [
            {"name": "params", "kind": "raw", "choices": [], "required": False, "default": "{}",
             "help": "parameters of this site job as a JSON object"}]
        kinds.append({"kind": kind, "why": kind.available(), "fields": fields})
    admins = list(session.scalars(select(User.name).where(User.is_admin.is_(True)).order_by(User.name)))
    return render(request, "jobs.html", status_code, user=user, jobs=jobs, kinds=kinds,
                  sequences=catalog.sequences, busy=any(j.status in ACTIVE for j in jobs), admins=admins,
                  form=form or {})


@router.get("/jobs", response_class=HTMLResponse)
def jobs_page(request: Request, user: LoggedInPage, session: SessionDep, settings: SettingsDep,
              catalog: CatalogDep) -> HTMLResponse:
    return _page(request, user, session, settings, catalog)


@router.post("/jobs")
async def start_job_from_page(request: Request, user: FormAdmin, session: SessionDep, settings: SettingsDep,
                              catalog: CatalogDep) -> Response:
    """A refused job (unknown kind, bad parameters, missing inputs) comes back on the page with the reason,
    the form as it was filled, and a 4xx status."""
    values = {k: v for k, v in (await request.form()).items() if isinstance(v, str)}
    kind, sequence = values.get("kind", ""), values.get("sequence") or None
    form = {"kind": kind, "sequence": sequence or "", "values": values, "errors": {}}
    try:
        params = params_from_form(kind, values)
        reason = missing_inputs(kind, catalog.find(sequence).name if sequence and catalog.find(sequence) else
                                sequence, params, settings.data_dir)
        if reason:
            raise HTTPException(422, reason)
        start_job(JobCreate(kind=kind, sequence=sequence, params=params), request, user, session, settings, catalog)
    except ParamsError as e:
        form["errors"] = e.fields
        form["error"] = f"{kind}: {e}"
        return _page(request, user, session, settings, catalog, 422, form)
    except HTTPException as e:
        if e.status_code >= 500:
            raise
        form["error"] = str(e.detail)
        return _page(request, user, session, settings, catalog, e.status_code, form)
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
