"""Jobs: start (admin), watch progress and log tail, cancel, re-run."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, HTTPException, Query, Request
from lidarbench.server.deps import MAX_ID, AdminUser, CatalogDep, CurrentUser, IdPath, SessionDep, SettingsDep
from lidarbench.server.jobs.kinds import job_kinds
from lidarbench.server.jobs.params import GroundtruthParams, missing_inputs
from lidarbench.server.jobs.store import create_job, request_cancel, rerun
from lidarbench.server.models import Job, Submission, User
from lidarbench.server.schemas import JobCreate, JobKindOut, JobOut, error_responses
from lidarbench.server.views import job_out, sequence_or_404
from pydantic import ValidationError
from sqlalchemy import select

router = APIRouter(prefix="/api/jobs", tags=["jobs"])
JobStatus = Literal["queued", "starting", "running", "succeeded", "failed", "cancelled", "interrupted"]
ADMIN_ONLY = error_responses(401, 403, 404, 409, 422, 429)


def _job_or_404(session: SessionDep, job_id: IdPath, user: User | None = None) -> Job:
    """The job; for a user who is not an admin, only one of their own (others' are a 404, not a 403: the ids
    of other people's jobs are not confirmed either)."""
    job = session.get(Job, job_id)
    if job is None or (user is not None and not user.is_admin and job.user_id != user.id):
        raise HTTPException(404, f"no job {job_id}; list them with GET /api/jobs")
    return job


def _wake(request: Request) -> None:
    request.app.state.dispatcher.wake()


@router.get("/kinds", response_model=list[JobKindOut])
def list_kinds(settings: SettingsDep) -> list[JobKindOut]:
    """What can run here; kinds whose pipeline module is missing say so."""
    out = []
    for kind in job_kinds(settings.extra_job_kinds).values():
        reason = kind.available()
        out.append(JobKindOut(name=kind.name, description=kind.description, needs_sequence=kind.needs_sequence,
                              available=reason is None, unavailable_reason=reason))
    return out


@router.get("", response_model=list[JobOut], responses=error_responses(401, 422, 429))
def list_jobs(user: CurrentUser, session: SessionDep, status: JobStatus | None = None,
              limit: Annotated[int, Query(ge=1, le=1000)] = 100) -> list[JobOut]:
    """Admins: every job. Others: their own jobs only, without server paths, PIDs or logs."""
    query = select(Job).order_by(Job.id.desc()).limit(limit)
    if status:
        query = query.where(Job.status == status)
    if not user.is_admin:
        query = query.where(Job.user_id == user.id)
    return [job_out(j, admin=user.is_admin) for j in session.scalars(query)]


@router.post("", response_model=JobOut, status_code=202, responses=ADMIN_ONLY)
def start_job(body: JobCreate, request: Request, admin: AdminUser, session: SessionDep, settings: SettingsDep,
              catalog: CatalogDep) -> JobOut:
    """Queue a job; it runs in a worker process. Poll GET /api/jobs/{id} for progress. The sequence may be
    a manifest sequence or a local digital twin (its bag and truth are in its folder)."""
    kinds = job_kinds(settings.extra_job_kinds)
    kind = kinds.get(body.kind)
    if kind is None:
        raise HTTPException(422, f"unknown job kind {body.kind!r}; known: {', '.join(kinds)}")
    reason = kind.available()
    if reason:
        raise HTTPException(409, reason)
    sequence = sequence_or_404(catalog, body.sequence).name if body.sequence else None
    if kind.needs_sequence and sequence is None:
        raise HTTPException(422, f"job kind {kind.name!r} needs a sequence (field 'sequence')")
    if kind.name == "score":
        _check_score_params(session, body.params, sequence)
    if kind.name == "baseline":
        _check_baseline_params(body.params, catalog)
    if kind.name == "groundtruth":
        _check_groundtruth_params(body.params)
    missing = missing_inputs(kind.name, sequence, body.params, settings.data_dir)
    if missing:
        raise HTTPException(422, missing)
    job = create_job(session, kind.name, sequence, body.params, admin.id)
    _wake(request)
    return job_out(job, admin=True)


def _check_score_params(session: SessionDep, params: dict[str, Any], sequence: str | None) -> None:
    sub_id = params.get("submission_id")
    if sub_id is None and sequence is None:
        raise HTTPException(422, "a score job needs params.submission_id or a sequence (re-score all of it)")
    if sub_id is not None and (not isinstance(sub_id, int) or not 0 < sub_id <= MAX_ID
                               or session.get(Submission, sub_id) is None):
        raise HTTPException(422, f"params.submission_id {sub_id!r} is not an existing submission id")


def _check_groundtruth_params(params: dict[str, Any]) -> None:
    """bag, config and chunk_scans only, chunk_scans a count (422 naming the field before the job is queued)."""
    try:
        GroundtruthParams.model_validate(params)
    except ValidationError as exc:
        problems = "; ".join(f"params.{'.'.join(str(p) for p in e['loc'])}: {e['msg']}" for e in exc.errors())
        raise HTTPException(422, f"invalid groundtruth job parameters: {problems}") from None


def _check_baseline_params(params: dict[str, Any], catalog: CatalogDep) -> None:
    """A baseline job's pipeline, sensor and parameters, checked before it is queued (422 naming the problem);
    the bag's own checks (has that lidar, an IMU) happen in the job."""
    from lidarbench.pipeline.baselines.base import merge_params
    from lidarbench.pipeline.baselines.registry import load_registry
    from lidarbench.pipeline.errors import BaselineError
    from lidarbench.server.jobs.runners import BASELINE_PARAMS

    unknown = sorted(set(params) - set(BASELINE_PARAMS))
    try:
        if unknown:
            raise BaselineError(f"unknown baseline job parameter(s) {', '.join(unknown)}; accepted: "
                                f"{', '.join(BASELINE_PARAMS)}")
        if not isinstance(params.get("pipeline"), str) or not isinstance(params.get("sensor"), str):
            raise BaselineError("a baseline job needs params.pipeline and params.sensor (strings); list the "
                                "pipelines with `lidarbench pipelines`")
        info = load_registry().info(params["pipeline"])
        try:
            sensor = catalog.manifest.sensor(params["sensor"])
        except KeyError:
            raise BaselineError(f"unknown sensor {params['sensor']!r}; lidars: "
                                f"{', '.join(s.key for s in catalog.manifest.sensors if s.is_lidar)}") from None
        refusal = info.refusal(sensor.key)
        if refusal:
            raise BaselineError(f"{info.name} cannot take the {sensor.name} ({sensor.key}): {refusal}")
        overrides = params.get("parameters") or {}
        if not isinstance(overrides, dict):
            raise BaselineError("params.parameters must be an object of the pipeline's parameters")
        merge_params(info, overrides)
    except BaselineError as exc:
        raise HTTPException(422, str(exc)) from None


@router.get("/{job_id}", response_model=JobOut, responses=error_responses(401, 404, 422, 429))
def get_job(job_id: IdPath, user: CurrentUser, session: SessionDep) -> JobOut:
    return job_out(_job_or_404(session, job_id, user), admin=user.is_admin)


@router.post("/{job_id}/cancel", response_model=JobOut, responses=ADMIN_ONLY)
def cancel_job(job_id: IdPath, _admin: AdminUser, session: SessionDep, request: Request) -> JobOut:
    """Queued: cancelled at once. Running: asked to stop; terminated after the grace period if it does not."""
    job = request_cancel(session, _job_or_404(session, job_id))
    _wake(request)
    return job_out(job, admin=True)


@router.post("/{job_id}/rerun", response_model=JobOut, status_code=202, responses=ADMIN_ONLY)
def rerun_job(job_id: IdPath, admin: AdminUser, session: SessionDep, request: Request) -> JobOut:
    """Run a finished, failed, cancelled or interrupted job again (a new job; rerun_of names this one)."""
    job = rerun(session, _job_or_404(session, job_id), admin.id)
    _wake(request)
    return job_out(job, admin=True)
