"""Running one cell: its pipeline in a child process (a crash of compiled code ends only that cell), with
the child's CPU and peak memory from the kernel's own accounting (wait4 rusage), a timeout, cancellation
between polls, and the APE against the bag's ground truth.

`CellRunner` is the interface the Dask task calls; `SubprocessRunner` runs the pipelines registered in
PIPELINES (today KISS-ICP through lidarbench.pipeline.mapping.odometry, in lidarbench.pipeline.benchmark.child)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Protocol

from lidarbench.pipeline.benchmark.matrix import Cell, find_bags
from lidarbench.pipeline.progress import Cancelled, Progress

POLL_S = 0.2


@dataclass
class CellOutcome:
    """What a finished cell reports; `trajectory_tum` travels back to the client, which writes DIR/runs/."""

    status: str  # ok | diverged | failed | cancelled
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


@dataclass(frozen=True)
class KissIcpInfo:
    """KISS-ICP (the kiss-icp package) with our per-point-time deskew, as the prior-map stage runs it."""

    name: str = "kiss-icp"

    def default_params(self) -> dict[str, Any]:
        from lidarbench.pipeline.mapping.config import OdometryConfig

        return asdict(OdometryConfig())

    def rejects(self, sensor: str) -> str | None:
        if sensor in ("OS0", "OS1", "Velo"):
            return None
        return "it takes spinning-lidar sweeps with per-point times (OS0, OS1, Velo)"


PIPELINES: dict[str, KissIcpInfo] = {"kiss-icp": KissIcpInfo()}


def resolve_bag(path: str) -> Path:
    """The cell's bag; a sequence folder (locality by resources) resolves on the node that holds it."""
    p = Path(path)
    if p.is_dir() and not (p / "metadata.yaml").exists():
        bags = find_bags(p)
        if not bags:
            raise FileNotFoundError(f"no bag under {p} on this node")
        return max(bags, key=lambda b: b.stat().st_mtime)
    if not p.exists():
        raise FileNotFoundError(f"{p} does not exist on this node")
    return p


@dataclass(frozen=True)
class SubprocessRunner:
    """Runs `python -m lidarbench.pipeline.benchmark.child SPEC OUT` and measures that process."""

    python: str = sys.executable

    def __call__(self, cell: Cell, workdir: Path, progress: Progress, timeout_s: float) -> CellOutcome:
        workdir.mkdir(parents=True, exist_ok=True)
        spec = workdir / "spec.json"
        out = workdir / "out.json"
        try:
            bag = resolve_bag(cell.bag)
        except FileNotFoundError as exc:
            return CellOutcome("failed", error=str(exc))
        spec.write_text(json.dumps({"pipeline": cell.pipeline, "bag": str(bag), "sensor": cell.sensor,
                                    "params": cell.params, "trajectory": str(workdir / "trajectory.tum")}))
        start = time.perf_counter()
        with open(workdir / "child.log", "wb") as log:
            child = subprocess.Popen([self.python, "-m", "lidarbench.pipeline.benchmark.child", str(spec), str(out)],
                                     stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        code, usage, reason = _wait(child, progress, timeout_s)
        wall = time.perf_counter() - start
        measured = {"wall_s": round(wall, 3)}
        if usage is not None:
            cpu_s = usage.ru_utime + usage.ru_stime
            measured.update(cpu_percent=round(100.0 * cpu_s / max(wall, 1e-9), 1),
                            rss_peak_mb=round(usage.ru_maxrss / 1024.0, 1))  # Linux reports KiB
        if reason == "cancelled":
            return CellOutcome("cancelled", error="cancelled", **measured)
        if reason:
            return CellOutcome("failed", error=reason, **measured)
        if code != 0 or not out.exists():
            tail = _tail(workdir / "child.log")
            return CellOutcome("failed", error=f"the pipeline process exited with code {code}: {tail}", **measured)
        result = json.loads(out.read_text())
        if result.get("error"):
            return CellOutcome("failed", error=str(result["error"]), **measured)
        traj = Path(result["trajectory"]).read_text()
        # the leaderboard's divergence rule (pipeline.evaluation.diverged): shown as N/A, like Table III
        status, error = ("diverged", str(result.get("diverged_reason"))) if result.get("diverged") else ("ok", "")
        return CellOutcome(status, result.get("ape_rmse_m"), result.get("ape_mean_m"), result.get("ape_std_m"),
                           measured.get("cpu_percent"), measured.get("rss_peak_mb"), result.get("pose_rate_hz"),
                           measured["wall_s"], error=error, trajectory_tum=traj, summary=result)


def _wait(child: subprocess.Popen[bytes], progress: Progress, timeout_s: float) -> tuple[int, Any, str | None]:
    """(exit code, rusage, why it was stopped or None). Kills the child's whole session on cancel/timeout."""
    deadline = time.monotonic() + timeout_s
    reason: str | None = None
    while True:
        pid, status, usage = os.wait4(child.pid, os.WNOHANG)
        if pid:
            child.returncode = os.waitstatus_to_exitcode(status)  # wait4 reaped it; keep Popen consistent
            return child.returncode, usage, reason
        if reason is None:
            try:
                if progress.should_stop():
                    reason = "cancelled"
            except Cancelled:
                reason = "cancelled"
            if time.monotonic() > deadline:
                reason = f"timed out after {timeout_s:g} s"
            if reason:
                _kill_session(child.pid)
        time.sleep(POLL_S)


def _kill_session(pid: int) -> None:
    try:
        os.killpg(pid, signal.SIGKILL)  # the child leads its own session (start_new_session)
    except ProcessLookupError:
        pass


def _tail(path: Path, chars: int = 600) -> str:
    try:
        text = path.read_text(errors="replace").strip()
    except OSError:
        return ""
    return text[-chars:].replace("\n", " | ")
