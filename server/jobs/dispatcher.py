"""Starts queued jobs in worker processes (one process per job, at most `workers` at once), reaps them,
and terminates cancelled jobs that do not stop by themselves within the grace period."""

from __future__ import annotations

import multiprocessing
import os
import threading
import time
from dataclasses import dataclass, field
from multiprocessing.process import BaseProcess
from pathlib import Path

from lidarbench.server.jobs.kinds import job_kinds
from lidarbench.server.jobs.store import artifacts_dir
from lidarbench.server.jobs.worker import WorkerArgs, run_job
from lidarbench.server.models import Job, utcnow
from lidarbench.server.settings import Settings
from sqlalchemy import select, update
from sqlalchemy.orm import Session, sessionmaker


@dataclass
class _Running:
    process: BaseProcess
    cancel_seen_at: float | None = None


@dataclass
class Dispatcher:
    settings: Settings
    sessions: sessionmaker[Session]
    _running: dict[int, _Running] = field(default_factory=dict)
    _wake: threading.Event = field(default_factory=threading.Event)
    _stop: threading.Event = field(default_factory=threading.Event)
    _thread: threading.Thread | None = None

    def start(self) -> None:
        self._thread = threading.Thread(target=self._loop, name="job-dispatcher", daemon=True)
        self._thread.start()

    def wake(self) -> None:
        self._wake.set()

    def stop(self) -> None:
        """On shutdown: stop workers; their jobs are recorded as interrupted, ready for a re-run."""
        self._stop.set()
        self._wake.set()
        if self._thread:
            self._thread.join(timeout=10)
        for job_id, run in list(self._running.items()):
            run.process.terminate()
            run.process.join(timeout=5)
            self._finish(job_id, "interrupted", "the server was stopped while this job ran; re-run it")
        self._running.clear()

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                self._reap()
                self._enforce_cancels()
                self._launch()
            except Exception as e:  # a database hiccup must not kill the dispatcher thread
                print(f"lidarbench job dispatcher: {type(e).__name__}: {e}", flush=True)
            self._wake.wait(self.settings.job_poll_s)
            self._wake.clear()

    def _launch(self) -> None:
        free = self.settings.workers - len(self._running)
        if free <= 0:
            return
        kinds = job_kinds(self.settings.extra_job_kinds)
        with self.sessions() as session:
            queued = session.scalars(select(Job).where(Job.status == "queued").order_by(Job.id).limit(free)).all()
            for job in queued:
                claimed = session.execute(update(Job).where(Job.id == job.id, Job.status == "queued")
                                          .values(status="starting")).rowcount
                session.commit()
                if not claimed:
                    continue
                kind = kinds.get(job.kind)
                if kind is None:
                    self._finish(job.id, "failed", f"unknown job kind {job.kind!r}")
                    continue
                self._spawn(session, job, kind.target)

    def _spawn(self, session: Session, job: Job, target: str) -> None:
        out = artifacts_dir(self.settings.data_dir, job).resolve()
        session.execute(update(Job).where(Job.id == job.id).values(artifacts_dir=str(out)))
        session.commit()
        manifest = self.settings.manifest_path or os.environ.get("LIDARBENCH_MANIFEST")
        args = WorkerArgs(self.settings.database_url, job.id, job.kind, target, job.sequence, job.params,
                          str(Path(self.settings.data_dir).resolve()), str(out),
                          str(manifest) if manifest else None, os.getpid())
        process = multiprocessing.get_context("spawn").Process(target=run_job, args=(args,),
                                                               name=f"lidarbench-job-{job.id}")
        process.start()
        self._running[job.id] = _Running(process)

    def _reap(self) -> None:
        for job_id, run in list(self._running.items()):
            if run.process.is_alive():
                continue
            run.process.join()
            del self._running[job_id]
            self._finish(job_id, "failed", f"the worker process exited with code {run.process.exitcode} "
                                           "before finishing (out of memory or killed?)")

    def _enforce_cancels(self) -> None:
        if not self._running:
            return
        with self.sessions() as session:
            cancelled = set(session.scalars(select(Job.id).where(
                Job.id.in_(list(self._running)), Job.cancel_requested.is_(True))))
        now = time.monotonic()
        for job_id in cancelled:
            run = self._running[job_id]
            run.cancel_seen_at = run.cancel_seen_at or now
            if now - run.cancel_seen_at >= self.settings.cancel_grace_s:
                run.process.terminate()
                run.process.join(timeout=5)
                del self._running[job_id]
                self._finish(job_id, "cancelled", "cancelled; the job did not stop by itself and was terminated")

    def _finish(self, job_id: int, status: str, error: str) -> None:
        """Record an end the worker could not record itself (only if it is still marked active)."""
        with self.sessions() as session:
            session.execute(update(Job).where(Job.id == job_id, Job.status.in_(("starting", "running")))
                            .values(status=status, error=error, finished_at=utcnow()))
            session.commit()
