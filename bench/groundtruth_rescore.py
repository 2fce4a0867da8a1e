"""Score finished `lidarbench groundtruth` runs on twins both ways the report can align the trajectory with the
truth: the evo-style position-only SE(3) fit, and the one world <- map transform from whole poses that the report
uses (pipeline.mapping.report.map_to_world; also what the map is scored with).

    .venv/bin/python bench/groundtruth_rescore.py GT_DIR BAG [GT_DIR BAG ...]
"""

from __future__ import annotations

import sys
from pathlib import Path


def main() -> int:
    from lidarbench.pipeline.mapping.report import compare, map_to_world
    from lidarbench.pipeline.trajectory import read_trajectory
    from lidarbench.pipeline.twin.config import files_beside

    runs = sys.argv[1:]
    if not runs or len(runs) % 2:
        raise SystemExit(__doc__)
    print("| run | SE(3) fit: trajectory mm | rotation deg | whole poses: trajectory mm | rotation deg |")
    print("|---|---|---|---|---|")
    for gt, bag in zip(runs[::2], runs[1::2], strict=True):
        truth = read_trajectory(files_beside(Path(bag))["trajectory"], "tum").trajectory
        est = read_trajectory(Path(gt) / "groundtruth.tum", "tum").trajectory
        a, b = compare(truth, est)[0], compare(truth, est, map_to_world(truth, est))[0]
        print(f"| {Path(gt).name} | {1000 * a['translation_rmse_m']:.2f} | {a['rotation_rmse_deg']:.3f} | "
              f"{1000 * b['translation_rmse_m']:.2f} | {b['rotation_rmse_deg']:.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
