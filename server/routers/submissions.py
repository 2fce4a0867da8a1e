"""Submissions: upload-and-score, read, edit, delete. Owners and admins only for changes and the raw file."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, File, Form, HTTPException, Response, UploadFile
from fastapi.concurrency import run_in_threadpool
from lidarbench.server.catalog import is_hidden
from lidarbench.server.deps import AdminUser, CurrentUser, IdPath, ManifestDep, OptionalUser, SessionDep, SettingsDep
from lidarbench.server.forms import meta_from_fields, read_limited
from lidarbench.server.schemas import MeasuredRunIn, SubmissionOut, SubmissionPatch, error_responses
from lidarbench.server.submitting import (
    FieldErrors,
    check_owner,
    create_measured_submission,
    create_submission,
    list_for,
    soft_delete,
)
from lidarbench.server.views import finite_json, redact_for, submission_or_404, submission_out

# A measured row's resources and name come from its run; editing them would make the label a lie.
MEASURED_FIELDS = ("method", "cpu_percent", "ram_mb", "pose_rate_hz", "platform")
router = APIRouter(prefix="/api/submissions", tags=["submissions"])

OWNER_ONLY = error_responses(401, 403, 404, 422, 429)


@router.post("", response_model=SubmissionOut, status_code=201,
             responses=error_responses(400, 401, 403, 409, 413, 422, 429))
async def upload(
    user: CurrentUser, session: SessionDep, settings: SettingsDep, manifest: ManifestDep,
    file: Annotated[UploadFile, File(description="trajectory file: TUM, TIERS CSV, FAST-LIO CSV, KITTI, EuRoC")],
    sequence: Annotated[str, Form()], method: Annotated[str, Form()], sensor: Annotated[str, Form()],
    frame: Annotated[str, Form()] = "sensor", format: Annotated[str, Form()] = "",
    paper_url: Annotated[str, Form()] = "", code_url: Annotated[str, Form()] = "",
    cpu_percent: Annotated[str, Form()] = "", ram_mb: Annotated[str, Form()] = "",
    pose_rate_hz: Annotated[str, Form()] = "", platform: Annotated[str, Form()] = "",
) -> SubmissionOut:
    """Validate, score (APE after SE(3) alignment, the sensor's extrinsic applied) and store a trajectory."""
    meta = meta_from_fields(dict(
        sequence=sequence, method=method, sensor=sensor, frame=frame, format=format, paper_url=paper_url,
        code_url=code_url, cpu_percent=cpu_percent, ram_mb=ram_mb, pose_rate_hz=pose_rate_hz, platform=platform))
    filename, data = await read_limited(file, settings.max_upload_bytes)
    sub = await run_in_threadpool(create_submission, session, settings, manifest, user, meta, filename, data)
    return submission_out(sub, settings, redact=redact_for(session, user, sub.sequence))


@router.post("/measured", response_model=SubmissionOut, status_code=201,
             responses=error_responses(401, 403, 409, 413, 422, 429))
async def post_measured(run: MeasuredRunIn, user: AdminUser, session: SessionDep, settings: SettingsDep,
                        manifest: ManifestDep) -> SubmissionOut:
    """A run lidarbench measured on another machine (`lidarbench benchmark --submit`), admins only: scored like
    an upload and stored with origin 'measured', the run's resources, pipeline, version and parameters
    recorded (not editable later). 409 when the same trajectory, or the same pipeline, version and parameters
    on this sequence and lidar, is already on the leaderboard (the answer links that row). Admin rows have
    no daily limit: a benchmark matrix posts one row per cell."""
    fields = run.model_dump(exclude={"trajectory"})
    sub = await run_in_threadpool(create_measured_submission, session, settings.data_dir, manifest, user.id,
                                  run.sequence, run.trajectory.encode("utf-8"), fields, None, True)
    return submission_out(sub, settings, redact=redact_for(session, user, sub.sequence))


@router.get("", response_model=list[SubmissionOut], responses=error_responses(401, 422, 429))
def list_submissions(user: CurrentUser, session: SessionDep, settings: SettingsDep,
                     all: bool = False) -> list[SubmissionOut]:
    """Your own submissions; admins with ?all=true: everyone's, deleted ones included."""
    return [submission_out(s, settings, redact=redact_for(session, user, s.sequence))
            for s in list_for(session, user, everyone=all)]


@router.get("/{submission_id}", response_model=SubmissionOut, responses=error_responses(401, 404, 422, 429))
def get_submission(submission_id: IdPath, user: OptionalUser, session: SessionDep,
                   settings: SettingsDep) -> SubmissionOut:
    """The scores as the leaderboard shows them (public, like the ranking). For a hidden-ground-truth sequence
    only the leaderboard's figures: no matched count, evaluation notes or a diverged run's figures."""
    sub = submission_or_404(session, submission_id)
    return submission_out(sub, settings, redact=redact_for(session, user, sub.sequence))


@router.get("/{submission_id}/score", responses=error_responses(403, 404, 422))
def get_score(submission_id: IdPath, session: SessionDep) -> dict[str, Any]:
    """The full evaluation: statistics, per-pose errors, matched stamps, aligned estimate, reference.
    Not served for sequences whose ground truth is hidden."""
    sub = submission_or_404(session, submission_id)
    if is_hidden(session, sub.sequence):
        raise HTTPException(403, f"{sub.sequence} has hidden ground truth: only the summary statistics are "
                                 f"public (GET /api/submissions/{sub.id})")
    return finite_json(sub.score or {})  # type: ignore[no-any-return]


@router.get("/{submission_id}/file", response_class=Response, responses={
    200: {"content": {"text/plain": {"schema": {"type": "string"}}}, "description": "the file as uploaded"},
    **OWNER_ONLY})
def get_file(submission_id: IdPath, user: CurrentUser, session: SessionDep) -> Response:
    """The uploaded file as it was received (owner or admin)."""
    sub = submission_or_404(session, submission_id)
    check_owner(user, sub)
    safe = "".join(c if c.isalnum() or c in "._-" else "_" for c in sub.filename)
    return Response(sub.raw, media_type="text/plain",
                    headers={"Content-Disposition": f'attachment; filename="{safe}"'})


@router.patch("/{submission_id}", response_model=SubmissionOut, responses=OWNER_ONLY)
def edit_submission(submission_id: IdPath, patch: SubmissionPatch, user: CurrentUser, session: SessionDep,
                    settings: SettingsDep) -> SubmissionOut:
    """Change the name, links or self-reported resources (owner or admin); the file and score stay."""
    sub = submission_or_404(session, submission_id)
    check_owner(user, sub)
    changes = patch.model_dump(exclude_unset=True)
    if "method" in changes and not changes["method"]:
        raise FieldErrors({"method": "a submission needs a method name"})
    measured = sorted(set(changes) & set(MEASURED_FIELDS)) if sub.origin == "measured" else []
    if measured:
        raise FieldErrors({k: "measured by the baseline job that produced this row; it cannot be edited"
                           for k in measured})
    for name, value in changes.items():
        setattr(sub, name, value)
    session.commit()
    return submission_out(sub, settings, redact=redact_for(session, user, sub.sequence))


@router.delete("/{submission_id}", status_code=204, response_class=Response, responses=OWNER_ONLY)
def delete_submission(submission_id: IdPath, user: CurrentUser, session: SessionDep) -> Response:
    """Remove from the ranking and every page (owner or admin). The row is kept for the daily limit."""
    soft_delete(session, user, submission_or_404(session, submission_id))
    return Response(status_code=204)
