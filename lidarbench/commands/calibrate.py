"""`lidarbench calibrate`: each lidar's extrinsic to base_link by joint GICP against the OS0."""

from __future__ import annotations

import argparse
from pathlib import Path

from lidarbench.commands._common import given, print_json, with_progress


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "calibrate",
        help="calibrate every lidar against the OS0 (GICP over still moments)",
        description="Estimate each lidar's sensor->base_link extrinsic (base_link = OS0 turned 45 deg) by GICP "
        "against the OS0 over several still moments, Livox clouds integrated over their first frames. Writes "
        "calibration.json and calibration.urdf, with residuals and the difference to the published values.",
    )
    p.add_argument("bag", type=Path, help="ROS1 .bag or ROS2 bag")
    p.add_argument("--sensors", help="comma-separated lidars (default: CalibrationConfig.sensors)")
    p.add_argument("--initial", help="initial guess: published, nominal, or an extrinsics/calibration JSON file "
                   "(default: CalibrationConfig.initial)")
    p.add_argument("--moments", type=int, help="still moments to use (default: CalibrationConfig.moments)")
    p.add_argument("--livox-frames", type=int,
                   help="Livox frames integrated per moment (default: CalibrationConfig.livox_frames)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from lidarbench.pipeline.calibration.config import CalibrationConfig
    from lidarbench.pipeline.calibration.run import calibrate_bag
    from lidarbench.pipeline.config import load_config
    from lidarbench.pipeline.manifest import load_manifest

    manifest = load_manifest()
    overrides = given(args, {"initial": "initial", "moments": "moments", "livox_frames": "livox_frames"})
    if args.sensors is not None:
        overrides["sensors"] = [manifest.sensor(s.strip()).name for s in args.sensors.split(",") if s.strip()]
    config = load_config(CalibrationConfig, None, overrides, where="flags")
    done, code = with_progress("calibrate", lambda p: calibrate_bag(args.bag, config, p, manifest))
    if done is None:
        return code
    result, warnings = done
    json_path, urdf_path = result.write(args.out)
    if args.json:
        print_json({**result.to_dict(), "warnings": warnings, "json": str(json_path), "urdf": str(urdf_path)})
        return 0
    for w in warnings:
        print(f"warning: {w}")
    print(f"{'sensor':<9} {'median p2plane':>15} {'overlap':>8} {'vs published':>20}  initial->final p2plane")
    for s in result.sensors:
        r, r0, d = s.residuals, s.residuals_initial, s.vs_published
        print(f"{s.sensor:<9} {r.median_point_to_plane_m * 100:>12.2f} cm {r.overlap_fraction:>8.1%} "
              f"{d.translation_cm:>8.2f} cm {d.rotation_deg:>6.3f} deg  "
              f"{r0.median_point_to_plane_m * 100:.2f} -> {r.median_point_to_plane_m * 100:.2f} cm")
    print(f"wrote {json_path} and {urdf_path}")
    return 0
