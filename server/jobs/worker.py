"""The entry point of a job's worker process: started with the multiprocessing "spawn" method by the local
executor, or as `python -m lidarbench.server.jobs.worker ARGS_JSON` by a Dask task (server.jobs.executors)."""

from __future__ import annotations

import os
import threading
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lidarbench.pipeline.diagnostics import InputError
from lidarbench.pipeline.errors import LidarbenchError
from lidarbench.pipeline.progress import Cancelled
from lidarbench.server.db import make_engine, session_factory
from lidarbench.server.jobs.context import JobContext
from lidarbench.server.jobs.kinds import resolve
from lidarbench.server.jobs.reporter import JobReporter
from lidarbench.server.models import Job, utcnow
from sqlalchemy import update


@dataclass(frozen=True)
class WorkerArgs:
    db_url: str
    job_id: int
    kind: str
    target: str
    sequence: str | None
    params: dict[str, Any]
    data_dir: str
    artifacts: str
    manifest_path: str | None
    parent_pid: int
    node: str | None = None  # the Dask worker running the job (None: a local worker process)
    scheduler: str | None = None  # the Dask scheduler of `serve --scheduler`: jobs may spread work over it


def run_job(args: WorkerArgs) -> None:
    engine = make_engine(args.db_url)
    sessions = session_factory(engine)
    artifacts = Path(args.artifacts)
    artifacts.mkdir(parents=True, exist_ok=True)
    reporter = JobReporter(sessions, args.job_id, artifacts / "job.log")
    with sessions() as session:
        claimed = session.execute(
            update(Job).where(Job.id == args.job_id, Job.status == "starting")
            .values(status="running", pid=os.getpid(), started_at=utcnow(), heartbeat_at=utcnow())
        ).rowcount
        session.commit()
    if not claimed:
        return
    threading.Thread(target=_watch_parent, args=(args.parent_pid, reporter), daemon=True).start()
    ctx = JobContext(args.job_id, args.kind, args.sequence, args.params, Path(args.data_dir), artifacts,
                     Path(args.manifest_path) if args.manifest_path else None, reporter.progress(), sessions,
                     args.scheduler)
    if args.node:
        reporter.log(f"running on Dask worker {args.node}")
    status, result, error = _call(args.target, ctx, reporter)
    reporter.flush()
    values: dict[str, Any] = dict(status=status, error=error, finished_at=utcnow(), log_tail=reporter.log_tail())
    if status == "succeeded":
        values["progress"] = 100.0
        import json

        values["result_json"] = json.dumps(result, default=str)
    with sessions() as session:
        session.execute(update(Job).where(Job.id == args.job_id, Job.status == "running").values(**values))
        session.commit()
    engine.dispose()


def _call(target: str, ctx: JobContext, reporter: JobReporter) -> tuple[str, dict[str, Any] | None, str | None]:
    try:
        result = resolve(target)(ctx)
        return "succeeded", dict(result or {}), None
    except Cancelled as e:
        reporter.log(f"cancelled: {e}")
        return "cancelled", None, None
    except InputError as e:
        for f in e.findings:
            reporter.log(str(f))
        return "failed", None, str(e)
    except LidarbenchError as e:  # a setting or input the pipeline cannot use: the message says which
        reporter.log(str(e))
        return "failed", None, str(e)
    except Exception as e:  # the job fails, the server does not: every error lands in the table
        reporter.log(traceback.format_exc())
        return "failed", None, f"{type(e).__name__}: {e}"


def _watch_parent(parent_pid: int, reporter: JobReporter) -> None:
    """Exit when the server that started us is gone (it was killed): its successor marks us interrupted."""
    while True:
        if os.getppid() != parent_pid:
            os._exit(3)
        try:
            reporter.flush()
        except Exception:  # a busy database only delays the next progress write
            pass
        time.sleep(0.5)


def main(argv: list[str]) -> int:
    import json

    run_job(WorkerArgs(**json.loads(argv[0])))
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main(sys.argv[1:]))
