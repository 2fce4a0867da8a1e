"""Starts queued jobs on an executor (local worker processes, or a Dask cluster with `serve --scheduler`),
reaps them, and terminates cancelled jobs that do not stop by themselves within the grace period."""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from lidarbench.pipeline.benchmark.matrix import bag_resource
from lidarbench.server.jobs.executors import DaskExecutor, Executor, LocalExecutor
from lidarbench.server.jobs.kinds import job_kinds
from lidarbench.server.jobs.store import artifacts_dir
from lidarbench.server.jobs.worker import WorkerArgs
from lidarbench.server.models import Job, utcnow
from lidarbench.server.settings import Settings
from sqlalchemy import select, update
from sqlalchemy.orm import Session, sessionmaker


def make_executor(settings: Settings) -> Executor:
    return DaskExecutor(settings.scheduler) if settings.scheduler else LocalExecutor(settings.workers)


@dataclass
class Dispatcher:
    settings: Settings
    sessions: sessionmaker[Session]
    executor: Executor | None = None
    _cancel_seen: dict[int, float] = field(default_factory=dict)
    _wake: threading.Event = field(default_factory=threading.Event)
    _stop: threading.Event = field(default_factory=threading.Event)
    _thread: threading.Thread | None = None

    def start(self) -> None:
        self.executor = self.executor or make_executor(self.settings)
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
        if self.executor is None:
            return
        for job_id in self.executor.active():
            self.executor.terminate(job_id)
            self._finish(job_id, "interrupted", "the server was stopped while this job ran; re-run it")
        self.executor.close()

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

    @property
    def _executor(self) -> Executor:
        if self.executor is None:
            raise RuntimeError("the dispatcher has not been started")
        return self.executor

    def _launch(self) -> None:
        free = self._executor.free_slots()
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
        """Hand the job to the executor; on a Dask cluster whose workers name the bags they hold
        (`--resources bag-<Sequence>=N`), it goes to a worker holding its sequence."""
        out = artifacts_dir(self.settings.data_dir, job).resolve()
        session.execute(update(Job).where(Job.id == job.id).values(artifacts_dir=str(out)))
        session.commit()
        manifest = self.settings.manifest_path or os.environ.get("LIDARBENCH_MANIFEST")
        args = WorkerArgs(self.settings.database_url, job.id, job.kind, target, job.sequence, job.params,
                          str(Path(self.settings.data_dir).resolve()), str(out),
                          str(manifest) if manifest else None, os.getpid())
        self._executor.start(args, self._resources(job.sequence))

    def _resources(self, sequence: str | None) -> dict[str, float] | None:
        if not sequence or not isinstance(self._executor, DaskExecutor):
            return None
        wanted = bag_resource(sequence)
        return {wanted: 1} if wanted in self._executor.advertised() else None

    def _reap(self) -> None:
        for job_id, reason in self._executor.ended().items():
            self._cancel_seen.pop(job_id, None)
            self._finish(job_id, "failed", reason)

    def _enforce_cancels(self) -> None:
        active = self._executor.active()
        if not active:
            return
        with self.sessions() as session:
            cancelled = set(session.scalars(select(Job.id).where(
                Job.id.in_(active), Job.cancel_requested.is_(True))))
        now = time.monotonic()
        for job_id in cancelled:
            seen = self._cancel_seen.setdefault(job_id, now)
            if now - seen >= self.settings.cancel_grace_s:
                self._executor.terminate(job_id)
                del self._cancel_seen[job_id]
                self._finish(job_id, "cancelled", "cancelled; the job did not stop by itself and was terminated")

    def _finish(self, job_id: int, status: str, error: str) -> None:
        """Record an end the worker could not record itself (only if it is still marked active)."""
        with self.sessions() as session:
            session.execute(update(Job).where(Job.id == job_id, Job.status.in_(("starting", "running")))
                            .values(status=status, error=error, finished_at=utcnow()))
            session.commit()
