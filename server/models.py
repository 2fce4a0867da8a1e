"""SQLAlchemy models: users, submissions, jobs and per-sequence settings.

The schema is created and upgraded by the Alembic revisions in server/migrations; keep the two in step."""

from __future__ import annotations

import json
from datetime import datetime, timezone
from typing import Any

from sqlalchemy import Boolean, DateTime, Float, ForeignKey, Integer, LargeBinary, String, Text
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship


def utcnow() -> datetime:
    return datetime.now(timezone.utc).replace(tzinfo=None)


class Base(DeclarativeBase):
    pass


class User(Base):
    __tablename__ = "users"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(80), unique=True)
    token_hash: Mapped[str] = mapped_column(String(64), unique=True)
    is_admin: Mapped[bool] = mapped_column(Boolean, default=False)
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)


class Submission(Base):
    __tablename__ = "submissions"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    user_id: Mapped[int] = mapped_column(ForeignKey("users.id"), index=True)
    sequence: Mapped[str] = mapped_column(String(40), index=True)
    method: Mapped[str] = mapped_column(String(80))
    sensor: Mapped[str] = mapped_column(String(16))
    frame: Mapped[str] = mapped_column(String(16))
    filename: Mapped[str] = mapped_column(String(255))
    format: Mapped[str] = mapped_column(String(32))
    raw: Mapped[bytes] = mapped_column(LargeBinary)
    raw_sha256: Mapped[str] = mapped_column(String(64))
    paper_url: Mapped[str | None] = mapped_column(String(500), nullable=True)
    code_url: Mapped[str | None] = mapped_column(String(500), nullable=True)
    cpu_percent: Mapped[float | None] = mapped_column(Float, nullable=True)
    ram_mb: Mapped[float | None] = mapped_column(Float, nullable=True)
    pose_rate_hz: Mapped[float | None] = mapped_column(Float, nullable=True)
    platform: Mapped[str | None] = mapped_column(String(80), nullable=True)
    # "user": uploaded, resources self-reported; "measured": produced by a baseline job here (resources measured,
    # the pipeline run in run_json); the paper's "published" figures are rows of the leaderboard, not stored here.
    origin: Mapped[str] = mapped_column(String(16), default="user", server_default="user", index=True)
    job_id: Mapped[int | None] = mapped_column(Integer, nullable=True)
    run_json: Mapped[str | None] = mapped_column(Text, nullable=True)
    status: Mapped[str] = mapped_column(String(16), default="scored")
    gt_file: Mapped[str | None] = mapped_column(String(255), nullable=True)
    ape_mean: Mapped[float | None] = mapped_column(Float, nullable=True)
    ape_std: Mapped[float | None] = mapped_column(Float, nullable=True)
    ape_rmse: Mapped[float | None] = mapped_column(Float, nullable=True)
    coverage: Mapped[float | None] = mapped_column(Float, nullable=True)
    matched: Mapped[int | None] = mapped_column(Integer, nullable=True)
    diverged: Mapped[bool] = mapped_column(Boolean, default=False)
    diverged_reason: Mapped[str | None] = mapped_column(Text, nullable=True)
    rpe_mean: Mapped[float | None] = mapped_column(Float, nullable=True)  # RPE over 1 m of path (m)
    kitti_t_percent: Mapped[float | None] = mapped_column(Float, nullable=True)  # KITTI segment metric (%)
    fingerprint: Mapped[str | None] = mapped_column(String(64), nullable=True, index=True)  # guards.fingerprint
    score_json: Mapped[str | None] = mapped_column(Text, nullable=True)
    warnings_json: Mapped[str] = mapped_column(Text, default="[]")
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow, index=True)
    updated_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow, onupdate=utcnow)
    deleted_at: Mapped[datetime | None] = mapped_column(DateTime, nullable=True)

    user: Mapped[User] = relationship(lazy="joined")

    @property
    def score(self) -> dict[str, Any] | None:
        return json.loads(self.score_json) if self.score_json else None

    @property
    def warnings(self) -> list[str]:
        return list(json.loads(self.warnings_json or "[]"))

    @property
    def run(self) -> dict[str, Any] | None:
        """The pipeline run of a measured row: pipeline, version, params, sensor, resources, platform, job."""
        return json.loads(self.run_json) if self.run_json else None


class Job(Base):
    __tablename__ = "jobs"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    kind: Mapped[str] = mapped_column(String(32), index=True)
    sequence: Mapped[str | None] = mapped_column(String(40), nullable=True)
    params_json: Mapped[str] = mapped_column(Text, default="{}")
    status: Mapped[str] = mapped_column(String(16), default="queued", index=True)
    progress: Mapped[float] = mapped_column(Float, default=0.0)
    stage: Mapped[str | None] = mapped_column(String(200), nullable=True)
    message: Mapped[str | None] = mapped_column(Text, nullable=True)
    log_tail: Mapped[str] = mapped_column(Text, default="")
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    result_json: Mapped[str | None] = mapped_column(Text, nullable=True)
    artifacts_dir: Mapped[str | None] = mapped_column(String(500), nullable=True)
    user_id: Mapped[int | None] = mapped_column(ForeignKey("users.id"), nullable=True)
    rerun_of: Mapped[int | None] = mapped_column(ForeignKey("jobs.id"), nullable=True)
    cancel_requested: Mapped[bool] = mapped_column(Boolean, default=False)
    pid: Mapped[int | None] = mapped_column(Integer, nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)
    started_at: Mapped[datetime | None] = mapped_column(DateTime, nullable=True)
    finished_at: Mapped[datetime | None] = mapped_column(DateTime, nullable=True)
    heartbeat_at: Mapped[datetime | None] = mapped_column(DateTime, nullable=True)

    @property
    def params(self) -> dict[str, Any]:
        return dict(json.loads(self.params_json or "{}"))

    @property
    def result(self) -> dict[str, Any] | None:
        return json.loads(self.result_json) if self.result_json else None


class LoginSession(Base):
    """A browser's login: the cookie holds a random session id whose SHA-256 is stored here (never the API token),
    so a session expires, ends at logout, and a stolen cookie is not a long-lived API credential."""

    __tablename__ = "login_sessions"

    id_hash: Mapped[str] = mapped_column(String(64), primary_key=True)
    user_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"), index=True)
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)
    expires_at: Mapped[datetime] = mapped_column(DateTime, index=True)


class UploadReservation(Base):
    """A slot of the daily limit held by an upload while it is scored (see server.submitting.reserve_slot)."""

    __tablename__ = "upload_reservations"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    user_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"), index=True)
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)


class SequenceSetting(Base):
    """Admin settings per sequence; a sequence without a row has the defaults."""

    __tablename__ = "sequence_settings"

    name: Mapped[str] = mapped_column(String(40), primary_key=True)
    hidden_ground_truth: Mapped[bool] = mapped_column(Boolean, default=False)
    updated_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow, onupdate=utcnow)
