"""`lidarbench pipelines`: the SLAM/odometry pipelines `lidarbench run` and the baseline job can run here, with
version, URL, default parameters, whether they need an IMU and which TIERS lidars they take (and why not)."""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "pipelines",
        help="list the SLAM pipelines lidarbench can run (evalio's, kiss-icp, your own)",
        description="List every registered pipeline: name, version, URL, needs_imu, the TIERS lidars it takes "
        "and its default parameters (what `lidarbench run --set KEY=VALUE` can change).",
    )
    p.add_argument("--json", action="store_true", help="print one JSON list")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from lidarbench.commands._common import fail, print_json
    from lidarbench.pipeline.baselines.registry import load_registry
    from lidarbench.pipeline.errors import BaselineError

    try:
        listing = load_registry().listing()
    except BaselineError as exc:
        return fail(str(exc))
    if args.json:
        print_json([{**(row.info.to_dict() if row.info else {"name": row.name}), "target": row.target,
                     "available": row.info is not None, "unavailable": row.unavailable} for row in listing])
        return 0
    for row in listing:
        if row.info is None:
            print(f"{row.name:12s} unavailable: {row.unavailable}\n")
            continue
        info = row.info
        takes = ", ".join(k for k, why in info.lidars.items() if why is None) or "none"
        print(f"{info.name:12s} {info.version:8s} {'lidar-inertial' if info.needs_imu else 'lidar-only':14s} "
              f"{info.source}  {info.url}")
        print(f"{'':12s} lidars: {takes}")
        for key, why in info.lidars.items():
            if why is not None:
                print(f"{'':12s} not {key}: {why}")
        params = ", ".join(f"{k}={v!r}" for k, v in sorted(info.default_params.items()))
        print(f"{'':12s} defaults: {params}\n")
    return 0
