"""Bench: the ground truth's NDT stage on the prior map a `lidarbench groundtruth` run wrote, deskewed two ways —
the rotation within each sweep from the poses (constant velocity, `deskew.imu ""`) and from a gyro (the default,
the Avia's) — scored against the twin's exact truth as the report scores it (translation / rotation RMSE after
an SE(3) fit), with CPU ms per scan as a ratio to the first variant. The map is the same for all, so the figures
isolate the deskew.

    .venv/bin/python bench/groundtruth_deskew.py GT_DIR BAG [GT_DIR BAG ...] [--imus ",Avia,OS0"]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

warnings.filterwarnings("ignore", message=".*TBB threading layer.*")


def _stage(bag_path: Path, gt_dir: Path, imus: list[str]) -> list[dict[str, object]]:
    import numpy as np
    from lidarbench.pipeline.bags.reader import open_bag
    from lidarbench.pipeline.geometry import invert, pose_matrix
    from lidarbench.pipeline.mapping.groundtruth import DeskewConfig, GroundTruthConfig, gyro_for
    from lidarbench.pipeline.mapping.report import compare
    from lidarbench.pipeline.mapping.write import poses_trajectory
    from lidarbench.pipeline.ndt import NdtMap, localize_sequence
    from lidarbench.pipeline.ndt.sources import bag_scans
    from lidarbench.pipeline.pointcloud import read_points
    from lidarbench.pipeline.progress import silent
    from lidarbench.pipeline.trajectory import read_trajectory
    from lidarbench.pipeline.twin.config import files_beside

    meta = json.loads((gt_dir / "map" / "map.json").read_text())
    extrinsics = {k: np.array(v) for k, v in meta["extrinsics"].items()}
    spin = next(iter(extrinsics))
    still = [tuple(p) for p in meta["still_periods"]]
    odometry = read_trajectory(gt_dir / "map" / "odometry.tum", "tum").trajectory
    initial = pose_matrix(odometry.positions[0], odometry.quaternions[0]) @ extrinsics[spin]
    truth = read_trajectory(files_beside(bag_path)["trajectory"], "tum").trajectory
    config = GroundTruthConfig().ndt
    ndt_map = NdtMap.build(read_points(gt_dir / "map" / "map.pcd"), config)
    rows = []
    with open_bag(bag_path) as bag:
        scans = list(bag_scans(bag, spin))
        for imu in imus:
            gyro = gyro_for(bag, extrinsics, spin, still, DeskewConfig(imu=imu), silent())  # type: ignore[arg-type]
            start = time.process_time()
            loc = localize_sequence(ndt_map, scans, initial, config, gyro=gyro)
            cpu = (time.process_time() - start) / len(scans)
            ape, _ = compare(truth, poses_trajectory(loc.stamps, loc.poses @ invert(extrinsics[spin]), "ndt"))
            rows.append({"imu": imu or "(poses)", "trajectory_mm": 1000 * ape["translation_rmse_m"],
                         "rotation_deg": ape["rotation_rmse_deg"], "poor": int(loc.poor.sum()), "cpu_ms": 1000 * cpu})
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", help="GT_DIR BAG pairs")
    ap.add_argument("--imus", default=",Avia", help="deskew.imu values, ',' separated ('' = from the poses)")
    args = ap.parse_args()
    if len(args.runs) % 2:
        raise SystemExit("give GT_DIR BAG pairs")
    imus = args.imus.split(",")
    print("| run | deskew rotation from | trajectory mm | rotation deg | poor | CPU ms/scan (ratio) |")
    print("|---|---|---|---|---|---|")
    for gt_dir, bag in zip(args.runs[::2], args.runs[1::2], strict=True):
        rows = _stage(Path(bag), Path(gt_dir), imus)
        for r in rows:
            print(f"| {Path(gt_dir).name} | {r['imu']} | {r['trajectory_mm']:.2f} | {r['rotation_deg']:.3f} | "
                  f"{r['poor']} | {r['cpu_ms']:.0f} ({float(r['cpu_ms']) / float(rows[0]['cpu_ms']):.2f}) |",
                  flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
