"""`lidarbench simulate`: write a digital-twin bag in the TIERS enhanced layout, with its truth beside it."""

from __future__ import annotations

import argparse
from pathlib import Path

from lidarbench.commands._common import fail, print_json

SCENES = ("indoor_lab", "corridor", "hall", "forest", "road")
SENSORS = ("OS0", "OS1", "Velo", "Avia", "Hori")
RESOLUTIONS = ("2048x10", "1024x10", "512x10")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "simulate",
        help="simulate a TIERS-like recording (bag + ground truth) with the digital twin",
        description="Ray-cast the TIERS sensor suite through a procedural scene along a pushed-cart trajectory "
        "and write a bag with the enhanced release's topics, plus the truth: base_link trajectory (TUM), "
        "scene mesh (PLY), extrinsics (JSON) and the simulation config (JSON).",
    )
    p.add_argument("--scene", choices=SCENES, default="indoor_lab")
    p.add_argument("--duration", type=float, default=20.0, metavar="S", help="seconds of recording (default 20)")
    p.add_argument("--seed", type=int, default=0, help="seed of the scene layout, motion and noise")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory")
    p.add_argument("--sensors", default=",".join(SENSORS), help=f"comma-separated lidars (default {','.join(SENSORS)})")
    p.add_argument("--resolution", choices=RESOLUTIONS, default="2048x10", help="Ouster lidar mode")
    p.add_argument("--ros2", action="store_true", help="write a rosbag2 folder instead of a ROS1 .bag")
    p.add_argument("--extrinsics", choices=("published", "nominal", "perturbed"), default="published")
    p.add_argument("--no-imu", action="store_true", help="leave out the lidars' IMUs")
    p.add_argument("--no-images", action="store_true", help="leave out the Ouster range/reflectivity/near-IR images")
    p.add_argument("--scale", type=float, default=1.0, help="scene size factor (default 1.0)")
    p.add_argument("--clutter", type=float, default=1.0, help="factor on furniture/trunks/undergrowth counts")
    p.add_argument("--force", action="store_true", help="overwrite an existing bag of the same name")
    p.add_argument("--reuse", action="store_true", help="keep an existing run of the same config instead of failing")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=run)


def _sensors(text: str) -> tuple[str, ...]:
    by_lower = {s.lower(): s for s in SENSORS}
    out = []
    for item in filter(None, (t.strip() for t in text.split(","))):
        if item.lower() not in by_lower:
            raise ValueError(f"unknown sensor {item!r} in --sensors; choose from {','.join(SENSORS)}")
        out.append(by_lower[item.lower()])
    if not out:
        raise ValueError("--sensors names no sensor")
    return tuple(dict.fromkeys(out))


def run(args: argparse.Namespace) -> int:
    from lidarbench.pipeline.progress import TqdmProgress
    from lidarbench.pipeline.twin import SceneConfig, SimConfig, cached, simulate

    try:
        config = SimConfig(
            scene=SceneConfig(args.scene, seed=args.seed, size_scale=args.scale, clutter=args.clutter),
            duration_s=args.duration,
            seed=args.seed,
            sensors=_sensors(args.sensors),
            resolution=args.resolution,
            imus=not args.no_imu,
            ouster_images=not args.no_images,
            extrinsics=args.extrinsics,
            fmt="ros2" if args.ros2 else "ros1",
        )
    except ValueError as e:
        return fail(str(e))
    result = cached(config, args.out) if args.reuse else None
    if result is None:
        bar = TqdmProgress(desc="simulate")
        try:
            result = simulate(config, args.out, bar.as_progress(), overwrite=args.force or args.reuse)
        except FileExistsError as e:
            return fail(str(e))
        finally:
            bar.close()
    summary = {
        "bag": str(result.bag),
        "truth": {k: str(getattr(result, k)) for k in ("trajectory", "mesh", "extrinsics", "config")},
        "messages": result.messages,
        "points": result.points,
        "rays": result.rays,
        "timings_s": {k: round(v, 3) for k, v in result.timings.items()},
    }
    if args.json:
        print_json(summary)
    else:
        print(f"bag: {result.bag}")
        for key, path in summary["truth"].items():
            print(f"{key}: {path}")
        for topic, n in sorted(result.messages.items()):
            print(f"  {topic}: {n} messages")
        print(f"rays cast: {result.rays:,}; returns: " + ", ".join(f"{k} {v:,}" for k, v in result.points.items()))
    return 0
