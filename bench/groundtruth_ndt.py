"""Bench: the ground truth's NDT stage alone (pipeline.mapping.groundtruth.localize_scans' work) on the map a
`lidarbench groundtruth` run wrote, under several NdtConfig variants: CPU and wall seconds per scan, Newton
iterations, poor matches, and translation / rotation APE of the base_link trajectory against the twin's exact
truth, each variant's time as a ratio to the reference (the first, the ground-truth settings). The scans are
decoded once and shared, so only localisation is timed.

    .venv/bin/python bench/groundtruth_ndt.py BAG GT_DIR [--scans 80] [--variants "ref;coarse_stride=4"]

A variant is `;`-separated, its overrides `,`-separated `field=value` pairs of NdtConfig ("ref": no override).
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from dataclasses import fields, replace
from pathlib import Path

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


def _parse(variant: str, base: object) -> object:
    if variant.strip() == "ref":
        return base
    names = {f.name for f in fields(base)}  # type: ignore[arg-type]
    overrides = {}
    for item in variant.split(","):
        key, value = (s.strip() for s in item.split("="))
        if key not in names:
            raise SystemExit(f"unknown NdtConfig field {key!r}")
        overrides[key] = _value(value)
    return replace(base, **overrides)  # type: ignore[type-var]


def main() -> int:
    from lidarbench.pipeline.bags.reader import open_bag
    from lidarbench.pipeline.geometry import invert, pose_matrix
    from lidarbench.pipeline.mapping.groundtruth import GroundTruthConfig
    from lidarbench.pipeline.mapping.report import compare
    from lidarbench.pipeline.mapping.sources import bag_extrinsics
    from lidarbench.pipeline.mapping.write import poses_trajectory
    from lidarbench.pipeline.ndt import NdtMap, localize_sequence
    from lidarbench.pipeline.ndt.sources import bag_scans
    from lidarbench.pipeline.pointcloud import read_points
    from lidarbench.pipeline.trajectory import read_trajectory
    from lidarbench.pipeline.twin.config import files_beside

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("bag", type=Path)
    ap.add_argument("gt_dir", type=Path)
    ap.add_argument("--scans", type=int, default=80)
    ap.add_argument("--variants", default="ref;coarse_stride=4")
    args = ap.parse_args()

    with open_bag(args.bag) as bag:
        spin = bag.manifest.sensor("OS0-128").name
        extrinsic = bag_extrinsics(args.bag, bag.manifest, None).matrix(bag.manifest, spin)
        scans = [s for _, s in zip(range(args.scans), bag_scans(bag, spin), strict=False)]
    odometry = read_trajectory(args.gt_dir / "map" / "odometry.tum", "tum").trajectory
    initial = pose_matrix(odometry.positions[0], odometry.quaternions[0]) @ extrinsic
    truth = read_trajectory(files_beside(args.bag)["trajectory"], "tum").trajectory
    points = read_points(args.gt_dir / "map" / "map.pcd")
    base = GroundTruthConfig().ndt
    print(f"{args.bag.name}: {len(scans)} scans, map {len(points)} points")

    rows = []
    for variant in args.variants.split(";"):
        config = _parse(variant, base)
        ndt_map = NdtMap.build(points, config)  # type: ignore[arg-type]
        localize_sequence(ndt_map, scans[:2], initial, config)  # type: ignore[arg-type]  # kernels loaded
        start, start_cpu = time.perf_counter(), time.process_time()
        loc = localize_sequence(ndt_map, scans, initial, config)  # type: ignore[arg-type]
        cpu, wall = (time.process_time() - start_cpu) / len(scans), (time.perf_counter() - start) / len(scans)
        ape, _ = compare(truth, poses_trajectory(loc.stamps, loc.poses @ invert(extrinsic), "ndt"))
        rows.append((cpu, wall))
        print(f"{variant:44s} {1000 * cpu:6.1f} ms/scan CPU (ratio {cpu / rows[0][0]:.2f}), {1000 * wall:6.1f} wall"
              f" (ratio {wall / rows[0][1]:.2f}), {loc.iterations.mean():4.1f} Newton iterations/scan (last match), "
              f"poor {int(loc.poor.sum())}, APE {1000 * ape['translation_rmse_m']:5.2f} mm "
              f"{ape['rotation_rmse_deg']:.3f} deg", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
