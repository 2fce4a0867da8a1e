"""Score finished `lidarbench groundtruth` runs on twins again without rerunning the pipeline: the trajectory both
ways the report can align it with the truth (the evo-style position-only SE(3) fit, and the one world <- map
transform from whole poses that the report uses, pipeline.mapping.report.map_to_world), and with `--map` the map
as the report scores it now (distance to the true surface, swaying plants included, and completeness).

    .venv/bin/python bench/groundtruth_rescore.py [--map] GT_DIR BAG [GT_DIR BAG ...]
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def _map_row(gt: Path, bag: Path, truth: object) -> str:
    """| run | map mean mm | p95 mm | share on plants | static-only mean mm | all-to-mesh mean mm | completeness
    (all / static / plants) |"""
    import numpy as np
    from lidarbench.pipeline.mapping.report import map_surface_error
    from lidarbench.pipeline.mapping.twin_checks import map_completeness, observed_surface, sim_plants
    from lidarbench.pipeline.pointcloud import read_points
    from lidarbench.pipeline.twin.config import files_beside

    report = json.loads((gt / "report.json").read_text())
    to_world = np.array(report["truth"]["map_to_world"])
    points = read_points(gt / "map" / "map.ply")
    sensors = list(json.loads((gt / "map" / "map.json").read_text())["extrinsics"])
    plants, mesh = sim_plants(bag), files_beside(bag)["mesh"]
    s = map_surface_error(points, to_world, mesh, plants)
    world = points @ to_world[:3, :3].T + to_world[:3, 3]
    c = map_completeness(world, observed_surface(bag, mesh, truth, sensors, plants=plants), truth.positions)  # type: ignore[attr-defined]
    static, mesh_all = s.get("static_only", s), s.get("all_to_mesh", s)
    split = f"{c.get('completeness_static', c['completeness']):.3f} / {c.get('completeness_plants', float('nan')):.3f}"
    return (f"| {gt.name} | {1000 * s['mean_m']:.2f} | {1000 * s['p95_m']:.1f} | {s.get('on_plants_share', 0.0):.4f} "
            f"| {1000 * static['mean_m']:.2f} | {1000 * mesh_all['mean_m']:.2f} | {c['completeness']:.3f} / "
            f"{split} |")


def main() -> int:
    from lidarbench.pipeline.mapping.report import compare, map_to_world
    from lidarbench.pipeline.trajectory import read_trajectory
    from lidarbench.pipeline.twin.config import files_beside

    args = sys.argv[1:]
    with_map = "--map" in args
    runs = [a for a in args if a != "--map"]
    if not runs or len(runs) % 2:
        raise SystemExit(__doc__)
    print("| run | SE(3) fit: trajectory mm | rotation deg | whole poses: trajectory mm | rotation deg |")
    print("|---|---|---|---|---|")
    maps = []
    for gt, bag in zip(runs[::2], runs[1::2], strict=True):
        truth = read_trajectory(files_beside(Path(bag))["trajectory"], "tum").trajectory
        est = read_trajectory(Path(gt) / "groundtruth.tum", "tum").trajectory
        a, b = compare(truth, est)[0], compare(truth, est, map_to_world(truth, est))[0]
        print(f"| {Path(gt).name} | {1000 * a['translation_rmse_m']:.2f} | {a['rotation_rmse_deg']:.3f} | "
              f"{1000 * b['translation_rmse_m']:.2f} | {b['rotation_rmse_deg']:.3f} |")
        if with_map:
            maps.append(_map_row(Path(gt), Path(bag), truth))
    if maps:
        print("\n| run | map mean mm (mesh + plants) | p95 mm | share on plants | static-only mean mm "
              "| all points to mesh, mean mm | completeness all / static / plants |")
        print("|---|---|---|---|---|---|---|")
        print("\n".join(maps))
    return 0


if __name__ == "__main__":
    sys.exit(main())
