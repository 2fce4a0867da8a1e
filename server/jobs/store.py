"""Job rows: create, cancel, re-run, and recovery after a restart."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from lidarbench.pipeline.errors import LidarbenchError
from lidarbench.server.models import Job, utcnow
from sqlalchemy import select, update
from sqlalchemy.orm import Session

ACTIVE = ("queued", "starting", "running")
FINISHED = ("succeeded", "failed", "cancelled", "interrupted")


class JobStateError(LidarbenchError):
    """The job is not in a state that allows the request (HTTP 409)."""


def artifacts_dir(data_dir: Path, job: Job) -> Path:
    base = data_dir / "sequences" / job.sequence if job.sequence else data_dir
    return base / "jobs" / str(job.id)


def create_job(session: Session, kind: str, sequence: str | None, params: dict[str, Any],
               user_id: int | None, rerun_of: int | None = None) -> Job:
    job = Job(kind=kind, sequence=sequence, params_json=json.dumps(params), status="queued", progress=0.0,
              log_tail="", user_id=user_id, rerun_of=rerun_of)
    session.add(job)
    session.commit()
    return job


def request_cancel(session: Session, job: Job) -> Job:
    if job.status in FINISHED:
        raise JobStateError(f"job {job.id} already {job.status}; nothing to cancel")
    if job.status == "queued":
        session.execute(update(Job).where(Job.id == job.id, Job.status == "queued")
                        .values(status="cancelled", finished_at=utcnow()))
    session.execute(update(Job).where(Job.id == job.id).values(cancel_requested=True))
    session.commit()
    session.refresh(job)
    return job


def rerun(session: Session, job: Job, user_id: int | None) -> Job:
    """A new job with the same kind and parameters; the old row stays as the record of what happened."""
    if job.status in ACTIVE:
        raise JobStateError(f"job {job.id} is {job.status}; cancel it or wait before re-running")
    return create_job(session, job.kind, job.sequence, job.params, user_id, rerun_of=job.id)


def mark_interrupted(session: Session) -> list[int]:
    """At server start: jobs a previous server process left starting/running can no longer finish."""
    ids = list(session.scalars(select(Job.id).where(Job.status.in_(("starting", "running")))))
    if ids:
        session.execute(update(Job).where(Job.id.in_(ids)).values(
            status="interrupted", finished_at=utcnow(),
            error="the server stopped while this job ran; POST /api/jobs/{id}/rerun to run it again"))
        session.commit()
    return ids
