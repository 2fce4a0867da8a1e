"""`lidarbench view`: the 3D viewer (viser) on its own port, without the web server."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("view", help="open the 3D viewer: sequence browser, calibration, map, comparison",
                              description="The 3D viewer on the data directory's sequences, and on any ROS1/ROS2 "
                              "bags given: every PointCloud2/Livox topic a lidar layer, Imu plots, PoseStamped/"
                              "Odometry/NavSatFix paths, images in panels (TIERS topic names give nicer labels).")
    p.add_argument("bags", nargs="*", type=Path, metavar="BAG",
                   help="ROS1 .bag, ROS2 bag folder or .db3/.mcap file to open (listed first)")
    p.add_argument("--data", type=Path, default=None, help="data directory (default $LIDARBENCH_DATA or ./var)")
    p.add_argument("--db", default=None, help="database URL (default sqlite:///<data>/lidarbench.db)")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8080)
    p.add_argument("--leaderboard-url", default=None, help="link back to the leaderboard page")
    p.add_argument("--trajectory", action="append", default=[], metavar="[LABEL=]FILE",
                   help="extra trajectory to offer in the comparison view (repeatable)")
    p.set_defaults(func=run)


def _trajectories(values: list[str]) -> tuple[tuple[str, Path], ...]:
    out = []
    for v in values:
        label, _, path = v.rpartition("=") if "=" in v else ("", "", v)
        out.append((label or Path(path).stem, Path(path)))
    return tuple(out)


def _check_bags(bags: tuple[Path, ...]) -> str | None:
    """Open each bag once so that a bad one is named before the viewer starts (not in a tab later)."""
    from lidarbench.pipeline.bags.reader import open_bag
    from lidarbench.pipeline.errors import LidarbenchError

    for path in bags:
        try:
            with open_bag(path):
                pass
        except (LidarbenchError, ValueError, OSError) as exc:  # InputError is a ValueError
            return str(exc)
    return None


def run(args: argparse.Namespace) -> int:
    import os
    import time

    from lidarbench.commands._common import fail
    from lidarbench.web.viewer.app import start_viewer
    from lidarbench.web.viewer.data import ViewerSettings

    data = args.data or Path(os.environ.get("LIDARBENCH_DATA") or "var")
    trajectories = _trajectories(args.trajectory)
    missing = [str(p) for _, p in trajectories if not p.is_file()]
    if missing:
        return fail(f"trajectory file not found: {', '.join(missing)}")
    bags = tuple(args.bags)
    problem = _check_bags(bags)
    if problem:
        return fail(problem)
    settings = ViewerSettings(data_dir=data, db_url=args.db or os.environ.get("LIDARBENCH_DB"), host=args.host,
                              port=args.port, leaderboard_url=args.leaderboard_url, trajectories=trajectories,
                              bags=bags)
    viewer = start_viewer(settings)
    print(f"lidarbench viewer: {viewer.url}  (data {data.resolve()}; Ctrl-C to stop)", flush=True)
    try:
        while True:
            time.sleep(1.0)
    finally:
        viewer.stop()
