"""`lidarbench simulate`: write a digital-twin bag in the TIERS enhanced layout, with its truth beside it."""

from __future__ import annotations

import argparse
from pathlib import Path

from lidarbench.commands._common import given, print_json

SCENES = ("indoor_lab", "corridor", "hall", "forest", "road")
SENSORS = ("OS0", "OS1", "Velo", "Avia", "Hori")
RESOLUTIONS = ("2048x10", "1024x10", "512x10")
EFFECTS = ("clock", "imu_bias_walk", "vibration", "ouster_beams", "livox_patterns", "dynamics", "glass")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "simulate",
        help="simulate a TIERS-like recording (bag + ground truth) with the digital twin",
        description="Ray-cast the TIERS sensor suite through a procedural scene along a pushed-cart trajectory "
        "and write a bag with the enhanced release's topics, plus the truth: base_link trajectory (TUM), "
        "scene mesh (PLY), extrinsics (JSON) and the simulation config (JSON).",
    )
    # Each flag overrides one SimConfig field only when given; the defaults are SimConfig's.
    p.add_argument("--scene", choices=SCENES, help="procedural scene (default: SimConfig scene.name)")
    p.add_argument("--duration", type=float, metavar="S", help="seconds of recording (default: SimConfig.duration_s)")
    p.add_argument("--seed", type=int, help="seed of the scene layout, motion and noise (default: SimConfig.seed)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory")
    p.add_argument("--sensors", help=f"comma-separated lidars of {','.join(SENSORS)} (default: all)")
    p.add_argument("--resolution", choices=RESOLUTIONS, help="Ouster lidar mode (default: SimConfig.resolution)")
    p.add_argument("--ros2", action="store_const", const="ros2", dest="fmt",
                   help="write a rosbag2 folder instead of a ROS1 .bag")
    p.add_argument("--extrinsics", choices=("published", "nominal", "perturbed"),
                   help="extrinsics the twin mounts its sensors with (default: SimConfig.extrinsics)")
    p.add_argument("--no-imu", action="store_const", const=False, dest="imus", help="leave out the lidars' IMUs")
    p.add_argument("--no-images", action="store_const", const=False, dest="ouster_images",
                   help="leave out the Ouster range/reflectivity/near-IR images")
    p.add_argument("--realism", choices=("ideal", "real"),
                   help="ideal platform, or every realistic effect on (default: SimConfig.realism)")
    p.add_argument("--with", dest="with_effects", metavar="EFFECTS",
                   help=f"comma-separated effects to switch on whatever the preset: {','.join(EFFECTS)}")
    p.add_argument("--without", dest="without_effects", metavar="EFFECTS",
                   help="comma-separated effects to switch off whatever the preset")
    p.add_argument("--scale", type=float, help="scene size factor (default: SimConfig scene.size_scale)")
    p.add_argument("--clutter", type=float, help="factor on furniture/trunks/undergrowth counts (scene.clutter)")
    p.add_argument("--force", action="store_true", help="overwrite an existing bag of the same name")
    p.add_argument("--reuse", action="store_true", help="keep an existing run of the same config instead of failing")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=run)


SIM_FLAGS = {"scene": "scene.name", "duration": "duration_s", "seed": "seed", "resolution": "resolution",
             "fmt": "fmt", "extrinsics": "extrinsics", "imus": "imus", "ouster_images": "ouster_images",
             "scale": "scene.size_scale", "clutter": "scene.clutter", "realism": "realism"}


def sim_overrides(args: argparse.Namespace) -> dict[str, object]:
    overrides = given(args, SIM_FLAGS)
    if args.seed is not None:
        overrides["scene.seed"] = args.seed  # one --seed drives the layout as well as the motion and noise
    if args.sensors is not None:
        overrides["sensors"] = list(_sensors(args.sensors))
    for flag, on in (("with_effects", True), ("without_effects", False)):
        for name in _effects(getattr(args, flag, None), flag):
            overrides[f"effects.{name}"] = on
    return overrides


def _effects(text: str | None, flag: str) -> list[str]:
    from lidarbench.pipeline.errors import ConfigError

    names = [t.strip() for t in (text or "").split(",") if t.strip()]
    unknown = [n for n in names if n not in EFFECTS]
    if unknown:
        option = "--" + flag.split("_")[0]
        raise ConfigError(f"unknown effect(s) {', '.join(unknown)} in {option}; choose from {','.join(EFFECTS)}")
    return names


def _sensors(text: str) -> tuple[str, ...]:
    from lidarbench.pipeline.errors import ConfigError

    by_lower = {s.lower(): s for s in SENSORS}
    out = []
    for item in filter(None, (t.strip() for t in text.split(","))):
        if item.lower() not in by_lower:
            raise ConfigError(f"unknown sensor {item!r} in --sensors; choose from {','.join(SENSORS)}")
        out.append(by_lower[item.lower()])
    if not out:
        raise ConfigError("--sensors names no sensor")
    return tuple(dict.fromkeys(out))


def run(args: argparse.Namespace) -> int:
    from lidarbench.pipeline.config import load_config
    from lidarbench.pipeline.progress import TqdmProgress
    from lidarbench.pipeline.twin import SimConfig, cached, simulate

    config = load_config(SimConfig, None, sim_overrides(args), where="flags")
    result = cached(config, args.out) if args.reuse else None
    if result is None:
        bar = TqdmProgress(desc="simulate")
        try:
            result = simulate(config, args.out, bar.as_progress(), overwrite=args.force or args.reuse)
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
