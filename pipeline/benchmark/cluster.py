"""The matrix on Dask distributed: one task per cell on a local loopback cluster (the default) or an existing
one (`tcp://HOST:PORT`), retried when its worker is lost, cancellable, results recorded as cells finish.

Data locality: with `locality: shared` every node reads the bag at the same path (a shared filesystem);
with `locality: resources` a cell runs only on a worker started with `--resources "bag-<Sequence>=N"`
(N cells of that sequence at once), so bags never travel; only the trajectory comes back."""

from __future__ import annotations

import logging
import tempfile
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from lidarbench.pipeline.benchmark.cell import BaselineRunner, CellOutcome, CellRunner
from lidarbench.pipeline.benchmark.matrix import BenchmarkConfig, Cell
from lidarbench.pipeline.benchmark.results import ResultsDir
from lidarbench.pipeline.errors import BenchmarkError
from lidarbench.pipeline.progress import Cancelled, Progress

if TYPE_CHECKING:
    from distributed import Client

CANCEL_POLL_S = 1.0


@contextmanager
def dask_client(scheduler: str | None = None, workers: int = 2, allowed_failures: int = 2) -> Iterator[Client]:
    """A client of the cluster at `scheduler`, or of a local cluster on 127.0.0.1 (`workers` processes of one
    thread each, no dashboard) that lives as long as the context."""
    import dask
    from distributed import Client, LocalCluster

    if scheduler:
        try:
            client = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError) as exc:
            raise BenchmarkError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None
        try:
            yield client
        finally:
            client.close()
        return
    if workers < 1:
        raise BenchmarkError(f"--workers must be at least 1, got {workers}")
    # how often a cell may lose its worker before it is reported failed (the scheduler's setting)
    with dask.config.set({"distributed.scheduler.allowed-failures": allowed_failures}):
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address="127.0.0.1:0", worker_dashboard_address="127.0.0.1:0",
                               silence_logs=logging.ERROR)  # its HTTP servers too, else they bind 0.0.0.0
    try:
        with Client(cluster) as client:
            yield client
    finally:
        cluster.close()


def advertised_resources(client: Client) -> set[str]:
    """The resource names the cluster's workers advertise (e.g. bag-Indoor06)."""
    workers = client.scheduler_info(n_workers=-1).get("workers", {})
    return {name for info in workers.values() for name in (info.get("resources") or {})}


def run_cell_task(cell: Cell, runner: CellRunner, timeout_s: float, cancel_event: str) -> dict[str, Any]:
    """The Dask task of one cell (runs on a worker): the runner in a scratch folder of the worker, polling
    the matrix's cancel event so a cancelled run stops its child process too."""
    from distributed import Event, get_worker

    worker = get_worker()
    event = Event(cancel_event)
    last = [0.0, False]

    def should_stop() -> bool:
        now = time.monotonic()
        if not last[1] and now - last[0] >= CANCEL_POLL_S:
            last[0], last[1] = now, bool(event.is_set())
        return bool(last[1])

    with tempfile.TemporaryDirectory(prefix=f"lidarbench-{cell.key}-", dir=worker.local_directory) as tmp:
        outcome = runner(cell, Path(tmp), Progress(should_stop=should_stop), timeout_s)
    outcome.node = str(worker.address)
    return outcome.to_dict()


@dataclass
class MatrixReport:
    total: int
    skipped: int
    ran: int = 0
    ok: int = 0
    failed: int = 0
    rows: list[dict[str, str]] = field(default_factory=list)
    table: Path | None = None


def run_matrix(client: Client | None, config: BenchmarkConfig, cells: list[Cell], out: ResultsDir,
               on_row: Callable[[dict[str, str]], None] | None = None, runner: CellRunner | None = None,
               force: bool = False) -> MatrixReport:
    """Run the cells not done yet (all with `force`); each finished cell's row is appended to results.csv at
    once. Ctrl-C (KeyboardInterrupt) or a Cancelled from `on_row` stops the tasks and their children; the
    cells that did not finish have no row, and a rerun runs them."""
    from distributed import Event, as_completed

    runner = runner or BaselineRunner()
    done = set() if force else out.done(cells)
    todo = [c for c in cells if c.key not in done]
    report = MatrixReport(total=len(cells), skipped=len(cells) - len(todo))
    out.start({c.key for c in todo})
    if not todo:
        report.table = out.write_table()
        return report
    if client is None:
        raise BenchmarkError(f"{len(todo)} cells to run and no Dask cluster given")
    run_id = uuid.uuid4().hex[:8]
    cancel = Event(f"lidarbench-cancel-{run_id}", client=client)
    by_key = {f"cell-{c.key}-{run_id}": c for c in todo}
    futures = [client.submit(run_cell_task, cell, runner, config.timeout_s, cancel.name, key=key, pure=False,
                             retries=config.retries,
                             resources={cell.resource: 1} if config.locality == "resources" else None)
               for key, cell in by_key.items()]
    try:
        for future in as_completed(futures):
            cell = by_key[future.key]
            outcome = _outcome(future)
            row = out.record(cell, outcome)
            report.ran += 1
            report.ok += outcome.status == "ok"
            report.failed += outcome.status != "ok"
            report.rows.append(row)
            if on_row:
                on_row(row)
    except (KeyboardInterrupt, Cancelled):
        _stop(cancel, client, futures)
        report.table = out.write_table()
        raise Cancelled(f"benchmark cancelled after {report.ran} of {len(todo)} cells; "
                        "rerun the same command to run the rest") from None
    report.table = out.write_table()
    return report


def _stop(cancel: Any, client: Client, futures: list[Any]) -> None:
    """Tell running tasks to kill their pipelines and drop the queued ones; best effort, since a second
    Ctrl-C may already be tearing the client down (a local cluster's close kills its workers anyway)."""
    try:
        cancel.set()
        client.cancel(futures)
    except (RuntimeError, OSError, KeyboardInterrupt) as exc:
        logging.getLogger("lidarbench.benchmark").warning("cancelling the cells: %s", exc)


def _outcome(future: Any) -> CellOutcome:
    """A task that raised (after its retries) or lost its workers too often is a failed cell, not a crash."""
    try:
        return CellOutcome.from_dict(future.result())
    except Exception as exc:  # KilledWorker, a runner bug, a worker without lidarbench: the cell's error
        return CellOutcome("failed", error=f"{type(exc).__name__}: {exc}")

