"""Where job processes run: `LocalExecutor` (worker processes of the server, the default) or `DaskExecutor`
(`lidarbench serve --scheduler ADDRESS`: one Dask task per job, which runs the same worker entry point in a
child process on whichever node the scheduler picks).

Both run `server.jobs.worker.run_job`, so progress, log tail, heartbeat and the cancel flag travel through
the jobs table in either case: a job's state survives a server restart as a row, and the server needs no
connection to the task to show it. (Dask's pub/sub would lose messages while the server restarts.) The
price: Dask workers must reach the database, i.e. PostgreSQL, or SQLite on a filesystem they share."""

from __future__ import annotations

import json
import multiprocessing
import os
import signal
import subprocess
import sys
import time
import uuid
from dataclasses import asdict, dataclass, field, replace
from multiprocessing.process import BaseProcess
from typing import TYPE_CHECKING, Any, Protocol

from lidarbench.server.jobs.worker import WorkerArgs, run_job

if TYPE_CHECKING:
    from distributed import Client, Future
    from sqlalchemy import Engine

STOP_POLL_S = 0.5
# Job kinds that submit tasks of their own to the cluster (groundtruth: the NDT chunks). Their task gives its
# worker slot back while it waits on its child, or a cluster of one single-thread worker would deadlock; the
# price is that the job's own build-map stage shares that worker with one other task.
HANDS_OUT_TASKS = ("groundtruth",)
WORKERS_TTL_S = 2.0


class Executor(Protocol):
    def free_slots(self) -> int:
        """How many more jobs may start now."""

    def start(self, args: WorkerArgs, resources: dict[str, float] | None) -> None: ...

    def active(self) -> list[int]: ...

    def ended(self) -> dict[int, str]:
        """Jobs whose runner has ended since the last call, with a reason should the job row still be active
        (the worker records a normal end itself)."""

    def terminate(self, job_id: int) -> None:
        """Stop the job's process now (after its cancel grace period, or on shutdown)."""

    def close(self) -> None: ...


@dataclass
class LocalExecutor:
    """One "spawn" process per job on this machine, at most `workers` at once."""

    workers: int
    _running: dict[int, BaseProcess] = field(default_factory=dict)

    def free_slots(self) -> int:
        return self.workers - len(self._running)

    def start(self, args: WorkerArgs, resources: dict[str, float] | None) -> None:
        process = multiprocessing.get_context("spawn").Process(target=run_job, args=(args,),
                                                               name=f"lidarbench-job-{args.job_id}")
        process.start()
        self._running[args.job_id] = process

    def active(self) -> list[int]:
        return list(self._running)

    def ended(self) -> dict[int, str]:
        out = {}
        for job_id, process in list(self._running.items()):
            if not process.is_alive():
                process.join()
                del self._running[job_id]
                out[job_id] = (f"the worker process exited with code {process.exitcode} before finishing "
                               "(out of memory or killed?)")
        return out

    def terminate(self, job_id: int) -> None:
        process = self._running.pop(job_id, None)
        if process is not None:
            process.terminate()
            process.join(timeout=5)

    def close(self) -> None:
        for job_id in list(self._running):
            self.terminate(job_id)


