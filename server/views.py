"""Model -> response schema conversions shared by the API and the pages."""

from __future__ import annotations

from lidarbench.pipeline.manifest import Manifest, Sequence
from lidarbench.server.catalog import Catalog, local_artifacts, scorable
from lidarbench.server.models import Job, Submission
from lidarbench.server.schemas import JobOut, SequenceOut, SubmissionOut, TwinOut
from lidarbench.server.settings import Settings
from lidarbench.server.twins import Twin
from sqlalchemy.orm import Session


def submission_out(sub: Submission, settings: Settings) -> SubmissionOut:
    return SubmissionOut(
        id=sub.id, user=sub.user.name, sequence=sub.sequence, method=sub.method, sensor=sub.sensor,
        frame=sub.frame, filename=sub.filename, format=sub.format, status=sub.status, gt_file=sub.gt_file,
        ape_mean=sub.ape_mean, ape_std=sub.ape_std, ape_rmse=sub.ape_rmse, coverage=sub.coverage,
        matched=sub.matched, diverged=sub.diverged, diverged_reason=sub.diverged_reason, paper_url=sub.paper_url,
        code_url=sub.code_url, cpu_percent=sub.cpu_percent, ram_mb=sub.ram_mb, pose_rate_hz=sub.pose_rate_hz,
        platform=sub.platform, origin=sub.origin or "user", run=sub.run,
        job_url=f"/api/jobs/{sub.job_id}" if sub.job_id else None, warnings=sub.warnings, created_at=sub.created_at,
        page_url=f"/submissions/{sub.id}", viewer_url=settings.viewer_link(sub.sequence, sub.id),
    )


def sequence_out(seq: Sequence, settings: Settings, hidden: set[str], twin: Twin | None = None) -> SequenceOut:
    art = local_artifacts(settings.data_dir, seq.name)
    return SequenceOut(
        name=seq.name, release=seq.release, environment=seq.environment, description=seq.description,
        duration_s=seq.duration_s, ground_truth_kind=seq.ground_truth.kind, scorable=scorable(seq),
        hidden_ground_truth=seq.name.lower() in hidden, bags=art.bags, maps=art.maps,
        generated_ground_truth=art.ground_truth, calibration=art.calibration,
        digital_twin=twin is not None, twin=twin_out(twin) if twin else None,
    )


def sequences_out(catalog: Catalog, settings: Settings, hidden: set[str]) -> list[SequenceOut]:
    return [sequence_out(s, settings, hidden, catalog.twin(s.name)) for s in catalog.sequences]


def twin_out(twin: Twin) -> TwinOut:
    c = twin.config
    length = twin.derived.get("path_length_m")
    return TwinOut(
        scene=c["scene"]["name"], scene_seed=c["scene"]["seed"], seed=c["seed"], sensors=twin.sensors,
        resolution=c["resolution"], extrinsics=c["extrinsics"], mocap=bool(twin.derived["mocap"]),
        gnss=bool(twin.derived["gnss"]), path_length_m=float(length) if length is not None else None,
        summary=twin.summary(), files={k: p.name for k, p in twin.files.items()}, config=c,
    )


def job_out(job: Job) -> JobOut:
    return JobOut(
        id=job.id, kind=job.kind, sequence=job.sequence, params=job.params, status=job.status,
        progress=job.progress, stage=job.stage, message=job.message, log_tail=job.log_tail, error=job.error,
        result=job.result, artifacts_dir=job.artifacts_dir, rerun_of=job.rerun_of,
        cancel_requested=job.cancel_requested, pid=job.pid, created_at=job.created_at, started_at=job.started_at,
        finished_at=job.finished_at,
    )


def sequence_or_404(catalog: Catalog | Manifest, name: str) -> Sequence:
    """Manifest names first, then the digital twins (a Manifest alone resolves only its own)."""
    from fastapi import HTTPException

    try:
        return catalog.sequence(name)
    except KeyError as e:
        raise HTTPException(404, str(e.args[0])) from None


def submission_or_404(session: Session, submission_id: int, include_deleted: bool = False) -> Submission:
    from fastapi import HTTPException

    sub = session.get(Submission, submission_id)
    if sub is None or (sub.deleted_at is not None and not include_deleted):
        raise HTTPException(404, f"no submission {submission_id}; list yours with GET /api/submissions")
    return sub
