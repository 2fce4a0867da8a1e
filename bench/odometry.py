"""Bench: the ground truth's rough OS0 odometry (KISS-ICP, pipeline.mapping.odometry) under several settings on a
twin bag: CPU seconds per frame, and translation / rotation APE (SE(3)-aligned) of the base_link poses against
the twin's exact truth, with each variant's time as a ratio to the reference (the first variant). The frames are
decoded once and shared, so only the odometry itself is timed.

    .venv/bin/python bench/odometry.py BAG [--frames 80] [--variants "ref;max_points_per_voxel=5;..."]

A variant is `;`-separated, its overrides `,`-separated `field=value` pairs of OdometryConfig ("ref": no override).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import fields, replace
from pathlib import Path

import numpy as np

DEFAULT_VARIANTS = "ref;max_points_per_voxel=5;max_points_per_voxel=10,max_iterations=30"


def _parse(variant: str, base: object) -> object:
    if variant.strip() == "ref":
        return base
    types = {f.name: f.type for f in fields(base)}  # type: ignore[arg-type]
    overrides: dict[str, object] = {}
    for item in variant.split(","):
        key, value = item.split("=")
        key = key.strip()
        if key not in types:
            raise SystemExit(f"unknown OdometryConfig field {key!r}")
        text = value.strip()
        overrides[key] = None if text == "None" else (text == "True" if text in ("True", "False") else
                                                     (int(text) if text.lstrip("-").isdigit() else float(text)))
    return replace(base, **overrides)  # type: ignore[type-var]


def main() -> int:
    from lidarbench.pipeline.bags.reader import open_bag
    from lidarbench.pipeline.mapping.config import OdometryConfig
    from lidarbench.pipeline.mapping.odometry import run_odometry
    from lidarbench.pipeline.mapping.report import compare
    from lidarbench.pipeline.mapping.sources import bag_extrinsics
    from lidarbench.pipeline.mapping.write import poses_trajectory
    from lidarbench.pipeline.trajectory import read_trajectory
    from lidarbench.pipeline.twin.config import files_beside

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("bag", type=Path)
    ap.add_argument("--frames", type=int, default=80)
    ap.add_argument("--variants", default=DEFAULT_VARIANTS)
    ap.add_argument("--repeats", type=int, default=1)
    args = ap.parse_args()

    with open_bag(args.bag) as bag:
        spin = bag.manifest.sensor("OS0-128").name
        extrinsic = bag_extrinsics(args.bag, bag.manifest, None).matrix(bag.manifest, spin)
        frames = [f for _, f in zip(range(args.frames), bag.frames([spin]), strict=False)]
    truth = read_trajectory(files_beside(args.bag)["trajectory"], "tum").trajectory
    print(f"{args.bag.name}: {len(frames)} OS0 frames")
    rows = []
    for variant in args.variants.split(";"):
        config = _parse(variant, OdometryConfig())
        cpu, wall = [], []
        for _ in range(args.repeats):
            start, start_cpu = time.perf_counter(), time.process_time()
            odometry = run_odometry(frames, extrinsic, config)  # type: ignore[arg-type]
            cpu.append(time.process_time() - start_cpu)
            wall.append(time.perf_counter() - start)
        ape, _ = compare(truth, poses_trajectory(odometry.stamps, odometry.poses, "odometry"))
        rows.append((variant, float(np.median(cpu)) / len(frames), float(np.median(wall)) / len(frames)))
        print(f"{variant:50s} {1000 * rows[-1][1]:6.1f} ms/frame CPU (ratio {rows[-1][1] / rows[0][1]:.2f}), "
              f"{1000 * rows[-1][2]:6.1f} wall  APE {1000 * ape['translation_rmse_m']:6.1f} mm "
              f"{ape['rotation_rmse_deg']:.3f} deg", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
