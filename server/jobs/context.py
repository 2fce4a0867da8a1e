"""What a job function receives: its parameters, where to write artifacts, and a Progress."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lidarbench.pipeline.progress import Progress
from sqlalchemy.orm import Session, sessionmaker


@dataclass(frozen=True)
class JobContext:
    job_id: int
    kind: str
    sequence: str | None
    params: dict[str, Any]
    data_dir: Path
    artifacts: Path
    manifest_path: Path | None
    progress: Progress
    sessions: sessionmaker[Session]
    scheduler: str | None = None  # `serve --scheduler`: the cluster a job may hand parts of its work to

    def sequence_dir(self) -> Path:
        if not self.sequence:
            raise ValueError(f"job kind {self.kind!r} needs a sequence")
        return self.data_dir / "sequences" / self.sequence
