"""Bench: the prior-map stages (pipeline.mapping.build_map: odometry -> still -> submaps -> merge -> fill + carve ->
denoise) on one bag, several times in one process: per stage the median wall and CPU seconds (CPU: all threads of
this process, the figure to trust on a shared machine), each as a ratio to the recording's duration (the ground
truth's budget is 3x for everything), and whether the runs gave the same map (a hash of its points).

With `--quality` on a twin bag: the map's mean / p95 distance to the true surface and its completeness
(pipeline.mapping.twin_checks), the map carried to the world by the truth pose of the first submap, which fixes the
map frame (no NDT stage needed; `bench/groundtruth.py` scores the same map through the NDT trajectory instead).

    .venv/bin/python bench/build_map_stages.py BAG [--repeats 3] [--quality] [--save-map OUT.npy]
        [--set fill.source_resolution=0.15 ...]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np


def _quality(bag: Path, result: object) -> str:
    from lidarbench.pipeline.geometry import pose_matrices
    from lidarbench.pipeline.mapping.report import map_surface_error, twin_truth_paths
    from lidarbench.pipeline.mapping.twin_checks import map_completeness, observed_surface
    from lidarbench.pipeline.trajectory import read_trajectory

    paths = twin_truth_paths(bag)
    if paths is None:
        return "no twin truth beside the bag"
    truth = read_trajectory(paths[0], "tum").trajectory
    first = result.submaps[0]  # type: ignore[attr-defined]
    # the platform stands still through the first submap's period: the truth sample nearest its middle will do
    i = int(np.argmin(np.abs(truth.stamps - first.stamp)))
    truth_pose = pose_matrices(truth.positions[i : i + 1], truth.quaternions[i : i + 1])[0]
    to_world = truth_pose @ np.linalg.inv(first.pose)
    points = result.points  # type: ignore[attr-defined]
    surface = map_surface_error(points, to_world, paths[1])
    observed = observed_surface(bag, paths[1], truth, list(result.extrinsics))  # type: ignore[attr-defined]
    complete = map_completeness(points @ to_world[:3, :3].T + to_world[:3, 3], observed, truth.positions)
    return (f"map mean {1000 * surface['mean_m']:.2f} mm, p95 {1000 * surface['p95_m']:.1f} mm, completeness "
            f"{complete['completeness']:.3f} (within {complete['near_m']:.0f} m of the path "
            f"{complete['completeness_near']:.3f}), {len(points)} points")


def main() -> int:
    from lidarbench.pipeline.bags.reader import open_bag
    from lidarbench.pipeline.mapping.build import build_map
    from lidarbench.pipeline.mapping.config import MapConfig

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("bag", type=Path)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--quality", action="store_true")
    ap.add_argument("--save-map", type=Path)
    ap.add_argument("--set", nargs="*", default=[], help="MapConfig overrides, dotted key=JSON value")
    args = ap.parse_args()
    overrides = {key: json.loads(value) for key, value in (item.split("=", 1) for item in args.set)}
    config = MapConfig.from_dict({}, overrides)

    with open_bag(args.bag) as bag:
        duration = bag.duration
    walls: dict[str, list[float]] = {}
    cpus: dict[str, list[float]] = {}
    hashes = []
    result = None
    for run in range(args.repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        result = build_map(args.bag, config=config)
        total, total_cpu = time.perf_counter() - start, time.process_time() - start_cpu
        for stage, seconds in [*result.timings.items(), ("build_map", total)]:
            walls.setdefault(stage, []).append(seconds)
        for stage, seconds in [*result.cpu_timings.items(), ("build_map", total_cpu)]:
            cpus.setdefault(stage, []).append(seconds)
        hashes.append(hashlib.sha1(np.ascontiguousarray(result.points).tobytes()).hexdigest()[:12])
        print(f"run {run + 1}: {total:.1f} s wall, {total_cpu:.1f} s CPU, map {hashes[-1]}", flush=True)
    print(f"{args.bag.name}: {duration:.1f} s recording, medians of {args.repeats} runs (the first compiles "
          "kernels when the cache is cold)")
    print(f"{'stage':16s} {'wall s':>8s} {'CPU s':>8s} {'wall/dur':>9s} {'CPU/dur':>8s}")
    for stage in walls:
        wall, cpu = statistics.median(walls[stage]), statistics.median(cpus[stage])
        print(f"{stage:16s} {wall:8.2f} {cpu:8.2f} {wall / duration:9.3f} {cpu / duration:8.3f}")
    print(f"same map every run: {len(set(hashes)) == 1}")
    if result is not None and args.save_map:
        np.save(args.save_map, result.points)
    if result is not None and args.quality:
        print(_quality(args.bag, result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
