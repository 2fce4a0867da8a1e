"""Scale-out of `lidarbench benchmark` on Dask: the same matrix (2 twin sequences x 2 KISS-ICP settings on the
OS0) on a local loopback cluster of 1 and of 2 workers, wall times and their ratio; the per-task overhead of a
Dask task next to a local worker process (what `serve` starts per job without --scheduler); and a projection
of the full benchmark (18 sequences x 5 lidars x 8 pipelines) on a 10-node cluster, simulated from the measured
per-cell times and the manifest's sequence durations.

    .venv/bin/python bench/benchmark_scaling.py                 # 4 s twins, 2 runs per cluster size
    .venv/bin/python bench/benchmark_scaling.py --duration 8 --runs 3

Medians over --runs; the machine has 2 cores shared with other work, so the 2-worker ratio is bounded by
what the other processes leave free (printed: load average before each run)."""

from __future__ import annotations

import argparse
import heapq
import multiprocessing
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from lidarbench.pipeline.baselines.registry import load_registry  # noqa: E402
from lidarbench.pipeline.benchmark.cluster import dask_client, run_matrix  # noqa: E402
from lidarbench.pipeline.benchmark.matrix import BenchmarkConfig, Located, expand  # noqa: E402
from lidarbench.pipeline.benchmark.results import ResultsDir  # noqa: E402
from lidarbench.pipeline.manifest import load_manifest  # noqa: E402

CONFIG = """sequences: [TwinA, TwinB]
sensors: [OS0]
pipelines:
  - {name: kiss-icp-py, label: kiss, sweep: {voxel_size: [0.5, 1.0]}}
"""


def make_twins(root: Path, duration: float) -> None:
    from lidarbench.pipeline.twin import MotionConfig, SceneConfig, SimConfig, simulate

    for name, seed in (("TwinA", 1), ("TwinB", 2)):
        cfg = SimConfig(scene=SceneConfig("corridor", seed=seed), seed=seed, duration_s=duration, sensors=("OS0",),
                        resolution="512x10", motion=MotionConfig(initial_still_s=0.5, ramp_s=0.5), imus=False,
                        ouster_images=False, mocap=False)
        simulate(cfg, root / "sequences" / name)


def run_once(data: Path, out: Path, workers: int) -> tuple[float, float, list[dict[str, str]]]:
    """(cluster start-up s, matrix wall s, rows) for one fresh run."""
    config = BenchmarkConfig.parse(CONFIG, "bench.yaml")
    located = Located(tuple(s.key for s in load_manifest().sensors if s.is_lidar), data)
    cells = expand(config, located, load_registry().info)
    t0 = time.perf_counter()
    with dask_client(None, workers) as client:
        client.wait_for_workers(workers)
        t1 = time.perf_counter()
        report = run_matrix(client, config, cells, ResultsDir(out), force=True)
        t2 = time.perf_counter()
    return t1 - t0, t2 - t1, report.rows


def _noop() -> int:
    return 0


def dask_task_overhead(n: int = 40) -> float:
    """Median round trip (s) of a no-op task on a 1-worker local cluster: submit, run, result."""
    with dask_client(None, 1) as client:
        client.wait_for_workers(1)
        client.submit(_noop, pure=False).result()  # warm
        times = []
        for _ in range(n):
            t = time.perf_counter()
            client.submit(_noop, pure=False).result()
            times.append(time.perf_counter() - t)
    return statistics.median(times)


def local_process_overhead(n: int = 5) -> float:
    """Median (s) to start a "spawn" process running a no-op and reap it, as serve's LocalExecutor does per job."""
    times = []
    for _ in range(n):
        t = time.perf_counter()
        p = multiprocessing.get_context("spawn").Process(target=_noop)
        p.start()
        p.join()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def project(cell_s_per_data_s: float, overhead_s: float, nodes: int, slots: int) -> tuple[float, float, int]:
    """(makespan h, serial h, cells) of 18 sequences x 5 lidars x 8 pipelines, longest cell first on
    `nodes` x `slots` (greedy list scheduling, what the scheduler does with equal-priority tasks)."""
    manifest = load_manifest()
    durations = [s.duration_s for s in manifest.sequences]
    cells = [d * cell_s_per_data_s + overhead_s for d in durations for _lidar in range(5) for _pipe in range(8)]
    free = [0.0] * (nodes * slots)
    heapq.heapify(free)
    for c in sorted(cells, reverse=True):
        heapq.heappush(free, heapq.heappop(free) + c)
    return max(free) / 3600, sum(cells) / 3600, len(cells)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=4.0, help="seconds of each twin sequence (default 4)")
    ap.add_argument("--runs", type=int, default=2, help="runs per cluster size (default 2)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="lidarbench-scaling-") as tmp:
        data = Path(tmp) / "data"
        make_twins(data, args.duration)
        walls: dict[int, list[float]] = {1: [], 2: []}
        starts: list[float] = []
        cells: list[dict[str, str]] = []
        for run in range(args.runs):
            for workers in (1, 2):
                load = os.getloadavg()[0]
                start, wall, rows = run_once(data, Path(tmp) / f"out{workers}-{run}", workers)
                walls[workers].append(wall)
                starts.append(start)
                cells += rows
                print(f"run {run + 1}, {workers} worker(s): matrix {wall:.1f} s (cluster up in {start:.1f} s, "
                      f"load {load:.1f}), statuses {sorted({r['status'] for r in rows})}", flush=True)
    one, two = statistics.median(walls[1]), statistics.median(walls[2])
    print(f"\nmatrix of 4 cells ({args.duration:g} s twins): 1 worker {one:.1f} s, 2 workers {two:.1f} s, "
          f"speed-up {one / two:.2f}x (ideal 2.00x); local cluster start-up median {statistics.median(starts):.1f} s")
    ok = [r for r in cells if r["status"] == "ok"]
    per_cell = statistics.median(float(r["wall_s"]) for r in ok)
    # seconds of processing per second of data (10 Hz scans over the pose rate), and the fixed start-up
    rate = statistics.median(10.0 / float(r["pose_rate_hz"]) for r in ok)
    startup = statistics.median(float(r["wall_s"]) - args.duration * rate for r in ok)
    dask_s, local_s = dask_task_overhead(), local_process_overhead()
    print(f"per-task overhead: Dask task round trip {1000 * dask_s:.1f} ms vs a local spawned worker process "
          f"{1000 * local_s:.0f} ms (ratio {local_s / dask_s:.0f}x); a cell itself takes {per_cell:.1f} s median")
    print(f"cell model: {rate:.2f} s of processing per s of data + {startup:.1f} s start-up per cell")
    for label, factor in (("as measured (kiss-icp-py)", 1.0), ("pipelines 4.7x slower (LIO-SAM-like)", 4.7)):
        span, serial, n = project(rate * factor, startup + dask_s, nodes=10, slots=1)
        print(f"projection, {label}: {n} cells, {serial:.1f} h on one such node, {span:.1f} h on 10 nodes "
              f"({serial / span:.1f}x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
