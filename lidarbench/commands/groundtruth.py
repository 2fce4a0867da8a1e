"""`lidarbench groundtruth`: build-map, then NDT localisation of the OS0 scans against the map; writes
groundtruth.tum and a report (JSON + PNG as Fig. 5 of the paper)."""

from __future__ import annotations

import argparse
from pathlib import Path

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
    p.add_argument("--dense", action=argparse.BooleanOptionalAction, default=None,
                   help="the dense final map from every localised scan (map_dense.pcd; default on; --no-dense keeps "
                   "the prior map alone and sets dense.enabled false)")
    p.add_argument("more", nargs="*", type=Path, metavar="BAG",
                   help="further bags: the sequences run as a matrix on Dask, each into OUT/<bag name>/")
    p.add_argument("--scheduler", help="run on the Dask cluster of this scheduler (tcp://HOST:PORT); default with "
                   "several bags: a local cluster on 127.0.0.1")
    p.add_argument("--workers", type=int, default=2, help="worker processes of the local cluster (default 2)")
    p.add_argument("--chunk-scans", type=int, default=0, metavar="N",
                   help="on a cluster, split the NDT of a sequence longer than N scans into chunks of N scans run "
                   "on other workers and joined in order (default 0: one piece)")
    p.set_defaults(func=run)


GROUNDTRUTH_FLAGS = {"refine": "refine.enabled", "resolution": "ndt.resolution", "dense": "dense.enabled"}


def run(args: argparse.Namespace) -> int:
    from lidarbench.pipeline.mapping.groundtruth import GroundTruthConfig, generate_ground_truth

    if not args.bag.exists():
        return fail(f"{args.bag}: no such bag")
    overrides = {**map_overrides(args, "map."), **given(args, GROUNDTRUTH_FLAGS)}
    config = (GroundTruthConfig.load(args.config, overrides) if args.config
              else GroundTruthConfig.from_dict({}, overrides))
    if args.more or args.scheduler or args.chunk_scans:
        return _matrix(args, config)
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


def _matrix(args: argparse.Namespace, config: object) -> int:
    """Several sequences (or one, with --scheduler/--chunk-scans) on Dask: one task per sequence."""
    from tqdm import tqdm

    from lidarbench.pipeline.benchmark.cluster import dask_client
    from lidarbench.pipeline.benchmark.groundtruth import run_groundtruth_matrix
    from lidarbench.pipeline.errors import LidarbenchError

    bags = [args.bag, *args.more]
    missing = [str(b) for b in bags if not b.exists()]
    if missing:
        return fail(f"no such bag: {', '.join(missing)}")
    if args.chunk_scans < 0:
        return fail(f"--chunk-scans must be >= 0, got {args.chunk_scans}")
    bar = tqdm(total=len(bags), desc="sequences", unit="seq")

    def done(outcome: object) -> None:
        bar.update(1)
        bar.set_postfix_str(f"{outcome.bag}: {outcome.status}")  # type: ignore[attr-defined]

    try:
        with dask_client(args.scheduler, args.workers) as client:
            outcomes = run_groundtruth_matrix(client, bags, args.out, config, args.chunk_scans, on_done=done)
    except LidarbenchError as exc:
        return fail(str(exc))
    finally:
        bar.close()
    if args.json:
        print_json([o.__dict__ for o in outcomes])
        return 0 if all(o.status == "ok" for o in outcomes) else 1
    for o in outcomes:
        line = f"{o.bag}: {o.status}"
        if o.summary:
            line += f", {o.summary['poses']} poses in {o.summary['ndt_chunks']} NDT chunk(s) -> {o.out}"
        print(line + (f": {o.error}" if o.error else ""))
    return 0 if all(o.status == "ok" for o in outcomes) else 1
