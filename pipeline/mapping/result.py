"""What the prior-map and ground-truth pipelines return, apart from the stages that compute it (the writers and
the report read these without importing the pipelines, so no module imports its own caller)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from lidarbench.pipeline.mapping.odometry import Odometry
from lidarbench.pipeline.mapping.still import StillPeriod
from lidarbench.pipeline.trajectory import Trajectory


@dataclass(frozen=True)
class SubmapRecord:
    index: int
    start: float
    stop: float
    frames: int
    raw_points: int
    points: int
    rough_pose: np.ndarray
    pose: np.ndarray
    fitness: float
    inlier_rmse: float
    iterations: int
    converged: bool
    poor: bool
    moved_m: float = 0.0  # how far GICP moved the submap (merge.Placement)
    reach_m: float = float("inf")  # ... and how far it was allowed to

    @property
    def stamp(self) -> float:
        return 0.5 * (self.start + self.stop)


@dataclass
class MapResult:
    points: np.ndarray  # (N, 3) map in the odometry frame (base_link at the first spinning-lidar frame)
    odometry: Odometry
    periods: list[StillPeriod]
    submaps: list[SubmapRecord]
    extrinsics: dict[str, np.ndarray]  # sensor name -> sensor->base_link used
    fill_frames: int = 0
    timings: dict[str, float] = field(default_factory=dict)
    files: dict[str, Path] = field(default_factory=dict)
    cpu_timings: dict[str, float] = field(default_factory=dict)  # CPU seconds per stage (pipeline.mapping.timing)


@dataclass
class GroundTruthResult:
    map: MapResult
    trajectory: Trajectory  # base_link in the map frame, at the spinning-lidar scan stamps
    localization: Any  # pipeline.ndt.LocalizationResult (sensor poses)
    timings: dict[str, float]
    files: dict[str, Path] = field(default_factory=dict)
    ndt_trajectory: Trajectory | None = None  # before the GICP refinement, when there was one
    refined: np.ndarray | None = None  # per scan: refinement accepted
    cpu_timings: dict[str, float] = field(default_factory=dict)
    # the dense final map (map frame) from every localised scan (pipeline.mapping.densify), when it was built
    dense_points: np.ndarray | None = None
    dense_notes: dict[str, Any] = field(default_factory=dict)  # what the dense map estimated (its clock offset)

    @property
    def final_points(self) -> np.ndarray:
        """The ground truth's map: the dense one when it was built, else the prior map."""
        return self.map.points if self.dense_points is None else self.dense_points


def summary(result: MapResult) -> dict[str, object]:
    """Plain data for JSON output and the server."""
    return {
        "points": len(result.points),
        "odometry_frames": len(result.odometry.stamps),
        "still_periods": [[p.start, p.stop] for p in result.periods],
        "submaps": [
            {
                "index": s.index,
                "start": s.start,
                "stop": s.stop,
                "frames": s.frames,
                "points": s.points,
                "fitness": s.fitness,
                "inlier_rmse": s.inlier_rmse,
                "converged": s.converged,
                "poor": s.poor,
                "moved_m": s.moved_m,
                "reach_m": s.reach_m if np.isfinite(s.reach_m) else None,
            }
            for s in result.submaps
        ],
        "fill_frames": result.fill_frames,
        "timings_s": result.timings,
        "cpu_s": result.cpu_timings,
        "files": {k: str(v) for k, v in result.files.items()},
    }


def summary_json(result: MapResult) -> str:
    return json.dumps(summary(result), indent=2)
