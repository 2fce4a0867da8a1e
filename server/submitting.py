"""Creating, listing and moderating submissions: the rules shared by the JSON API and the HTML form."""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from datetime import datetime, timedelta, timezone
from pathlib import Path
from typing import Any

from lidarbench.pipeline.diagnostics import InputError
from lidarbench.pipeline.errors import LidarbenchError
from lidarbench.pipeline.evaluation import AlignmentError, AssociationError
from lidarbench.pipeline.manifest import Manifest
from lidarbench.pipeline.trajectory.formats import FORMAT_NAMES
from lidarbench.server.catalog import Catalog, is_hidden, lidar_keys
from lidarbench.server.models import Submission, UploadReservation, User, utcnow
from lidarbench.server.schemas import SubmissionMeta, text_problem
from lidarbench.server.scoring import NotScorable, Score, Upload, score_upload, sha256
from lidarbench.server.settings import Settings
from sqlalchemy import delete, func, select, update
from sqlalchemy.orm import Session

# A reservation lives while its upload is scored (seconds); one older than this was left by a server that died
# mid-upload and no longer holds a slot.
RESERVATION_TTL = timedelta(minutes=10)


@dataclass
class FieldErrors(LidarbenchError):
    """Problems tied to form fields (HTTP 422). `lines` are the file's failing lines (number, text, message)."""

    fields: dict[str, str]
    lines: list[dict[str, Any]] = field(default_factory=list)

    def __str__(self) -> str:
        return "; ".join(f"{k}: {v}" for k, v in self.fields.items())


class LimitExceeded(LidarbenchError):
    """Daily submission limit reached (HTTP 429 with Retry-After: the seconds until the next UTC day)."""

    def __init__(self, message: str, retry_after: int) -> None:
        super().__init__(message)
        self.retry_after = retry_after


class NotAllowed(LidarbenchError):
    """Not the owner and not an admin (HTTP 403)."""


class DuplicateSubmission(LidarbenchError):
    """The same trajectory is already on the leaderboard (HTTP 409, with a link to it)."""

    def __init__(self, existing: Submission, message: str | None = None) -> None:
        self.submission_id = existing.id
        self.url = f"/submissions/{existing.id}"
        super().__init__(message or (
            f"this trajectory was already submitted as submission {existing.id} ({existing.method}, "
            f"{existing.sensor}, by {existing.user.name}): {self.url}. An identical upload would count the same "
            "run twice; edit that submission instead"))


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


def submissions_today(session: Session, user: User | int) -> int:
    """Counted over the UTC day; deleted submissions count too, or deleting would reset the limit."""
    since = day_start(utcnow())
    user_id = user if isinstance(user, int) else user.id
    return int(session.scalar(select(func.count(Submission.id)).where(
        Submission.user_id == user_id, Submission.created_at >= since)) or 0)


def daily_limit(settings: Settings, user: User) -> int:
    """Submissions `user` may make per UTC day (0: unlimited); admins have their own, larger limit."""
    return settings.admin_daily_limit if user.is_admin else settings.daily_limit


def reserve_slot(session: Session, settings: Settings, user: User) -> int | None:
    """Count today's submissions and take a slot in one transaction; the reservation's id (None: no limit).

    The user's row is updated first: PostgreSQL then holds that row's lock and SQLite its database write lock
    until the commit, so concurrent uploads of one user count one after another (counting, scoring and then
    inserting let 30 of 30 simultaneous uploads through a limit of 20). Scoring runs after the commit, with
    the slot held by the reservation row."""
    limit, user_id = daily_limit(settings, user), user.id
    if limit <= 0:
        return None
    session.rollback()  # a fresh transaction that starts with the lock
    session.execute(update(User).where(User.id == user_id).values(is_admin=User.is_admin))
    now = utcnow()
    held = session.scalar(select(func.count(UploadReservation.id)).where(
        UploadReservation.user_id == user_id, UploadReservation.created_at > now - RESERVATION_TTL)) or 0
    used = submissions_today(session, user_id) + int(held)
    if used >= limit:
        session.rollback()
        reset = day_start(datetime.now(timezone.utc)) + timedelta(days=1)
        wait = max(1, int((reset - datetime.now(timezone.utc)).total_seconds()))
        raise LimitExceeded(
            f"daily submission limit reached: {used} of {limit} today; the limit keeps the test set from being "
            f"tuned to. Try again after {reset:%Y-%m-%d %H:%M} UTC", wait)
    reservation = UploadReservation(user_id=user_id, created_at=now)
    session.add(reservation)
    session.commit()
    return reservation.id


def release_slot(session: Session, reservation: int | None) -> None:
    """Give the slot back (the upload was refused) or drop it once its submission row is in the same commit."""
    if reservation is not None:
        session.execute(delete(UploadReservation).where(UploadReservation.id == reservation))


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
    problem = text_problem(filename or "")
    if problem:
        raise FieldErrors({"file": f"the file name {problem}"})
    reservation = reserve_slot(session, settings, user) if enforce_limit else None
    try:
        sub = _score_and_store(session, catalog, user, meta, filename, data, reservation)
    except BaseException:
        session.rollback()
        release_slot(session, reservation)
        session.commit()
        raise
    return sub


def _score_and_store(session: Session, catalog: Catalog, user: User, meta: SubmissionMeta, filename: str,
                     data: bytes, reservation: int | None) -> Submission:
    upload = Upload(data, (filename or "trajectory.txt")[-255:], meta.format, meta.sensor, meta.frame)
    score = checked_score(session, catalog, meta.sequence, upload, filename)
    sub = Submission(
        user_id=user.id, sequence=meta.sequence, method=meta.method, sensor=meta.sensor, frame=meta.frame,
        filename=upload.filename, format=score.format, raw=data, raw_sha256=sha256(data),
        paper_url=meta.paper_url, code_url=meta.code_url, cpu_percent=meta.cpu_percent, ram_mb=meta.ram_mb,
        pose_rate_hz=meta.pose_rate_hz, platform=meta.platform, warnings_json="[]",
    )
    score.apply_to(sub)
    session.add(sub)
    release_slot(session, reservation)  # the submission takes the slot in the same commit
    session.commit()
    return sub


