"""Job functions: thin adapters from a JobContext to the pipeline functions (and the score job).

Each writes its outputs under ctx.artifacts (<data>/sequences/<Name>/jobs/<id>/) and returns a small
JSON-able summary stored as the job's result."""

from __future__ import annotations

import json
from typing import Any

from sqlalchemy import select

from pipeline.diagnostics import InputError
from pipeline.manifest import load_manifest
from server.jobs.context import JobContext
from server.models import Submission
from server.scoring import Upload, score_upload


def score(ctx: JobContext) -> dict[str, Any]:
    """Re-score one submission (params.submission_id) or every live submission of ctx.sequence, e.g. after
    the evaluation or the ground truth changed. A submission that no longer scores keeps its old score and
    gets the error recorded."""
    manifest = load_manifest(ctx.manifest_path)
    with ctx.sessions() as session:
        if ctx.params.get("submission_id") is not None:
            ids = [int(ctx.params["submission_id"])]
        else:
            ids = list(session.scalars(select(Submission.id).where(
                Submission.sequence == ctx.sequence, Submission.deleted_at.is_(None)).order_by(Submission.id)))
    summary: dict[str, Any] = {"scored": [], "failed": {}}
    for i, sub_id in enumerate(ids):
        ctx.progress.update("score", i / max(len(ids), 1), f"submission {sub_id}")
        with ctx.sessions() as session:
            sub = session.get(Submission, sub_id)
            if sub is None:
                summary["failed"][sub_id] = "no such submission"
                continue
            upload = Upload(sub.raw, sub.filename, sub.format, sub.sensor, sub.frame)
            try:
                result = score_upload(manifest, sub.sequence, upload)
            except (InputError, ValueError) as e:
                sub.error = str(e)
                session.commit()
                summary["failed"][sub_id] = str(e)
                ctx.progress.log(f"submission {sub_id}: {e}")
                continue
            result.apply_to(sub)
            session.commit()
            (ctx.artifacts / f"score_{sub_id}.json").write_text(json.dumps(
                {k: result.full.get(k) for k in ("rmse", "mean", "median", "std", "min", "max", "matched",
                                                 "coverage", "diverged", "diverged_reason")}, indent=2))
            summary["scored"].append(sub_id)
            ctx.progress.log(f"submission {sub_id}: APE mean {result.ape_mean} m, std {result.ape_std} m")
    ctx.progress.update("score", 1.0, f"{len(summary['scored'])} scored")
    return summary
