"""`lidarbench groundtruth`: build-map, then NDT localisation of the OS0 scans against the map; writes
groundtruth.tum and a report (JSON + PNG as Fig. 5 of the paper)."""

from __future__ import annotations

import argparse

from lidarbench.commands._common import fail, given, print_json, with_progress
from lidarbench.commands.build_map import add_common, map_overrides


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "groundtruth",
        help="regenerate a bag's ground truth: prior map (Algorithm 1) + NDT localisation + report",
        description="Runs build-map (into OUT/map), localises every OS0 scan against the map with NDT, and "
        "writes OUT/groundtruth.tum (base_link in the map frame), OUT/ndt_fitness.csv and OUT/report.json / "
        "report.png: the per-axis spread over the still periods, the difference to MOCAP/GNSS when the bag "
        "has them, and on digital-twin bags the errors against the exact truth (trajectory and map).",
    )
    add_common(p)
    p.add_argument("--resolution", type=float, help="NDT cell size in metres (default: GroundTruthConfig ndt)")
    p.add_argument("--refine", action="store_const", const=True,
                   help="refine each NDT pose by GICP on the dense map (sets refine.enabled)")
    p.set_defaults(func=run)


GROUNDTRUTH_FLAGS = {"refine": "refine.enabled", "resolution": "ndt.resolution"}


def run(args: argparse.Namespace) -> int:
    from lidarbench.pipeline.mapping.groundtruth import GroundTruthConfig, generate_ground_truth

    if not args.bag.exists():
        return fail(f"{args.bag}: no such bag")
    overrides = {**map_overrides(args, "map."), **given(args, GROUNDTRUTH_FLAGS)}
    config = (GroundTruthConfig.load(args.config, overrides) if args.config
              else GroundTruthConfig.from_dict({}, overrides))
    result, code = with_progress("groundtruth", lambda p: generate_ground_truth(args.bag, args.out, config, p))
    if result is None:
        return code
    import json

    report = json.loads(result.files["report_json"].read_text())
    if args.json:
        print_json({"files": {k: str(v) for k, v in result.files.items()}, "report": report})
    else:
        print(f"ground truth: {len(result.trajectory)} poses -> {result.files['groundtruth_tum']}")
        if report.get("still_std_max_m"):
            print(
                "still std (cm, max over periods): " + " / ".join(f"{100 * v:.2f}" for v in report["still_std_max_m"])
            )
        for key in ("reference", "truth"):
            if key in report:
                r = report[key]
                line = f"{r.get('kind', key)}: translation RMSE {100 * r['translation_rmse_m']:.2f} cm"
                if "rotation_rmse_deg" in r:
                    line += f", rotation RMSE {r['rotation_rmse_deg']:.3f} deg"
                if "map_surface" in r:
                    line += f", map mean distance to surface {100 * r['map_surface']['mean_m']:.2f} cm"
                print(line)
    return 0
