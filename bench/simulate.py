"""Digital-twin speed: rays/s and seconds per simulated second, against the bounds on this machine.

References measured in the same script, on the same scene:
  * raycast bound: open3d RaycastingScene.cast_rays alone on the same number of rays (Ouster-sized
    batches of 262k rays) — what the twin would take if ray casting were all it did;
  * write bound: writing the same number of bytes as the bag to the same disk with numpy.tofile.
The twin's time over (raycast bound + write bound) is the overhead of everything else (patterns, poses,
noise, encoding, serialisation). Medians over --runs; CPU time is printed because the machine is shared.

    .venv/bin/python bench/simulate.py                       # 20 s, all lidars at 2048x10, IMUs, MOCAP
    .venv/bin/python bench/simulate.py --duration 5 --resolution 1024x10 --runs 3
    .venv/bin/python bench/simulate.py --duration 2 --resolution 512x10 --sensors OS0,Avia --realism ideal,real
      (each preset's figures, then the realistic preset's wall and CPU time as a ratio to the ideal one's)
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from lidarbench.pipeline.twin import LIDAR_KEYS, SceneConfig, SimConfig, simulate  # noqa: E402
from lidarbench.pipeline.twin.lidar import Caster  # noqa: E402
from lidarbench.pipeline.twin.scenes import build_scene  # noqa: E402


def raycast_bound(config: SimConfig, repeats: int = 3) -> tuple[float, float]:
    """(rays per wall second, rays per CPU second) of open3d cast_rays alone, from inside the scene, in
    batches like an OS0 frame. CPU time is the steadier figure on a shared machine."""
    scene = build_scene(config.scene)
    caster = Caster(scene)
    rng = np.random.default_rng(0)
    batch = 262_144
    d = rng.normal(size=(batch, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    origin = np.tile(np.r_[scene.path[0], 1.1], (batch, 1))
    walls, cpus = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(20):
            caster.cast(origin, d)
        walls.append(20 * batch / (time.perf_counter() - t0))
        cpus.append(20 * batch / (time.process_time() - c0))
    return statistics.median(walls), statistics.median(cpus)


def write_bound(directory: Path, nbytes: int) -> float:
    """bytes/s of writing (and fsync-free closing) a file of nbytes in 16 MB blocks."""
    block = np.random.default_rng(0).integers(0, 255, 16 << 20, dtype=np.uint8)
    path = directory / "write_bound.bin"
    t0 = time.perf_counter()
    with open(path, "wb") as f:
        for _ in range(max(1, nbytes // block.size)):
            block.tofile(f)
    elapsed = time.perf_counter() - t0
    path.unlink()
    return max(1, nbytes // block.size) * block.size / elapsed


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default="indoor_lab")
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--resolution", default="2048x10")
    ap.add_argument("--sensors", default=",".join(LIDAR_KEYS))
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--dir", type=Path, default=None, help="scratch directory (default: system temp)")
    ap.add_argument("--realism", default="ideal", help="preset(s), comma-separated: ideal, real or ideal,real")
    args = ap.parse_args()
    medians = {}
    for realism in args.realism.split(","):
        config = SimConfig(
            scene=SceneConfig(args.scene), duration_s=args.duration, resolution=args.resolution,
            sensors=tuple(args.sensors.split(",")), realism=realism,
        )  # fmt: skip
        print(f"--- realism {realism}")
        medians[realism] = bench(config, args)
    if len(medians) == 2:
        (a, (wa, ca)), (b, (wb, cb)) = medians.items()
        print(f"\nratio {b} / {a}: wall {wb / wa:.2f}x, CPU {cb / ca:.2f}x (medians of {args.runs})")
    return 0


def bench(config: SimConfig, args: argparse.Namespace) -> tuple[float, float]:
    """Run the twin args.runs times beside the raycast reference; print the figures; (median wall, median CPU)."""
    walls, cpus, results, bounds = [], [], [], []
    for i in range(args.runs):
        bounds.append(raycast_bound(config))  # measured beside each run: the machine's load drifts
        scratch = Path(tempfile.mkdtemp(dir=args.dir))
        t0, c0 = time.perf_counter(), time.process_time()
        res = simulate(config, scratch)
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
        size = res.bag.stat().st_size
        results.append((res, size))
        shutil.rmtree(scratch)
        print(f"run {i + 1}: {walls[-1]:.1f} s wall, {cpus[-1]:.1f} s CPU, {res.rays:,} rays, {size / 1e9:.2f} GB bag")
    res, size = results[0]
    wall, cpu = statistics.median(walls), statistics.median(cpus)
    cast_wall = statistics.median(b[0] for b in bounds)
    cast_cpu = statistics.median(b[1] for b in bounds)
    scratch = Path(tempfile.mkdtemp(dir=args.dir))
    write_rate = write_bound(scratch, size)
    shutil.rmtree(scratch)
    bound = res.rays / cast_wall + size / write_rate
    stages = {k: statistics.median(r.timings.get(k, 0.0) for r, _ in results) for k in res.timings}
    print(f"\nscenario: {args.scene}, {args.duration:g} s, sensors {args.sensors}, Ouster {args.resolution}")
    print(f"twin:            {wall:8.1f} s wall (median of {args.runs}), {cpu:.1f} s CPU")
    print(f"  rays/s:        {res.rays / wall / 1e6:8.2f} M  ({res.rays:,} rays)")
    print(f"  s per sim s:   {wall / args.duration:8.2f}   (CPU {cpu / args.duration:.2f})")
    print(f"  bag:           {size / 1e9:8.2f} GB, {size / wall / 1e6:.0f} MB/s")
    print("  stages (median s): " + ", ".join(f"{k} {v:.1f}" for k, v in stages.items()))
    print(f"reference raycast alone: {cast_wall / 1e6:.2f} M rays/s wall -> {res.rays / cast_wall:.1f} s; "
          f"{cast_cpu / 1e6:.2f} M rays per CPU s -> {res.rays / cast_cpu:.1f} CPU s")  # fmt: skip
    print(f"reference disk write:    {write_rate / 1e6:.0f} MB/s -> {size / write_rate:.1f} s")
    print(f"ratio twin / (raycast + write bound), wall: {wall / bound:.2f}x")
    print(f"ratio twin CPU / raycast CPU:               {cpu / (res.rays / cast_cpu):.2f}x")
    if args.duration == 20 and args.resolution == "2048x10":
        verdict = "met" if wall <= 120 else "NOT met"
        print(f"target: 20 s, all five lidars at full resolution, in <= 120 s wall -> {verdict}")
    return wall, cpu


if __name__ == "__main__":
    sys.exit(main())
