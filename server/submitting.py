"""Creating, listing and moderating submissions: the rules shared by the JSON API and the HTML form."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from datetime import datetime, timedelta, timezone
from pathlib import Path
from typing import Any

from lidarbench.pipeline.diagnostics import InputError
from lidarbench.pipeline.manifest import Manifest
from lidarbench.pipeline.trajectory.formats import FORMAT_NAMES
from lidarbench.server.catalog import Catalog, lidar_keys
from lidarbench.server.models import Submission, User, utcnow
from lidarbench.server.schemas import SubmissionMeta
from lidarbench.server.scoring import NotScorable, Upload, score_upload, sha256
from lidarbench.server.settings import Settings
from sqlalchemy import func, select
from sqlalchemy.orm import Session


@dataclass
class FieldErrors(ValueError):
    """Problems tied to form fields (HTTP 422). `lines` are the file's failing lines (number, text, message)."""

    fields: dict[str, str]
    lines: list[dict[str, Any]] = field(default_factory=list)

    def __str__(self) -> str:
        return "; ".join(f"{k}: {v}" for k, v in self.fields.items())


class LimitExceeded(RuntimeError):
    """Daily submission limit reached (HTTP 429)."""


class NotAllowed(PermissionError):
    """Not the owner and not an admin (HTTP 403)."""


class DuplicateSubmission(ValueError):
    """The same trajectory is already on the leaderboard (HTTP 409, with a link to it)."""

    def __init__(self, existing: Submission) -> None:
        self.submission_id = existing.id
        self.url = f"/submissions/{existing.id}"
        super().__init__(f"this trajectory was already submitted as submission {existing.id} ({existing.method}, "
                         f"{existing.sensor}, by {existing.user.name}): {self.url}. An identical upload would "
                         "count the same run twice; edit that submission instead")


def find_duplicate(session: Session, sequence: str, fingerprint: str | None, raw_sha256: str) -> Submission | None:
    """A live submission with the same parsed poses (guards.fingerprint); rows scored before fingerprints
    existed are compared by the file's sha256."""
    same = Submission.raw_sha256 == raw_sha256
    if fingerprint:
        same = same | (Submission.fingerprint == fingerprint)
    return session.scalars(select(Submission).where(
        Submission.sequence == sequence, Submission.deleted_at.is_(None), same).order_by(Submission.id)).first()


def day_start(now: datetime) -> datetime:
    return now.replace(hour=0, minute=0, second=0, microsecond=0)


def submissions_today(session: Session, user: User) -> int:
    """Counted over the UTC day; deleted submissions count too, or deleting would reset the limit."""
    since = day_start(utcnow())
    return int(session.scalar(select(func.count(Submission.id)).where(
        Submission.user_id == user.id, Submission.created_at >= since)) or 0)


def check_limit(session: Session, settings: Settings, user: User) -> None:
    if settings.daily_limit <= 0 or user.is_admin:
        return
    used = submissions_today(session, user)
    if used >= settings.daily_limit:
        reset = day_start(datetime.now(timezone.utc)) + timedelta(days=1)
        raise LimitExceeded(
            f"daily submission limit reached: {used} of {settings.daily_limit} today; the limit keeps the "
            f"test set from being tuned to. Try again after {reset:%Y-%m-%d %H:%M} UTC")


def check_meta(catalog: Catalog, meta: SubmissionMeta) -> SubmissionMeta:
    """Resolve sequence and sensor names to their canonical spelling, or say which field is wrong."""
    manifest = catalog.manifest
    errors: dict[str, str] = {}
    updates: dict[str, str] = {}
    try:
        seq = catalog.sequence(meta.sequence)
        updates["sequence"] = seq.name
        if not seq.ground_truth.files:
            errors["sequence"] = str(NotScorable(f"sequence {seq.name} has no ground truth, so it cannot be scored"))
    except KeyError as e:
        errors["sequence"] = str(e.args[0])
    keys = lidar_keys(manifest)
    match = [k for k in keys if k.lower() == meta.sensor.lower() or manifest.sensor(k).name.lower() ==
             meta.sensor.lower()]
    twin = catalog.twin(updates.get("sequence", meta.sequence))
    if match and twin is not None and match[0] not in twin.sensors:
        errors["sensor"] = (f"the digital twin {twin.name} simulated {', '.join(twin.sensors)}, not {match[0]}; "
                            "submit a trajectory of one of those lidars")
    elif match:
        updates["sensor"] = match[0]
    else:
        errors["sensor"] = f"unknown lidar {meta.sensor!r}; use one of {', '.join(keys)}"
    if meta.format and meta.format not in FORMAT_NAMES:
        errors["format"] = f"unknown format {meta.format!r}; use one of {', '.join(FORMAT_NAMES)} or leave it empty"
    if errors:
        raise FieldErrors(errors)
    return meta.model_copy(update=updates)


