"""Writes a running job's progress, stage and log tail to the jobs table, a few times a second at most,
and answers `should_stop` from the table's cancel flag."""

from __future__ import annotations

import threading
import time
from collections import deque
from pathlib import Path

from lidarbench.pipeline.progress import Progress
from lidarbench.server.models import Job, utcnow
from sqlalchemy import select, update
from sqlalchemy.orm import Session, sessionmaker

LOG_TAIL_LINES = 200


class JobReporter:
    def __init__(self, sessions: sessionmaker[Session], job_id: int, log_file: Path,
                 interval_s: float = 0.5) -> None:
        self._sessions = sessions
        self._job_id = job_id
        self._log_file = log_file
        self._interval = interval_s
        self._lock = threading.Lock()
        self._tail: deque[str] = deque(maxlen=LOG_TAIL_LINES)
        self._state: dict[str, object] = {}
        self._dirty = False
        self._last_flush = 0.0
        self._last_check = 0.0
        self._cancel = False

    def progress(self) -> Progress:
        return Progress(report=self.report, should_stop=self.should_stop, log=self.log)

    def report(self, stage: str, fraction: float, message: str) -> None:
        with self._lock:
            self._state.update(stage=stage[:200], progress=round(100.0 * fraction, 2), message=message or None)
            self._dirty = True
        self._maybe_flush()

    def log(self, line: str) -> None:
        with self._lock:
            for part in str(line).splitlines() or [""]:
                self._tail.append(part)
            self._dirty = True
            with open(self._log_file, "a", encoding="utf-8") as f:
                f.write(str(line).rstrip("\n") + "\n")
        self._maybe_flush()

    def should_stop(self) -> bool:
        now = time.monotonic()
        if not self._cancel and now - self._last_check >= self._interval:
            self._last_check = now
            with self._sessions() as session:
                self._cancel = bool(session.scalar(select(Job.cancel_requested).where(Job.id == self._job_id)))
        return self._cancel

    def _maybe_flush(self) -> None:
        if time.monotonic() - self._last_flush >= self._interval:
            self.flush()

    def flush(self) -> None:
        with self._lock:
            if not self._dirty:
                return
            values = dict(self._state, log_tail="\n".join(self._tail), heartbeat_at=utcnow())
            self._dirty = False
            self._last_flush = time.monotonic()
        with self._sessions() as session:
            # Only while running: a job the restarted server marked interrupted stays so.
            session.execute(update(Job).where(Job.id == self._job_id, Job.status == "running").values(**values))
            session.commit()

    def log_tail(self) -> str:
        with self._lock:
            return "\n".join(self._tail)
