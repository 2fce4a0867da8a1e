"""The child process of one cell: `python -m lidarbench.pipeline.benchmark.child SPEC.json OUT.json`.

Runs the pipeline over the bag's lidar, writes the trajectory (base_link, TUM), and the APE against the
bag's ground truth when it has one (the twin's <stem>.base_link.tum beside the bag). Exits by itself when
the process that started it is gone, so a lost Dask worker leaves no orphan behind."""

from __future__ import annotations

import json
import os
import sys
import threading
import time
import traceback
from pathlib import Path
from typing import Any

import numpy as np


def main(argv: list[str]) -> int:
    spec_path, out_path = Path(argv[0]), Path(argv[1])
    _watch_parent(os.getppid())
    spec = json.loads(spec_path.read_text())
    try:
        result = run(spec)
    except Exception as exc:  # reported as the cell's error; the traceback goes to the cell's log
        traceback.print_exc()
        result = {"error": f"{type(exc).__name__}: {exc}"}
    out_path.write_text(json.dumps(result, default=float))
    return 0


def run(spec: dict[str, Any]) -> dict[str, Any]:
    if spec["pipeline"] != "kiss-icp":
        raise ValueError(f"unknown pipeline {spec['pipeline']!r}")
    from lidarbench.pipeline.bags.reader import open_bag
    from lidarbench.pipeline.mapping.config import OdometryConfig
    from lidarbench.pipeline.mapping.odometry import run_odometry
    from lidarbench.pipeline.mapping.sources import extrinsic_for, read_extrinsics_json, twin_extrinsics_path

    bag_path, sensor = Path(spec["bag"]), spec["sensor"]
    config = OdometryConfig(**spec["params"])
    with open_bag(bag_path) as bag:
        source = twin_extrinsics_path(bag_path)
        extrinsic = extrinsic_for(sensor, bag.manifest, read_extrinsics_json(source) if source else {})
        total = bag.count(sensor)
        if total == 0:
            raise ValueError(f"{bag_path.name} has no {sensor} frames")
        start = time.perf_counter()
        odometry = run_odometry(bag.frames([sensor]), extrinsic, config, total=total)
        processing = time.perf_counter() - start
    trajectory = _trajectory(odometry.stamps, odometry.poses)
    from lidarbench.pipeline.trajectory.write import write_tum

    write_tum(spec["trajectory"], trajectory)
    result: dict[str, Any] = {"trajectory": spec["trajectory"], "poses": len(trajectory), "frames": total,
                              "processing_s": round(processing, 3),
                              "pose_rate_hz": round(len(trajectory) / max(processing, 1e-9), 2)}
    truth = truth_path(bag_path)
    if truth is not None:
        result.update(_ape(truth, trajectory))
    return result


def truth_path(bag_path: Path) -> Path | None:
    """The bag's ground truth in base_link: the twin's truth, or a groundtruth*.tum beside the bag."""
    stem = bag_path.name[: -len(bag_path.suffix)] if bag_path.suffix else bag_path.name
    for candidate in (bag_path.parent / f"{stem}.base_link.tum", *sorted(bag_path.parent.glob("groundtruth*.tum"))):
        if candidate.exists():
            return candidate
    return None


def _trajectory(stamps: np.ndarray, poses: np.ndarray) -> Any:
    from lidarbench.pipeline.evaluation.se3 import matrices_to_quaternions
    from lidarbench.pipeline.trajectory.core import Trajectory

    return Trajectory(np.asarray(stamps, dtype=np.float64), poses[:, :3, 3].copy(),
                      matrices_to_quaternions(poses[:, :3, :3]))


def _ape(truth: Path, estimate: Any) -> dict[str, Any]:
    from lidarbench.pipeline.evaluation.api import evaluate_ape
    from lidarbench.pipeline.trajectory.read import read_trajectory

    ape = evaluate_ape(read_trajectory(truth).trajectory, estimate)
    return {"ape_rmse_m": ape.stats["rmse"], "ape_mean_m": ape.stats["mean"], "ape_std_m": ape.stats["std"],
            "ape_matched": ape.matched, "diverged": ape.diverged, "diverged_reason": ape.diverged_reason,
            "reference": str(truth)}


def _watch_parent(parent: int) -> None:
    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(3)

    threading.Thread(target=watch, daemon=True).start()


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
