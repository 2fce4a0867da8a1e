"""Model -> response schema conversions shared by the API and the pages."""

from __future__ import annotations

import math
from typing import Any

from lidarbench.pipeline.manifest import Manifest, Sequence
from lidarbench.server.catalog import Catalog, LocalArtifacts, is_hidden, local_artifacts, scorable
from lidarbench.server.models import Job, Submission, User
from lidarbench.server.schemas import JobOut, SequenceOut, SubmissionOut, TwinOut
from lidarbench.server.settings import Settings
from lidarbench.server.twins import Twin
from sqlalchemy.orm import Session

HIDDEN_DIVERGED = ("diverged: coverage below half the ground-truth span or APE RMSE above 5 m (the figures are "
                   "not published for hidden ground truth)")


def submission_out(sub: Submission, settings: Settings, *, redact: bool) -> SubmissionOut:
    """`redact` (a hidden-ground-truth sequence, seen by anyone but an admin): only what the leaderboard shows.
    The matched count, the evaluation's warnings and a diverged run's figures would tell a submitter about the
    hidden truth (pose count, span, the APE of a diverged run) upload by upload; the truth file's name carries a
    twin's seed."""
    warnings = sub.warnings
    if redact:  # file-reading findings name the upload ("est.tum:3: warning: ..."); evaluation notes do not
        warnings = [w for w in warnings if w.startswith(f"{sub.filename}:")]
    return SubmissionOut(
        id=sub.id, user=sub.user.name, sequence=sub.sequence, method=sub.method, sensor=sub.sensor,
        frame=sub.frame, filename=sub.filename, format=sub.format, status=sub.status,
        gt_file=None if redact else sub.gt_file, ape_mean=_finite(sub.ape_mean), ape_std=_finite(sub.ape_std),
        ape_rmse=_finite(sub.ape_rmse), coverage=_finite(sub.coverage), matched=None if redact else sub.matched,
        diverged=sub.diverged, diverged_reason=HIDDEN_DIVERGED if redact and sub.diverged else sub.diverged_reason,
        paper_url=sub.paper_url, code_url=sub.code_url, cpu_percent=sub.cpu_percent, ram_mb=sub.ram_mb,
        pose_rate_hz=sub.pose_rate_hz, platform=sub.platform, origin=sub.origin or "user", run=sub.run,
        job_url=f"/api/jobs/{sub.job_id}" if sub.job_id else None, warnings=warnings, created_at=sub.created_at,
        page_url=f"/submissions/{sub.id}", viewer_url=settings.viewer_link(sub.sequence, sub.id),
    )


def redact_for(session: Session, user: User | None, sequence: str) -> bool:
    """Whether `user` sees a submission to `sequence` redacted (hidden ground truth, not an admin)."""
    return not (user is not None and user.is_admin) and is_hidden(session, sequence)


def _finite(value: float | None) -> float | None:
    return value if value is not None and math.isfinite(value) else None


def finite_json(value: Any) -> Any:
    """A stored evaluation with NaN and infinities as null: JSON has no such numbers (a diverged run has them)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite_json(v) for k, v in value.items()}
    if isinstance(value, list):
        return [finite_json(v) for v in value]
    return value


def sequence_out(seq: Sequence, settings: Settings, hidden: set[str], twin: Twin | None = None) -> SequenceOut:
    """A hidden digital twin is sent without what would let `lidarbench simulate` rebuild its truth: seeds,
    config, a description naming them, and file names (they carry the run seed)."""
    is_hidden = seq.name.lower() in hidden
    art = local_artifacts(settings.data_dir, seq.name)
    if twin is not None and is_hidden:
        art = LocalArtifacts([], [], [], [])
    return SequenceOut(
        name=seq.name, release=seq.release, environment=seq.environment,
        description=hidden_twin_description(twin) if twin is not None and is_hidden else seq.description,
        duration_s=seq.duration_s, ground_truth_kind=seq.ground_truth.kind, scorable=scorable(seq),
        hidden_ground_truth=is_hidden, bags=art.bags, maps=art.maps,
        generated_ground_truth=art.ground_truth, calibration=art.calibration,
        digital_twin=twin is not None, twin=twin_out(twin, redact=is_hidden) if twin else None,
    )


def hidden_twin_description(twin: Twin) -> str:
    scene = (twin.config.get("scene") or {}).get("name")
    return (f"digital twin of the {scene} scene, lidars {', '.join(twin.sensors)}; its ground truth is hidden, "
            "so the simulation settings are not published")


def sequences_out(catalog: Catalog, settings: Settings, hidden: set[str]) -> list[SequenceOut]:
    return [sequence_out(s, settings, hidden, catalog.twin(s.name)) for s in catalog.sequences]


def twin_out(twin: Twin, redact: bool = False) -> TwinOut:
    c = twin.config
    length = twin.derived.get("path_length_m")
    if redact:
        return TwinOut(scene=c["scene"]["name"], scene_seed=None, seed=None, sensors=twin.sensors, resolution=None,
                       extrinsics=c["extrinsics"], mocap=bool(twin.derived["mocap"]), gnss=bool(twin.derived["gnss"]),
                       path_length_m=None, summary=hidden_twin_description(twin), files={}, config=None,
                       redacted=True)
    return TwinOut(
        scene=c["scene"]["name"], scene_seed=c["scene"]["seed"], seed=c["seed"], sensors=twin.sensors,
        resolution=c["resolution"], extrinsics=c["extrinsics"], mocap=bool(twin.derived["mocap"]),
        gnss=bool(twin.derived["gnss"]), path_length_m=float(length) if length is not None else None,
        summary=twin.summary(), files={k: p.name for k, p in twin.files.items()}, config=c,
    )


def job_out(job: Job, *, admin: bool) -> JobOut:
    """Everything for an admin; for the job's owner without admin rights no server paths, PIDs, log or result
    (they name folders and hosts of the server)."""
    return JobOut(
        id=job.id, kind=job.kind, sequence=job.sequence, params=job.params, status=job.status,
        progress=job.progress, stage=job.stage, message=job.message if admin else None,
        log_tail=job.log_tail if admin else "", error=job.error if admin else ("failed" if job.error else None),
        result=job.result if admin else None, artifacts_dir=job.artifacts_dir if admin else None,
        rerun_of=job.rerun_of, cancel_requested=job.cancel_requested, pid=job.pid if admin else None,
        created_at=job.created_at, started_at=job.started_at, finished_at=job.finished_at,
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