def checked_score(session: Session, catalog: Catalog, sequence: str, upload: Upload, name: str) -> Score:
    """The upload's score, or the refusal every row gets (uploaded or measured): unreadable lines, a valid file
    that cannot be scored against this ground truth, a copy of the ground truth (never for a digital twin,
    whose truth is exact), or a trajectory already on the leaderboard."""
    try:
        score = score_upload(catalog, sequence, upload)
    except InputError as e:
        raise file_errors(e, upload.data) from None
    except ValueError as e:  # EvaluationError and friends: valid file, but not scorable against this GT
        message = evaluation_message(e, is_hidden(session, sequence))
        raise FieldErrors({"file": f"{name}: {message}"}) from None
    if score.copy_of_ground_truth:
        raise FieldErrors({"file": f"{name}: {score.copy_of_ground_truth}"})
    duplicate = find_duplicate(session, sequence, score.fingerprint, sha256(upload.data))
    if duplicate is not None:
        raise DuplicateSubmission(duplicate)
    return score


def evaluation_message(error: ValueError, hidden: bool) -> str:
    """What the web says when a valid file cannot be scored. Never the CLI's flags (a web user cannot pass
    them), and for hidden ground truth nothing about the reference (its pose count or time span)."""
    if isinstance(error, AssociationError) and error.estimate is not None:
        est = error.estimate
        around = "" if hidden or error.reference is None else (
            f" (the ground truth spans {error.reference.first:.6f} .. {error.reference.last:.6f} s)")
        return (f"no stamp of the trajectory ({est.poses} poses, {est.first:.6f} .. {est.last:.6f} s) matches a "
                f"ground-truth stamp within {error.max_diff} s{around}: give the stamps in the sequence's time, in "
                "seconds since the epoch as in the bag")
    if isinstance(error, AlignmentError):
        return ("the matched positions are degenerate (collinear or a single point), so the SE(3) alignment the "
                "leaderboard uses is not defined; upload a trajectory that moves in more than one direction")
    if hidden:
        return "the trajectory cannot be scored against the hidden ground truth of this sequence"
    text = str(error)
    if "--" in text:  # a hint written for the command line
        text = "; ".join(p for p in re.split(r"\s*(?:;|—)\s*", text) if "--" not in p) or "cannot be scored"
    return text


def create_measured_submission(session: Session, data_dir: Path, manifest: Manifest, user_id: int,
                               sequence: str, data: bytes, run: dict[str, Any], job_id: int | None,
                               refuse_remeasure: bool = False) -> Submission:
    """A row the system produced itself: the trajectory of a baseline job or a benchmark cell, scored like an
    upload (so its APE is the leaderboard's, with the same refusals: checked_score), with the resources
    measured in that run and the run (pipeline, version, parameters, platform, job) recorded.

    `refuse_remeasure`: a live measured row of the same pipeline, version and parameters on the same sequence
    and lidar is a DuplicateSubmission too (a benchmark rerun must not add the cell twice); a baseline job's
    rerun is a deliberate new measurement and passes False (an identical trajectory is still stored once)."""
    from lidarbench.pipeline.baselines.resources import platform_label

    catalog = Catalog.load(manifest, data_dir)
    meta = check_meta(catalog, SubmissionMeta(sequence=sequence, method=measured_method(run), sensor=run["sensor"],
                                              frame="sensor"))
    upload = Upload(data, f"{run['pipeline']}_{meta.sensor}.tum"[-255:], "tum", meta.sensor, "sensor")
    score = checked_score(session, catalog, meta.sequence, upload, upload.filename)  # a bad file is a 422 first
    if refuse_remeasure:
        existing = find_measured(session, meta.sequence, meta.sensor, meta.method, run.get("params") or {})
        if existing is not None:
            raise DuplicateSubmission(existing, (
                f"{meta.method} with these parameters on {meta.sequence} / {meta.sensor} was already measured as "
                f"submission {existing.id}: /submissions/{existing.id}. Delete that row to measure it again"))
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


def find_measured(session: Session, sequence: str, sensor: str, method: str,
                  params: dict[str, Any]) -> Submission | None:
    """The live measured row of this pipeline/version (`method`) and parameters on the sequence's lidar."""
    wanted = json.dumps(params, sort_keys=True, default=str)
    rows = session.scalars(select(Submission).where(
        Submission.origin == "measured", Submission.sequence == sequence, Submission.sensor == sensor,
        Submission.method == method, Submission.deleted_at.is_(None)).order_by(Submission.id))
    return next((r for r in rows if json.dumps((r.run or {}).get("params") or {}, sort_keys=True,
                                               default=str) == wanted), None)


# What a measured row keeps of its run: enough to rerun it exactly and to read its resources.
MEASURED_KEYS = ("pipeline", "version", "source", "url", "params", "sensor", "imu", "frames", "poses", "data_s",
                 "wall_s", "pipeline_s", "cpu_percent", "rss_peak_mb", "rss_mean_mb", "pose_rate_hz", "frames_per_s",
                 "realtime_factor", "platform", "bag", "label", "node")


def measured_method(run: dict[str, Any]) -> str:
    """The ranking's name of a measured row: the benchmark's label of the setting (else the pipeline) and the
    pipeline's version."""
    return f"{run.get('label') or run['pipeline']} {run.get('version') or ''}".strip()[:80]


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
