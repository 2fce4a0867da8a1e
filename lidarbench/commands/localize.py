"""`lidarbench localize`: NDT localisation of lidar scans (a bag's stream or a folder of PCD/PLY
files) against a prior map; writes a TUM trajectory and a per-scan fitness CSV beside it."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from lidarbench.commands._common import fail, given, print_json, with_progress


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "localize",
        help="localise lidar scans against a prior map with NDT; writes TUM + fitness CSV",
        description=(
            "Localise the scans of BAG (one lidar stream, sequentially with a constant-velocity motion "
            "model) or of a folder of PCD/PLY scans (--scans DIR with --init: one pose per scan = each "
            "scan's initial guess, or one pose = sequential mode) against MAP with P2D-NDT."
        ),
    )
    p.add_argument("bag", nargs="?", help="ROS1 .bag file, ROS2 bag folder, or .db3/.mcap file")
    p.add_argument("--map", required=True, type=Path, help="prior map (.pcd or .ply)")
    p.add_argument("--scans", type=Path, help="folder of .pcd/.ply scans (file-name order) instead of a bag")
    p.add_argument("--init", type=Path,
                   help="TUM file of initial lidar pose(s) in the map frame; BAG mode uses the pose nearest the first"
                        " scan (default: the bag's MOCAP pose or GNSS fix through the lidar's extrinsic)")
    p.add_argument("--sensor", default="OS0", help="lidar of the bag to localise (default OS0)")
    p.add_argument("--out", required=True, type=Path, help="output TUM trajectory")
    # Each NDT flag overrides one NdtConfig field only when given; the defaults are NdtConfig's.
    p.add_argument("--resolution", type=float, help="NDT cell size in metres (default: NdtConfig.resolution)")
    p.add_argument("--scan-voxel", type=float, help="scan voxel filter in metres, 0 = off (NdtConfig.scan_voxel)")
    p.add_argument("--neighbors", choices=("direct1", "direct7", "direct26", "radius"),
                   help="map cells each point is scored against (default: NdtConfig.neighbor_search): direct7 is the"
                        " point's cell and its 6 face neighbours; radius, cells with a mean within one resolution"
                        " as PCL 1.13, is ~15%% slower and more accurate")
    p.add_argument("--max-iterations", type=int, help="Newton iterations per scan (NdtConfig.max_iterations)")
    p.add_argument("--min-fitness", type=float,
                   help="flag matches with a lower inlier fraction (NdtConfig.min_fitness)")
    p.add_argument("--max-jump", type=float, help="flag matches further than this (m) from the prediction / "
                   "initial guess (NdtConfig.max_translation_jump)")
    p.add_argument("--max-jump-deg", type=float,
                   help="the same for rotation, in degrees (NdtConfig.max_rotation_jump)")
    p.add_argument("--no-deskew", action="store_const", const=False, dest="deskew",
                   help="do not deskew scans that carry per-point times")
    p.add_argument("--rate", type=float, default=10.0,
                   help="scan rate (Hz) for stamps in sequential folder mode when file names are not stamps")
    p.add_argument("--json", action="store_true", help="print a machine-readable summary")
    p.set_defaults(func=run)


NDT_FLAGS = {"resolution": "resolution", "scan_voxel": "scan_voxel", "neighbors": "neighbor_search",
             "max_iterations": "max_iterations", "min_fitness": "min_fitness", "max_jump": "max_translation_jump",
             "deskew": "deskew"}


def fitness_path(out: Path) -> Path:
    return out.with_name(out.stem + ".fitness.csv")


def run(args: argparse.Namespace) -> int:
    import math
    import warnings

    from lidarbench.pipeline.config import load_config
    from lidarbench.pipeline.ndt import NdtConfig

    if (args.bag is None) == (args.scans is None):
        return fail("give either BAG or --scans DIR (not both)")
    if args.scans is not None and args.init is None:
        return fail("--scans needs --init INIT.tum (one pose per scan, or one pose for sequential mode)")
    overrides = given(args, NDT_FLAGS)
    if args.max_jump_deg is not None:
        overrides["max_rotation_jump"] = math.radians(args.max_jump_deg)
    config = load_config(NdtConfig, None, overrides, where="flags")
    # open3d ships an older TBB than numba wants; numba then uses OpenMP, which is fine
    warnings.filterwarnings("ignore", message=".*TBB threading layer.*")
    done, code = with_progress("localize", lambda p: _localize(args, config, p))
    if done is None:
        return code
    result, notes = done
    return _write(args, result, notes)


def _localize(args: argparse.Namespace, config: Any, progress: Any) -> tuple[Any, list[str]]:
    from lidarbench.pipeline.ndt import NdtMap
    from lidarbench.pipeline.ndt.sources import initial_from_bag, initial_from_trajectory, localize_bag, localize_folder
    from lidarbench.pipeline.trajectory import read_trajectory

    init = read_trajectory(args.init, "tum", min_poses=1).trajectory if args.init else None
    progress.update("map", 0.0, f"building NDT cells of {args.map.name}")
    ndt_map = NdtMap.from_file(args.map, config)
    notes = [f"map {args.map}: {ndt_map.n_points} points, {len(ndt_map)} cells at {config.resolution} m"]
    if args.scans is not None:
        return localize_folder(ndt_map, args.scans, init, config, progress, rate_hz=args.rate), notes
    from lidarbench.pipeline.bags.reader import open_bag
    from lidarbench.pipeline.errors import BagError

    with open_bag(args.bag) as bag:
        if not bag.has(args.sensor):
            raise BagError(f"{args.bag}: no points stream for sensor {args.sensor!r}")
        if init is not None:
            start = initial_from_trajectory(init, float(bag.stamps(args.sensor)[0]), str(args.init))
        else:
            start = initial_from_bag(bag, args.sensor)
        notes.append(f"initial pose: {start.source}" + (f" (warning: {start.warning})" if start.warning else ""))
        result = localize_bag(ndt_map, bag, args.sensor, start, config, progress)
    return result, notes


def _write(args: argparse.Namespace, result: Any, notes: list[str]) -> int:
    import numpy as np

    from lidarbench.pipeline.trajectory import write_tum

    if len(result) == 0:
        return fail(f"no scans to localise in {args.bag or args.scans}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_tum(args.out, result.trajectory())
    csv_path = fitness_path(args.out)
    result.write_fitness_csv(csv_path)
    summary = {
        "out": str(args.out),
        "fitness_csv": str(csv_path),
        "scans": len(result),
        "poor": int(result.poor.sum()),
        "retried": int(result.retried.sum()),
        "median_seconds_per_scan": float(np.median(result.seconds)),
        "median_fitness": float(np.median(result.fitness)),
        "warnings": [{"index": w.index, "stamp": w.stamp, "reason": w.reason} for w in result.warnings],
        "notes": notes,
    }
    if args.json:
        print_json(summary)
        return 0
    for line in notes:
        print(line)
    for w in result.warnings:
        print(f"warning: scan {w.index} at {w.stamp:.6f} s: poor match: {w.reason}")
    print(f"{len(result)} scans, {summary['poor']} poor, median {summary['median_seconds_per_scan'] * 1e3:.1f} ms/scan,"
          f" median fitness {summary['median_fitness']:.3f}")
    print(f"wrote {args.out} and {csv_path}")
    return 0
