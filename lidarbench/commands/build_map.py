"""`lidarbench build-map`: the prior map of a bag by Algorithm 1 of the TIERS paper (still Avia submaps
placed by OS0 odometry, merged by GICP, denoised); writes map.pcd/.ply, submap poses and fitness."""

from __future__ import annotations

import argparse
from pathlib import Path

from lidarbench.commands._common import fail, print_json, with_progress


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "build-map",
        help="build the prior (ground-truth) map of a bag: Algorithm 1 of the paper",
        description="Lidar odometry (KISS-ICP) on the OS0, still periods from the Avia IMU and the odometry, "
        "one dense Avia submap per still period, merged by GICP against the growing map, then denoised and "
        "voxelised. Writes map.pcd, map.ply, submaps.tum (refined), submaps_rough.tum, odometry.tum, "
        "submaps.csv (per-submap fitness) and map.json into --out.",
    )
    add_common(p)
    p.set_defaults(func=run)


def add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("bag", type=Path, help="ROS1 .bag file, ROS2 bag folder, or .db3/.mcap file")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory")
    p.add_argument("--config", type=Path, help="JSON settings (MapConfig fields; see pipeline/mapping/config.py)")
    p.add_argument(
        "--extrinsics",
        type=Path,
        help="extrinsics JSON (the twin's layout); default: the twin's file beside the bag, "
        "else the manifest's published extrinsics",
    )
    p.add_argument("--no-fill", action="store_true", help="do not add OS0 points where the Avia never looked")
    p.add_argument("--voxel", type=float, help="final map voxel size in metres (default 0.01)")
    p.add_argument("--json", action="store_true", help="print a machine-readable summary")


def map_config(args: argparse.Namespace) -> object:
    from lidarbench.pipeline.mapping.config import MapConfig

    config = MapConfig.load(args.config) if args.config else MapConfig()
    if args.no_fill:
        config.fill.enabled = False
    if args.voxel is not None:
        if args.voxel <= 0:
            raise ValueError(f"--voxel must be positive, got {args.voxel}")
        config.denoise.voxel = args.voxel
    return config


def run(args: argparse.Namespace) -> int:
    from lidarbench.pipeline.mapping.build import build_map, summary

    if not args.bag.exists():
        return fail(f"{args.bag}: no such bag")
    try:
        config = map_config(args)
    except (ValueError, TypeError) as exc:
        return fail(str(exc))
    result, code = with_progress("build-map", lambda p: build_map(args.bag, args.out, config, p, args.extrinsics))
    if result is None:
        return code
    doc = summary(result)
    if args.json:
        print_json(doc)
    else:
        poor = sum(1 for s in result.submaps if s.poor)
        print(
            f"map: {doc['points']} points from {len(result.submaps)} submaps ({poor} poorly matched) "
            f"-> {result.files['pcd']}"
        )
    return 0
