"""Bench: how long `lidarbench localize` takes to reach its first scan on a warm machine (numba kernels cached by
`python -m lidarbench.pipeline.ndt.warm`, which `make` runs): whole CLI processes on one OS0-128-like scan of a
furnished room (tests/ndt_rooms.py) against its map, and on two scans, so the first-scan time splits into the
start-up (imports, map read, NDT cells) and the registration itself; `python -m lidarbench --help` is the
reference start-up in the same run. Medians over repeats; the goal is <= 2 s.

    .venv/bin/python bench/localize_first_scan.py [--repeats 5] [--map MAP.pcd]   (--map: time that map's cells)
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # the furnished-room cases are a test helper
OUT = ROOT / "bench" / "out" / "localize_first_scan"


def _write_case(map_path: Path | None) -> tuple[Path, Path]:
    from lidarbench.pipeline.pointcloud import write_points
    from lidarbench.pipeline.trajectory import Trajectory, write_tum
    from ndt_rooms import room_case
    from scipy.spatial.transform import Rotation

    case = room_case(seed=41, scans=2)
    scans = OUT / "scans"
    for n in (1, 2):
        folder = scans / str(n)
        folder.mkdir(parents=True, exist_ok=True)
        for k in range(n):
            write_points(folder / f"{k:04d}.pcd", case.scans[k])
        guesses = np.stack(case.initials[:n])  # one guess per scan
        write_tum(folder.with_suffix(".tum"), Trajectory(np.arange(float(n)), guesses[:, :3, 3],
                                                         Rotation.from_matrix(guesses[:, :3, :3]).as_quat()))
    target = map_path or OUT / "map.pcd"
    if map_path is None:
        write_points(target, case.map_points)
    return target, scans


def _timed(cmd: list[str]) -> float:
    start = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True)
    return time.perf_counter() - start


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--map", type=Path)
    args = ap.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    map_path, scans = _write_case(args.map)
    cli = [sys.executable, "-m", "lidarbench"]
    runs: dict[str, list[float]] = {"start-up (--help)": [], "1 scan": [], "2 scans": []}
    for _ in range(args.repeats):  # interleaved: every variant sees the same mix of load
        runs["start-up (--help)"].append(_timed([*cli, "--help"]))
        for n in (1, 2):
            folder = scans / str(n)
            runs[f"{n} scan" + ("s" if n > 1 else "")].append(_timed(
                [*cli, "localize", "--map", str(map_path), "--scans", str(folder), "--init",
                 str(folder.with_suffix(".tum")), "--out", str(OUT / f"out_{n}.tum")]))
    med = {k: statistics.median(v) for k, v in runs.items()}
    for name, values in runs.items():
        print(f"{name:20s} median {med[name]:.2f} s  (runs: {', '.join(f'{v:.2f}' for v in values)})")
    per_scan = med["2 scans"] - med["1 scan"]
    print(f"first scan reached in {med['1 scan']:.2f} s (goal <= 2 s): start-up and map {med['1 scan'] - per_scan:.2f}"
          f" s, a scan {per_scan:.2f} s; {med['1 scan'] / med['start-up (--help)']:.1f}x the bare CLI start-up")
    return 0


if __name__ == "__main__":
    sys.exit(main())