def create_submission(session: Session, settings: Settings, manifest: Manifest, user: User,
                      meta: SubmissionMeta, filename: str, data: bytes, enforce_limit: bool = True) -> Submission:
    catalog = Catalog.load(manifest, settings.data_dir)
    meta = check_meta(catalog, meta)
    if enforce_limit:
        check_limit(session, settings, user)
    upload = Upload(data, (filename or "trajectory.txt")[-255:], meta.format, meta.sensor, meta.frame)
    try:
        score = score_upload(catalog, meta.sequence, upload)
    except InputError as e:
        raise file_errors(e, data) from None
    except ValueError as e:  # EvaluationError and friends: valid file, but not scorable against this GT
        raise FieldErrors({"file": f"{filename}: {e}"}) from None
    if score.copy_of_ground_truth:
        raise FieldErrors({"file": f"{filename}: {score.copy_of_ground_truth}"})
    duplicate = find_duplicate(session, meta.sequence, score.fingerprint, sha256(data))
    if duplicate is not None:
        raise DuplicateSubmission(duplicate)
    sub = Submission(
        user_id=user.id, sequence=meta.sequence, method=meta.method, sensor=meta.sensor, frame=meta.frame,
        filename=upload.filename, format=score.format, raw=data, raw_sha256=sha256(data),
        paper_url=meta.paper_url, code_url=meta.code_url, cpu_percent=meta.cpu_percent, ram_mb=meta.ram_mb,
        pose_rate_hz=meta.pose_rate_hz, platform=meta.platform, warnings_json="[]",
    )
    score.apply_to(sub)
    session.add(sub)
    session.commit()
    return sub


def create_measured_submission(session: Session, data_dir: Path, manifest: Manifest, user_id: int,
                               sequence: str, data: bytes, run: dict[str, Any], job_id: int | None) -> Submission:
    """A row the system produced itself: the trajectory of a baseline job, scored like an upload (so its APE is
    the leaderboard's), with the resources measured in that run and the run (pipeline, version, parameters,
    platform, job) recorded. Raises like create_submission when the trajectory cannot be scored."""
    from lidarbench.pipeline.baselines.resources import platform_label

    catalog = Catalog.load(manifest, data_dir)
    meta = check_meta(catalog, SubmissionMeta(sequence=sequence, method=measured_method(run), sensor=run["sensor"],
                                              frame="sensor"))
    upload = Upload(data, f"{run['pipeline']}_{meta.sensor}.tum", "tum", meta.sensor, "sensor")
    score = score_upload(catalog, meta.sequence, upload)
    sub = Submission(
        user_id=user_id, sequence=meta.sequence, method=meta.method, sensor=meta.sensor, frame="sensor",
        filename=upload.filename, format=score.format, raw=data, raw_sha256=sha256(data), code_url=run.get("url"),
        cpu_percent=run.get("cpu_percent"), ram_mb=run.get("rss_peak_mb"), pose_rate_hz=run.get("pose_rate_hz"),
        platform=platform_label(run.get("platform") or {}), warnings_json="[]", origin="measured", job_id=job_id,
        run_json=json.dumps({k: run.get(k) for k in MEASURED_KEYS} | {"job_id": job_id}, default=str),
    )
    score.apply_to(sub)
    session.add(sub)
    session.commit()
    return sub


# What a measured row keeps of its run: enough to rerun it exactly and to read its resources.
MEASURED_KEYS = ("pipeline", "version", "source", "url", "params", "sensor", "imu", "frames", "poses", "data_s",
                 "wall_s", "pipeline_s", "cpu_percent", "rss_peak_mb", "rss_mean_mb", "pose_rate_hz", "frames_per_s",
                 "realtime_factor", "platform", "bag")


def measured_method(run: dict[str, Any]) -> str:
    return f"{run['pipeline']} {run['version']}"[:80]


def file_errors(error: InputError, data: bytes) -> FieldErrors:
    """The findings of a rejected file, each with the text of the line it names."""
    lines = data.decode("utf-8", errors="replace").splitlines()
    out = []
    for f in error.findings:
        text = lines[f.line - 1][:200] if f.line and 0 < f.line <= len(lines) else None
        out.append({"severity": f.severity.value, "line": f.line, "column": f.column, "message": f.message,
                    "text": text, "finding": str(f)})
    return FieldErrors({"file": str(error)}, out)


def visible_to(user: User | None, sub: Submission) -> bool:
    return sub.deleted_at is None or (user is not None and user.is_admin)


def check_owner(user: User, sub: Submission) -> None:
    if not (user.is_admin or sub.user_id == user.id):
        raise NotAllowed(f"submission {sub.id} belongs to another user; only its owner or an admin may change it")


def list_for(session: Session, user: User, everyone: bool = False) -> list[Submission]:
    query = select(Submission).order_by(Submission.id.desc())
    if not (everyone and user.is_admin):
        query = query.where(Submission.user_id == user.id, Submission.deleted_at.is_(None))
    return list(session.scalars(query))


def soft_delete(session: Session, user: User, sub: Submission) -> None:
    """Kept in the table (nothing stored is lost) but gone from every page and the ranking."""
    check_owner(user, sub)
    sub.deleted_at = utcnow()
    session.commit()
