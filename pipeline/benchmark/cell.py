"""Running one cell: `run_baseline` (lidarbench.pipeline.baselines) runs the pipeline in a child process of
its own (a crash of compiled code ends only that cell), samples its CPU and memory, enforces the timeout and
scores the APE the leaderboard's way; the Dask task calls it through the `CellRunner` interface."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Protocol

from lidarbench.pipeline.benchmark.matrix import Cell
from lidarbench.pipeline.progress import Cancelled, Progress


@dataclass
class CellOutcome:
    """What a finished cell reports; `trajectory_tum` travels back to the client, which writes DIR/runs/."""

    status: str  # ok | diverged | failed | timeout | cancelled
    ape_rmse_m: float | None = None
    ape_mean_m: float | None = None
    ape_std_m: float | None = None
    cpu_percent: float | None = None
    rss_peak_mb: float | None = None
    pose_rate_hz: float | None = None
    wall_s: float | None = None
    node: str = ""
    error: str = ""
    trajectory_tum: str = field(default="", repr=False)
    summary: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> CellOutcome:
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in names})


class CellRunner(Protocol):
    def __call__(self, cell: Cell, workdir: Path, progress: Progress, timeout_s: float) -> CellOutcome: ...


def resolve_bag(path: str) -> Path:
    """The cell's bag; a sequence folder (locality by resources) resolves on the node that holds it."""
    from lidarbench.pipeline.sequence import SequenceDir

    p = Path(path)
    if p.is_dir() and not (p / "metadata.yaml").exists():
        bag = SequenceDir(p).bag()
        if bag is None:
            raise FileNotFoundError(f"no bag under {p} on this node")
        return bag
    if not p.exists():
        raise FileNotFoundError(f"{p} does not exist on this node")
    return p


@dataclass(frozen=True)
class BaselineRunner:
    """A cell as one `lidarbench run`: trajectory in the lidar's frame, APE in base_link against the bag's truth."""

    def __call__(self, cell: Cell, workdir: Path, progress: Progress, timeout_s: float) -> CellOutcome:
        from lidarbench.pipeline.baselines.run import RunRequest, run_baseline
        from lidarbench.pipeline.errors import LidarbenchError

        try:
            bag = resolve_bag(cell.bag)
            result = run_baseline(RunRequest(cell.pipeline, bag, cell.sensor, workdir / "trajectory.tum",
                                             params=cell.params, timeout_s=timeout_s), progress)
        except Cancelled:
            return CellOutcome("cancelled", error="cancelled")
        except (LidarbenchError, FileNotFoundError) as exc:
            return CellOutcome("failed", error=str(exc))
        return outcome_of(result.status, result.error, result.summary,
                          result.trajectory.read_text() if result.trajectory else "")


def outcome_of(status: str, error: str | None, summary: dict[str, Any], trajectory: str) -> CellOutcome:
    """A RunResult as a cell: succeeded -> ok, or diverged by the leaderboard's rule (N/A in the tables)."""
    ape = summary.get("ape") or {}
    state = {"succeeded": "ok"}.get(status, status)
    if state == "ok" and ape.get("diverged"):
        state, error = "diverged", str(ape.get("diverged_reason") or "diverged")
    return CellOutcome(state, ape.get("rmse"), ape.get("mean"), ape.get("std"), summary.get("cpu_percent"),
                       summary.get("rss_peak_mb"), summary.get("pose_rate_hz"), summary.get("wall_s"),
                       error=error or "", trajectory_tum=trajectory, summary=dict(summary))
