"""`lidarbench build-map`: the prior map of a bag by Algorithm 1 of the TIERS paper (still Avia submaps
placed by OS0 odometry, merged by GICP, denoised); writes map.pcd/.ply, submap poses and fitness."""

from __future__ import annotations

import argparse
from pathlib import Path

from lidarbench.commands._common import fail, given, print_json, with_progress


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
    p.add_argument("--no-fill", action="store_const", const=False, dest="fill",
                   help="do not add OS0 points where the Avia never looked (sets fill.enabled false)")
    p.add_argument("--voxel", type=float, help="final map voxel size in metres (default: MapConfig denoise.voxel)")
    p.add_argument("--json", action="store_true", help="print a machine-readable summary")


MAP_FLAGS = {"fill": "fill.enabled", "voxel": "denoise.voxel"}


def map_overrides(args: argparse.Namespace, prefix: str = "") -> dict[str, object]:
    """The MapConfig settings the user's flags change (keys under `prefix`, e.g. "map.")."""
    from lidarbench.pipeline.errors import ConfigError

    if args.voxel is not None and args.voxel <= 0:
        raise ConfigError(f"--voxel must be positive, got {args.voxel}")
    return {prefix + key: value for key, value in given(args, MAP_FLAGS).items()}


def map_config(args: argparse.Namespace) -> object:
    from lidarbench.pipeline.config import load_config
    from lidarbench.pipeline.mapping.config import MapConfig

    return load_config(MapConfig, args.config, map_overrides(args))


def run(args: argparse.Namespace) -> int:
    from lidarbench.pipeline.mapping.build import build_map, summary

    if not args.bag.exists():
        return fail(f"{args.bag}: no such bag")
    config = map_config(args)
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
