"""`lidarbench run PIPELINE BAG --sensor SENSOR --out OUT.tum`: one SLAM pipeline over one lidar of a bag (plus
its IMU when the pipeline uses one), in a process of its own; writes the trajectory, prints the measured
resources and, when the bag has a reference (twin truth, MOCAP, GNSS), the APE the leaderboard would show.

Exit codes: 0 the run succeeded; 1 the pipeline failed, diverged or timed out; 2 the request is invalid."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "run",
        help="run one SLAM pipeline on one lidar of a bag: trajectory, CPU/RAM/pose rate, APE",
        description="Run PIPELINE (see `lidarbench pipelines`) over SENSOR's scans in BAG, write the trajectory "
        "as TUM and print the measured resources and the APE against the bag's reference.",
        epilog="exit codes: 0 succeeded, 1 the pipeline failed/diverged/timed out, 2 invalid request",
    )
    p.add_argument("pipeline", metavar="PIPELINE", help="pipeline name, or module:attr of your own")
    p.add_argument("bag", metavar="BAG", type=Path, help="ROS1 .bag, ROS2 bag folder or .db3/.mcap")
    p.add_argument("--sensor", required=True, help="lidar (manifest key, e.g. OS0, OS1, Velo, Hori, Avia)")
    p.add_argument("--out", required=True, type=Path, metavar="OUT.tum", help="trajectory file to write (TUM)")
    p.add_argument("--frame", choices=("sensor", "base_link"), default="sensor",
                   help="poses of the lidar's frame (default) or of base_link through the lidar's extrinsic")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a default parameter (repeatable)")
    p.add_argument("--imu", metavar="SENSOR", help="use another lidar's IMU (default: the lidar's own; OS0 for Velo)")
    p.add_argument("--start", type=float, metavar="S", help="skip the first S seconds of the bag")
    p.add_argument("--duration", type=float, metavar="S", help="run over S seconds only")
    p.add_argument("--extrinsics", metavar="published|nominal|FILE",
                   help="extrinsics to use (default: a twin's own beside the bag, else published)")
    p.add_argument("--ground-truth", type=Path, metavar="FILE", help="base_link reference to score against")
    p.add_argument("--timeout", type=float, metavar="S", help="stop the pipeline after S seconds")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=run)


def parse_overrides(items: list[str]) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--set {item!r}: expected KEY=VALUE")
        out[key.strip()] = value
    return out


def run(args: argparse.Namespace) -> int:
    from lidarbench.commands._common import fail, print_json
    from lidarbench.pipeline.baselines.run import RunRequest, run_baseline
    from lidarbench.pipeline.errors import LidarbenchError
    from lidarbench.pipeline.progress import Cancelled, TqdmProgress

    try:
        request = RunRequest(args.pipeline, args.bag, args.sensor, args.out, args.frame,
                             parse_overrides(args.overrides), args.imu, args.start, args.duration, args.extrinsics,
                             args.ground_truth, args.timeout)
    except ValueError as exc:
        return fail(str(exc))
    bar = TqdmProgress(desc=args.pipeline)
    try:
        result = run_baseline(request, bar.as_progress())
    except LidarbenchError as exc:
        return fail(str(exc))
    except Cancelled as exc:
        return fail(str(exc), code=130)
    finally:
        bar.close()
    if args.json:
        print_json(result.summary)
    else:
        print(render(result.summary))
    if not result.ok:
        fail(f"{result.summary['pipeline']} failed: {result.error}", code=1)
        return 1
    return 0


def render(s: dict[str, Any]) -> str:
    def fmt(value: Any, unit: str = "", digits: int = 1) -> str:
        return "n/a" if value is None else f"{value:.{digits}f}{unit}"

    lines = [f"{s['pipeline']} {s['version']} on {s['sensor']} ({s['frames']} scans, {s['poses']} poses, "
             f"{fmt(s['data_s'], ' s')} of data)"]
    if s.get("trajectory"):
        lines.append(f"trajectory:      {s['trajectory']} ({s['frame']} frame)")
    lines += [
        f"processing:      {fmt(s['pipeline_s'], ' s', 2)} in the pipeline, {fmt(s['wall_s'], ' s', 2)} wall",
        f"pose rate:       {fmt(s['pose_rate_hz'], ' Hz')}  (realtime x{fmt(s['realtime_factor'], '', 2)})",
        f"cpu:             {fmt(s['cpu_percent'], ' %')} (100 = one core)",
        f"memory:          peak {fmt(s['rss_peak_mb'], ' MB')}, mean {fmt(s['rss_mean_mb'], ' MB')}",
        f"platform:        {s['platform']['cpu']}, {s['platform']['logical_cores']} cores, "
        f"{s['platform']['ram_gb']} GB, {s['platform']['os']}",
    ]
    ape = s.get("ape")
    if ape:
        if ape.get("diverged"):
            lines.append(f"APE:             N/A (diverged: {ape.get('diverged_reason')})")
        else:
            lines.append(f"APE:             mean {ape['mean']:.4f} m, std {ape['std']:.4f} m, rmse {ape['rmse']:.4f} m "
                         f"(SE(3), base_link, vs {ape['ground_truth']})")
    elif s.get("status") == "succeeded":
        lines.append("APE:             no reference in the bag (twin truth, MOCAP or GNSS)")
    return "\n".join(lines)
