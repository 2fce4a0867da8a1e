"""The process one run happens in: `python -m lidarbench.pipeline.baselines.child SPEC.json FD`.

Compiled pipelines abort the whole process on input they do not like, so each run gets a process of its own;
the parent (run.py) samples its CPU and memory, enforces the timeout and reports how it ended. Events go to the
parent as JSON lines on file descriptor FD (the pipelines' own prints go to stdout/stderr, the run's log)."""

from __future__ import annotations

import json
import os
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np


def main(argv: list[str]) -> int:
    spec = json.loads(Path(argv[0]).read_text(encoding="utf-8"))
    out = os.fdopen(int(argv[1]), "w", buffering=1, encoding="utf-8")
    threading.Thread(target=_watch_parent, args=(os.getppid(),), daemon=True).start()
    try:
        _run(spec, lambda **event: out.write(json.dumps(event) + "\n"))
    except Exception as exc:  # reported to the parent, which fails the run with it
        from lidarbench.pipeline.errors import LidarbenchError

        message = str(exc) if isinstance(exc, LidarbenchError) else f"{type(exc).__name__}: {exc}"
        out.write(json.dumps({"event": "error", "message": message}) + "\n")
        out.flush()
        return 1
    out.flush()
    return 0


def _watch_parent(parent: int) -> None:
    """Exit when the runner is gone (a killed server worker), instead of running on unobserved."""
    while True:
        if os.getppid() != parent:
            os._exit(3)
        time.sleep(0.5)


def _run(spec: dict[str, Any], send: Any) -> None:
    from lidarbench.pipeline.bags.reader import open_bag
    from lidarbench.pipeline.baselines import rig
    from lidarbench.pipeline.baselines.grid import lidar_setup, to_grid
    from lidarbench.pipeline.baselines.registry import load_registry
    from lidarbench.pipeline.manifest import load_manifest
    from lidarbench.pipeline.mapping.sources import read_imu

    manifest = load_manifest(spec.get("manifest"))
    pipeline = load_registry().load(spec["pipeline"])
    info = pipeline.info()
    bag_path = Path(spec["bag"])
    sensor, start, stop = spec["sensor"], spec.get("start"), spec.get("stop")
    with open_bag(bag_path, manifest=manifest) as bag:
        frames = bag.frames([sensor], roles=("points",), start=start, stop=stop)
        first = next(frames, None)
        if first is None:
            raise ValueError(f"{bag_path.name} has no {sensor} scans in the chosen span")
        setup = lidar_setup(manifest, sensor, first)
        imu = samples = None
        if info.needs_imu:
            series = read_imu(bag, spec["imu"])
            rate = float(1.0 / np.median(np.diff(series.stamps)))
            table, _ = rig.extrinsics(bag_path, manifest, spec.get("extrinsics"))
            imu = rig.imu_setup(bag_path, manifest, sensor, spec["imu"], table, rate)
            samples = series
        odometry = pipeline.start(dict(spec["params"]), setup, imu)
        total = int(spec["frames"])
        send(event="start", frames=total, lidar=_setup_dict(setup), imu=_imu_dict(imu))
        poses: list[tuple[float, np.ndarray]] = []
        busy, fed, k, count = 0.0, 0, 0, 0
        period = 1.0 / setup.rate_hz
        for frame in _chain(first, frames):
            if samples is not None:  # the IMU samples a live system has by the time this scan is published
                end = frame.stamp + period
                while k < len(samples.stamps) and samples.stamps[k] < end:
                    t0 = time.perf_counter()
                    odometry.add_imu(float(samples.stamps[k]), samples.angular_velocity[k],
                                     samples.linear_acceleration[k])
                    busy += time.perf_counter() - t0
                    k, fed = k + 1, fed + 1
            grid = to_grid(frame, setup)
            t0 = time.perf_counter()
            poses += odometry.add_lidar(float(frame.stamp), grid)
            busy += time.perf_counter() - t0
            count += 1
            send(event="frame", done=count, total=total, poses=len(poses))
        t0 = time.perf_counter()
        poses += odometry.finish()
        busy += time.perf_counter() - t0
    table = np.array([[t, *m.reshape(-1)] for t, m in poses], dtype=np.float64).reshape(-1, 17)
    np.save(spec["poses_out"], table)
    send(event="done", frames=count, poses=len(poses), imu_samples=fed, pipeline_s=busy)


def _chain(first: Any, rest: Any) -> Any:
    yield first
    yield from rest


def _setup_dict(setup: Any) -> dict[str, Any]:
    return {k: getattr(setup, k) for k in ("sensor", "model", "kind", "rows", "columns", "rate_hz", "min_range_m",
                                           "max_range_m", "has_time")}


def _imu_dict(imu: Any) -> dict[str, Any] | None:
    if imu is None:
        return None
    return {"sensor": imu.sensor, "rate_hz": round(imu.rate_hz, 3), "gyro_noise": imu.gyro_noise,
            "accel_noise": imu.accel_noise, "gyro_bias_walk": imu.gyro_bias_walk,
            "accel_bias_walk": imu.accel_bias_walk, "bias_init": imu.bias_init, "noise_source": imu.source,
            "imu_T_lidar": np.asarray(imu.imu_T_lidar).round(9).tolist()}


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
