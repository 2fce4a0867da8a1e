"""What numpy's transparent-huge-page advice costs on this machine: the dense map's voxel accumulator
(pipeline.mapping.voxel_hash.VoxelHash, 2 cm voxels) filled with 9 M points of a 60 x 60 m noisy floor in scan-sized
batches, in fresh processes with NUMPY_MADVISE_HUGEPAGE=1 (numpy's default on Linux) and =0 (lidarbench's
default, lidarbench/__init__.py), alternating; prints each run's wall, user and system seconds, the medians and
the ratio.

    .venv/bin/python bench/numpy_hugepages.py [--repeats 3] [--points 9000000]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time

CHILD = """
import json, sys, time
import numpy as np
from lidarbench.pipeline.mapping.voxel_hash import VoxelHash
n = int(sys.argv[1])
rng = np.random.default_rng(0)
x, y, z = rng.uniform(0, 60, n), rng.uniform(0, 60, n), rng.normal(0, 0.02, n)
table = VoxelHash(0.02)
start = time.perf_counter()
for s in range(0, n, 131072):
    k = min(131072, n - s)
    table.add((x[s:s + k], y[s:s + k], z[s:s + k]), np.ones(k, bool), np.zeros(k, np.int64), np.eye(3)[None],
              np.zeros((1, 3)))
means, _ = table.means()
print(json.dumps({"fill_s": time.perf_counter() - start, "voxels": len(means)}))
"""


def _child(huge: bool, points: int) -> dict[str, float]:
    env = {**os.environ, "NUMPY_MADVISE_HUGEPAGE": "1" if huge else "0"}
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", CHILD, str(points)], env=env, check=True, capture_output=True,
                         text=True).stdout  # fmt: skip
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    row = json.loads(out.strip().splitlines()[-1])
    used = {"user_s": after.ru_utime - before.ru_utime, "sys_s": after.ru_stime - before.ru_stime}
    return {**row, "wall_s": wall, **used}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--points", type=int, default=9_000_000)
    args = parser.parse_args()
    runs: dict[bool, list[dict[str, float]]] = {True: [], False: []}
    for _ in range(args.repeats):
        for huge in (True, False):
            row = _child(huge, args.points)
            runs[huge].append(row)
            print(f"huge pages {'on ' if huge else 'off'}: " + ", ".join(f"{k} {v:.2f}" for k, v in row.items()))
    for key in ("fill_s", "wall_s", "sys_s"):
        on, off = (statistics.median(r[key] for r in runs[h]) for h in (True, False))
        print(f"median {key}: on {on:.2f}, off {off:.2f}, off/on {off / on:.2f}")


if __name__ == "__main__":
    main()
