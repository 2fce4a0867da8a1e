"""`lidarbench info BAG`: what a bag holds, in TIERS terms (sensors, topics, rates, points per frame)."""

from __future__ import annotations

import argparse
from typing import Any

from lidarbench.commands._common import fail, print_json


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "info",
        help="summarise a ROS1/ROS2 bag: duration, topics, rates, TIERS sensors, points per frame",
        description="Summarise a ROS1 .bag or ROS2 .db3/.mcap bag in TIERS terms.",
    )
    p.add_argument("bag", help="ROS1 .bag file, ROS2 bag folder, or .db3/.mcap file")
    p.add_argument("--json", action="store_true", help="print machine-readable JSON")
    p.add_argument("--samples", type=int, default=5, help="frames sampled per lidar for points per frame")
    p.add_argument("--release", choices=("previous", "enhanced"), help="force the release's topic map")
    p.set_defaults(func=run)


def summarise(bag: Any, samples: int) -> dict[str, Any]:
    """The information `info` prints, as plain data (also used by the server)."""
    import numpy as np

    present = bag.sensors
    known = [s.name for s in bag.manifest.sensors]
    points: dict[str, dict[str, float]] = {}
    for sensor, infos in present.items():
        if not any(i.role == "points" for i in infos):
            continue
        n = bag.count(sensor, "points")
        picks = sorted({int(i) for i in np.linspace(0, n - 1, min(samples, n))}) if n else []
        sizes = [len(bag.frame(sensor, i, "points")) for i in picks]
        if sizes:
            points[sensor] = {
                "mean": float(np.mean(sizes)),
                "min": min(sizes),
                "max": max(sizes),
                "sampled": len(sizes),
            }
    return {
        "path": str(bag.path),
        "format": bag.fmt,
        "compression": bag.compression,
        "release": bag.release,
        "start": bag.start,
        "end": bag.end,
        "duration": bag.duration,
        "topics": [i.to_dict() for i in bag.streams()],
        "sensors": {name: sorted({i.role for i in infos}) for name, infos in present.items()},
        "missing_sensors": [s for s in known if s not in present],
        "points_per_frame": points,
    }


def _print(summary: dict[str, Any]) -> None:
    print(f"path:        {summary['path']}")
    print(f"format:      {summary['format']}  (compression: {summary['compression']})")
    print(f"release:     {summary['release'] or 'unknown (topics inferred)'}")
    print(f"duration:    {summary['duration']:.3f} s  ({summary['start']:.3f} .. {summary['end']:.3f})")
    print("sensors:")
    for name, roles in summary["sensors"].items():
        ppf = summary["points_per_frame"].get(name)
        extra = f"  ~{ppf['mean']:.0f} points/frame (min {ppf['min']}, max {ppf['max']})" if ppf else ""
        print(f"  {name:<9} {', '.join(roles)}{extra}")
    if "bz2" in summary["compression"]:
        print("note:        bz2 chunks are decompressed whole on every random access, which is slow;")
        print("             `rosbag decompress FILE` (or `rosbag compress --lz4`) makes browsing interactive")
    if summary["missing_sensors"]:
        print(f"not present: {', '.join(summary['missing_sensors'])}")
    print("topics:")
    width = max((len(t["topic"]) for t in summary["topics"]), default=10)
    for t in summary["topics"]:
        rate = f"{t['rate_hz']:8.2f} Hz" if t["rate_hz"] else "       - Hz"
        who = f"{t['sensor']}/{t['role']}" if t["sensor"] else "(not recognised)"
        mark = " (inferred)" if t["inferred"] and t["sensor"] else ""
        print(f"  {t['topic']:<{width}}  {t['count']:>7}  {rate}  {t['msgtype']:<32} {who}{mark}")


def run(args: argparse.Namespace) -> int:
    from lidarbench.pipeline.bags.reader import open_bag
    from lidarbench.pipeline.diagnostics import InputError

    try:
        with open_bag(args.bag, release=args.release) as bag:
            summary = summarise(bag, max(1, args.samples))
    except InputError as err:
        first = err.findings[0]
        return fail(f"{first.path}: {first.message}" if first.path else first.message)
    if args.json:
        print_json(summary)
    else:
        _print(summary)
    return 0
