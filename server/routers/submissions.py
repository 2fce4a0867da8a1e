"""Submissions: upload-and-score, read, edit, delete. Owners and admins only for changes and the raw file."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, File, Form, HTTPException, Response, UploadFile
from fastapi.concurrency import run_in_threadpool
from lidarbench.server.catalog import is_hidden
from lidarbench.server.deps import CurrentUser, IdPath, ManifestDep, SessionDep, SettingsDep
from lidarbench.server.forms import meta_from_fields, read_limited
from lidarbench.server.schemas import ErrorOut, SubmissionOut, SubmissionPatch
from lidarbench.server.submitting import FieldErrors, check_owner, create_submission, list_for, soft_delete
from lidarbench.server.views import submission_or_404, submission_out

# A measured row's resources and name come from its run; editing them would make the label a lie.
MEASURED_FIELDS = ("method", "cpu_percent", "ram_mb", "pose_rate_hz", "platform")
router = APIRouter(prefix="/api/submissions", tags=["submissions"])

ERRORS: dict[int | str, dict[str, Any]] = {
    401: {"model": ErrorOut}, 403: {"model": ErrorOut}, 404: {"model": ErrorOut}, 413: {"model": ErrorOut},
    422: {"model": ErrorOut}, 429: {"model": ErrorOut},
}


@router.post("", response_model=SubmissionOut, status_code=201, responses=ERRORS)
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
    return submission_out(sub, settings)


@router.get("", response_model=list[SubmissionOut], responses=ERRORS)
def list_submissions(user: CurrentUser, session: SessionDep, settings: SettingsDep,
                     all: bool = False) -> list[SubmissionOut]:
    """Your own submissions; admins with ?all=true: everyone's, deleted ones included."""
    return [submission_out(s, settings) for s in list_for(session, user, everyone=all)]


@router.get("/{submission_id}", response_model=SubmissionOut, responses=ERRORS)
def get_submission(submission_id: IdPath, session: SessionDep, settings: SettingsDep) -> SubmissionOut:
    """The scores as the leaderboard shows them (public, like the ranking)."""
    return submission_out(submission_or_404(session, submission_id), settings)


@router.get("/{submission_id}/score", responses=ERRORS)
def get_score(submission_id: IdPath, session: SessionDep) -> dict[str, Any]:
    """The full evaluation: statistics, per-pose errors, matched stamps, aligned estimate, reference.
    Not served for sequences whose ground truth is hidden."""
    sub = submission_or_404(session, submission_id)
    if is_hidden(session, sub.sequence):
        raise HTTPException(403, f"{sub.sequence} has hidden ground truth: only the summary statistics are "
                                 f"public (GET /api/submissions/{sub.id})")
    return sub.score or {}


@router.get("/{submission_id}/file", responses=ERRORS)
def get_file(submission_id: IdPath, user: CurrentUser, session: SessionDep) -> Response:
    """The uploaded file as it was received (owner or admin)."""
    sub = submission_or_404(session, submission_id)
    check_owner(user, sub)
    safe = "".join(c if c.isalnum() or c in "._-" else "_" for c in sub.filename)
    return Response(sub.raw, media_type="text/plain",
                    headers={"Content-Disposition": f'attachment; filename="{safe}"'})


@router.patch("/{submission_id}", response_model=SubmissionOut, responses=ERRORS)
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
    return submission_out(sub, settings)


@router.delete("/{submission_id}", status_code=204, responses=ERRORS)
def delete_submission(submission_id: IdPath, user: CurrentUser, session: SessionDep) -> Response:
    """Remove from the ranking and every page (owner or admin). The row is kept for the daily limit."""
    soft_delete(session, user, submission_or_404(session, submission_id))
    return Response(status_code=204)
