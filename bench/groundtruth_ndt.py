"""Bench: the ground truth's NDT stage alone (pipeline.mapping.groundtruth.localize_scans: NDT map build, bag
decode, gyro deskew, scan filter, matching) on the map a `lidarbench groundtruth` run wrote, under several
NdtConfig variants: wall and CPU seconds of the whole stage and per scan, Newton iterations, poor matches, and
translation / rotation error of the base_link trajectory against the twin's exact truth (whole-pose alignment,
as the report's), each variant's time as a ratio to the reference (the first, the ground-truth settings).
Every variant runs `--repeats` times (median times); the poses of the repeats must be bit-identical.

    .venv/bin/python bench/groundtruth_ndt.py BAG GT_DIR [--variants "ref;coarse_stride=1"] [--repeats 3]
        [--profile OUT.prof] [--threads N]

A variant is `;`-separated, its overrides `,`-separated `field=value` pairs of NdtConfig ("ref": no override).
GT_DIR is a `lidarbench groundtruth --out` folder (its map/map.ply, map.json and odometry.tum are read back).
"""

from __future__ import annotations

import argparse
import cProfile
import json
import statistics
import sys
import time
import warnings
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

import numpy as np

warnings.filterwarnings("ignore", message=".*TBB threading layer.*")


def _value(text: str) -> object:
    if text in ("True", "False"):
        return text == "True"
    try:
        return int(text)
    except ValueError:
        try:
            return float(text)
        except ValueError:
            return text


def _parse(variant: str, base: Any) -> Any:
    if variant.strip() == "ref":
        return base
    names = {f.name for f in fields(base)}
    overrides = {}
    for item in variant.split(","):
        key, value = (s.strip() for s in item.split("="))
        if key not in names:
            raise SystemExit(f"unknown NdtConfig field {key!r}")
        overrides[key] = _value(value)
    return replace(base, **overrides)


def map_result(gt_dir: Path) -> Any:
    """The MapResult fields the NDT stage reads, from a ground-truth run's map folder (map.ply holds the map's
    float64 points)."""
    from lidarbench.pipeline.geometry import pose_matrices
    from lidarbench.pipeline.mapping.odometry import Odometry
    from lidarbench.pipeline.mapping.result import MapResult
    from lidarbench.pipeline.mapping.still import StillPeriod
    from lidarbench.pipeline.pointcloud import read_points
    from lidarbench.pipeline.trajectory import read_trajectory

    info = json.loads((gt_dir / "map" / "map.json").read_text())
    odo = read_trajectory(gt_dir / "map" / "odometry.tum", "tum").trajectory
    odometry = Odometry(odo.stamps, np.stack(list(pose_matrices(odo.positions, odo.quaternions))))
    return MapResult(
        points=read_points(gt_dir / "map" / "map.ply"),
        odometry=odometry,
        periods=[StillPeriod(float(a), float(b)) for a, b in info["still_periods"]],
        submaps=[],
        extrinsics={name: np.asarray(m, dtype=np.float64) for name, m in info["extrinsics"].items()},
    )


def main() -> int:
    import numba
    from lidarbench.pipeline.mapping.groundtruth import GroundTruthConfig, localize_scans
    from lidarbench.pipeline.mapping.report import compare, map_to_world
    from lidarbench.pipeline.progress import silent
    from lidarbench.pipeline.trajectory import read_trajectory
    from lidarbench.pipeline.twin.config import files_beside

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("bag", type=Path)
    ap.add_argument("gt_dir", type=Path)
    ap.add_argument("--variants", default="ref")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=0, help="numba threads (0: numba's default)")
    ap.add_argument("--profile", type=Path, help="write a cProfile of the first variant's first run here")
    args = ap.parse_args()
    if args.threads:
        numba.set_num_threads(args.threads)

    result = map_result(args.gt_dir)
    truth = read_trajectory(files_beside(args.bag)["trajectory"], "tum").trajectory
    base = GroundTruthConfig()
    print(f"{args.bag.name}: map {len(result.points)} points, {numba.get_num_threads()} numba threads", flush=True)
    warm = replace(base, ndt=replace(base.ndt))
    localize_scans(args.bag, result, warm, silent())  # kernels loaded, bag in the page cache

    reference: tuple[float, float] | None = None
    for k, variant in enumerate(args.variants.split(";")):
        config = replace(base, ndt=_parse(variant, base.ndt))
        walls, cpus, runs = [], [], []
        for r in range(args.repeats):
            profiler = cProfile.Profile() if args.profile and k == 0 and r == 0 else None
            start, start_cpu = time.perf_counter(), time.process_time()
            if profiler:
                profiler.enable()
            trajectory, loc = localize_scans(args.bag, result, config, silent())
            if profiler:
                profiler.disable()
                profiler.dump_stats(str(args.profile))
            walls.append(time.perf_counter() - start)
            cpus.append(time.process_time() - start_cpu)
            runs.append((trajectory, loc))
        identical = all(np.array_equal(runs[0][1].poses, other.poses) for _, other in runs[1:])
        trajectory, loc = runs[0]
        ape, _ = compare(truth, trajectory, map_to_world(truth, trajectory))
        wall, cpu = statistics.median(walls), statistics.median(cpus)
        reference = reference or (wall, cpu)
        n = len(loc)
        print(f"{variant:40s} stage {wall:6.2f} s wall (ratio {wall / reference[0]:.2f}), {cpu:6.2f} s CPU "
              f"(ratio {cpu / reference[1]:.2f}); {1000 * wall / n:5.1f} ms/scan wall; {n} scans, "
              f"{loc.iterations.mean():4.1f} Newton iterations/scan (last match), poor {int(loc.poor.sum())}, "
              f"APE {1000 * ape['translation_rmse_m']:5.3f} mm {ape['rotation_rmse_deg']:.4f} deg; "
              f"repeats bit-identical: {identical} (walls {', '.join(f'{w:.2f}' for w in walls)})", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