@dataclass
class DaskExecutor:
    """Jobs as tasks of the Dask cluster at `address`; as many at once as the cluster has worker threads."""

    address: str
    _client: Client | None = None
    _futures: dict[int, Future] = field(default_factory=dict)
    _stops: dict[int, str] = field(default_factory=dict)
    _workers: tuple[float, dict[str, Any]] = (0.0, {})  # (monotonic time, scheduler_info workers): a cache

    def client(self) -> Client:
        if self._client is None:
            from distributed import Client

            self._client = Client(self.address, timeout="10s", set_as_default=False)
        return self._client

    def workers(self) -> dict[str, Any]:
        """The cluster's workers, asked of the scheduler at most every WORKERS_TTL_S (the dispatcher polls often)."""
        at, workers = self._workers
        if time.monotonic() - at > WORKERS_TTL_S:
            workers = dict(self.client().scheduler_info(n_workers=-1).get("workers", {}))
            self._workers = (time.monotonic(), workers)
        return workers

    def free_slots(self) -> int:
        return sum(int(w.get("nthreads", 1)) for w in self.workers().values()) - len(self._futures)

    def advertised(self) -> set[str]:
        """The resource names the cluster's workers advertise (bag-<Sequence> for the bags they hold)."""
        return {name for info in self.workers().values() for name in (info.get("resources") or {})}

    def start(self, args: WorkerArgs, resources: dict[str, float] | None) -> None:
        stop = f"lidarbench-job-{args.job_id}-stop-{uuid.uuid4().hex[:6]}"
        args = replace(args, scheduler=self.address)
        # a lost worker's task is rescheduled by Dask itself; run_on_dask then restarts the job from scratch
        self._futures[args.job_id] = self.client().submit(run_on_dask, args, stop, key=stop.replace("-stop-", "-"),
                                                          pure=False, resources=resources)
        self._stops[args.job_id] = stop

    def active(self) -> list[int]:
        return list(self._futures)

    def ended(self) -> dict[int, str]:
        out = {}
        for job_id, future in list(self._futures.items()):
            if not future.done():
                continue
            del self._futures[job_id]
            self._stops.pop(job_id, None)
            if future.status == "error":
                out[job_id] = f"the Dask task failed: {type(future.exception()).__name__}: {future.exception()}"
            elif future.status == "cancelled":
                out[job_id] = "the Dask task was cancelled (its worker or the scheduler went away?)"
            else:
                result = future.result()
                out[job_id] = (f"the worker process on {result['node']} exited with code {result['exit_code']} "
                               "before finishing (out of memory or killed?)")
        return out

    def terminate(self, job_id: int) -> None:
        from distributed import Event

        future, stop = self._futures.pop(job_id, None), self._stops.pop(job_id, None)
        if stop:
            Event(stop, client=self.client()).set()  # a running task kills its child process
        if future is not None:
            future.cancel()  # a task that has not started yet never will

    def close(self) -> None:
        for job_id in list(self._futures):
            self.terminate(job_id)
        if self._client is not None:
            self._client.close()
            self._client = None


def run_on_dask(args: WorkerArgs, stop_event: str) -> dict[str, Any]:
    """The Dask task of a job (on a worker): the job's worker entry point in a child process of its own
    session, killed when the stop event is set or the job row stops being active (interrupted by a
    restarted server, say). Returns how the child ended."""
    from distributed import Event, get_worker, secede
    from lidarbench.server.db import make_engine

    node = str(get_worker().address)
    if args.kind in HANDS_OUT_TASKS:
        secede()  # its child waits on tasks of its own (NDT chunks): holding this slot could leave none to run them
    engine = make_engine(args.db_url)
    try:
        _reclaim_after_worker_loss(engine, args.job_id)
        child_args = {**asdict(args), "parent_pid": os.getpid(), "node": node}
        child = subprocess.Popen([sys.executable, "-m", "lidarbench.server.jobs.worker", json.dumps(child_args)],
                                 start_new_session=True)
        event = Event(stop_event)
        while child.poll() is None:
            if event.is_set() or not _still_active(engine, args.job_id):
                _kill_session(child.pid)
                child.wait()
                break
            time.sleep(STOP_POLL_S)
    finally:
        engine.dispose()
    return {"exit_code": child.returncode, "node": node}


def _reclaim_after_worker_loss(engine: Engine, job_id: int) -> None:
    """A job left 'running' when its task starts was running on a worker that was lost: start it afresh."""
    from lidarbench.server.models import Job
    from sqlalchemy import update

    with engine.begin() as conn:
        conn.execute(update(Job).where(Job.id == job_id, Job.status == "running").values(
            status="starting", message="restarted: the Dask worker running it was lost"))


def _still_active(engine: Engine, job_id: int) -> bool:
    from lidarbench.server.models import Job
    from sqlalchemy import select

    with engine.connect() as conn:
        return conn.scalar(select(Job.status).where(Job.id == job_id)) in ("starting", "running")


def _kill_session(pid: int) -> None:
    try:
        os.killpg(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
