"""Bench: our NDT vs PCL 1.13 pcl::NormalDistributionsTransform vs small_gicp GICP.

Same map, same scans (OS0-128 pattern, 2048 x 128 rays), same initial guesses, known true poses.
PCL gets the scans already voxel-filtered with our filter (its time excludes the filter); ours is
timed from the raw scan (filter included); GICP is timed with its own preprocessing of the raw scan
(downsampling, kd-tree, covariances), against a target preprocessed once.

    .venv/bin/python bench/ndt_vs_pcl/run.py [--source synthetic|rooms|indoor_lab|corridor|forest] [--scans 20]

Prints per-method median time per scan, rate, translation/rotation error (median, RMSE, max) and
the ratios ours/PCL and ours/GICP; writes bench/out/ndt_vs_pcl/<source>_<offset>m_<angle>deg/results.json.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import subprocess
import sys
import time
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))  # the synthetic NDT scene is a test helper
warnings.filterwarnings("ignore", message=".*TBB threading layer.*")

from lidarbench.pipeline.ndt import NdtConfig, NdtMap, NeighborSearch, preprocess_scan, register  # noqa: E402
from lidarbench.pipeline.pointcloud import write_points  # noqa: E402
from ndt_synthetic import LidarPattern, SyntheticScene, default_viewpoints, trajectory  # noqa: E402

BUILD = ROOT / "bench" / "build" / "ndt_vs_pcl"
SRC = Path(__file__).resolve().parent


def build_pcl_program() -> Path:
    if shutil.which("cmake") is None:
        raise SystemExit("cmake not found (apt-get install cmake g++ libpcl-dev)")
    BUILD.mkdir(parents=True, exist_ok=True)
    subprocess.run(["cmake", "-S", str(SRC), "-B", str(BUILD), "-DCMAKE_BUILD_TYPE=Release"], check=True,
                   stdout=subprocess.DEVNULL)
    subprocess.run(["cmake", "--build", str(BUILD), "-j2"], check=True, stdout=subprocess.DEVNULL)
    return BUILD / "pcl_ndt"


def perturb(pose: np.ndarray, metres: float, degrees: float, rng: np.random.Generator) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    t, axis = rng.normal(size=3), rng.normal(size=3)
    out = pose.copy()
    out[:3, 3] += metres * t / np.linalg.norm(t)
    out[:3, :3] = Rotation.from_rotvec(math.radians(degrees) * axis / np.linalg.norm(axis)).as_matrix() @ pose[:3, :3]
    return out


def synthetic_data(n: int, rng: np.random.Generator) -> tuple[np.ndarray, list[np.ndarray], np.ndarray]:
    scene = SyntheticScene()
    map_points = scene.map_points(default_viewpoints(), LidarPattern(), voxel=0.05)
    _, poses = trajectory(n, rate_hz=2.0)  # 0.5 m apart: scans all over the room and corridor
    scans = [scene.scan(p, LidarPattern(), range_noise=0.01, rng=rng) for p in poses]
    return map_points, scans, poses


def twin_data(name: str, n: int, rng: np.random.Generator) -> tuple[np.ndarray, list[np.ndarray], np.ndarray]:
    """A digital-twin scene and platform motion (pipeline.twin); scans ray-cast at the OS0 truth
    poses without intra-sweep motion, so the bench measures registration, not deskewing."""
    import open3d as o3d
    from lidarbench.pipeline.twin import SceneConfig, SimConfig
    from lidarbench.pipeline.twin.simulate import rebuild

    config = SimConfig(scene=SceneConfig(name=name, seed=1), duration_s=60.0, sensors=("OS0",), seed=1)
    scene, motion, mounts = rebuild(config)
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(scene.vertices),
                                     o3d.utility.Vector3iVector(scene.triangles.astype(np.int32)))
    caster = SyntheticScene(mesh)

    def os0_poses(times: np.ndarray) -> np.ndarray:
        rot, pos = motion.poses(times)
        base = np.tile(np.eye(4), (len(times), 1, 1))
        base[:, :3, :3], base[:, :3, 3] = rot, pos
        return base @ mounts["OS0"].matrix

    pattern = LidarPattern(max_range=50.0)
    map_points = caster.map_points(list(os0_poses(np.arange(0.0, 60.0, 2.0))), pattern, voxel=0.05)
    poses = os0_poses(np.linspace(8.0, 58.0, n))
    scans = [caster.scan(p, pattern, range_noise=0.02, rng=rng) for p in poses]
    return map_points, scans, poses


def rooms_data(n: int, seed: int) -> tuple[np.ndarray, list[np.ndarray], np.ndarray]:
    """The furnished-room cases of tests/ndt_rooms.py (OS0-128-like scans with 1.5 cm noise, the issue's kind)."""
    from ndt_rooms import room_case

    case = room_case(seed=seed, scans=n)
    return case.map_points, case.scans, np.stack(case.truths)


def pose_errors(est: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    et = np.linalg.norm(est[:, :3, 3] - truth[:, :3, 3], axis=1)
    rel = np.einsum("nji,njk->nik", est[:, :3, :3], truth[:, :3, :3])
    er = np.degrees(np.arccos(np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    return et, er


def run_pcl(exe: Path, work: Path, map_pcd: Path, scan_pcds: list[Path], guesses: np.ndarray, cfg: NdtConfig,
            trans_eps: float, rot_eps: float, repeats: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    jobs = work / "jobs.txt"
    jobs.write_text("".join(f"{p} " + " ".join(f"{v:.12g}" for v in g.ravel()) + "\n"
                            for p, g in zip(scan_pcds, guesses, strict=True)))
    times, cpus, poses, iters = [], [], None, None
    for r in range(repeats):
        out = work / f"pcl_eps{trans_eps:g}_{r}.csv"
        subprocess.run([str(exe), str(map_pcd), str(jobs), str(out), str(cfg.resolution), str(cfg.step_size),
                        str(cfg.max_iterations), repr(trans_eps), repr(rot_eps), str(cfg.outlier_ratio)],
                       check=True, stderr=subprocess.DEVNULL)
        table = np.genfromtxt(out, delimiter=",", names=True)
        times.append(table["seconds"])
        cpus.append(table["cpu_seconds"])
        poses = np.stack([table[f"m{i // 4}{i % 4}"] for i in range(16)], axis=1).reshape(-1, 4, 4)
        iters = table["iterations"]
    return np.median(times, axis=0), np.median(cpus, axis=0), poses, iters


def run_ours(ndt_map: NdtMap, scans: list[np.ndarray], guesses: np.ndarray, cfg: NdtConfig, repeats: int,
             threads: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    import numba

    numba.set_num_threads(threads)
    register(ndt_map, scans[0], guesses[0], cfg)  # JIT/cache load outside the timing
    times = np.zeros((repeats, len(scans)))
    cpus = np.zeros((repeats, len(scans)))
    poses, iters = [], []
    for r in range(repeats):
        for k, (scan, guess) in enumerate(zip(scans, guesses, strict=True)):
            start, cpu = time.perf_counter(), time.process_time()
            res = register(ndt_map, scan, guess, cfg)
            times[r, k], cpus[r, k] = time.perf_counter() - start, time.process_time() - cpu
            if r == 0:
                poses.append(res.transform)
                iters.append(res.iterations)
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    return np.median(times, axis=0), np.median(cpus, axis=0), np.stack(poses), np.asarray(iters)


def run_gicp(map_points: np.ndarray, scans: list[np.ndarray], guesses: np.ndarray, voxel: float, repeats: int,
             threads: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    import small_gicp

    target, tree = small_gicp.preprocess_points(map_points, downsampling_resolution=0.1, num_threads=threads)
    times = np.zeros((repeats, len(scans)))
    cpus = np.zeros((repeats, len(scans)))
    poses, iters = [], []
    for r in range(repeats):
        for k, (scan, guess) in enumerate(zip(scans, guesses, strict=True)):
            start, cpu = time.perf_counter(), time.process_time()
            source, _ = small_gicp.preprocess_points(scan, downsampling_resolution=voxel, num_threads=threads)
            res = small_gicp.align(target, source, tree, init_T_target_source=guess, registration_type="GICP",
                                   max_correspondence_distance=1.0, num_threads=threads, max_iterations=35,
                                   rotation_epsilon=1e-4, translation_epsilon=1e-4)
            times[r, k], cpus[r, k] = time.perf_counter() - start, time.process_time() - cpu
            if r == 0:
                poses.append(res.T_target_source)
                iters.append(res.iterations)
    return np.median(times, axis=0), np.median(cpus, axis=0), np.stack(poses), np.asarray(iters)


def summary(name: str, secs: np.ndarray, cpu: np.ndarray, est: np.ndarray, truth: np.ndarray,
            iters: np.ndarray) -> dict:
    et, er = pose_errors(est, truth)
    return {"method": name, "median_ms": float(np.median(secs) * 1e3), "hz": float(1.0 / np.median(secs)),
            "cpu_median_ms": float(np.median(cpu) * 1e3),
            "t_median_mm": float(np.median(et) * 1e3), "t_rmse_mm": float(np.sqrt(np.mean(et**2)) * 1e3),
            "t_max_mm": float(et.max() * 1e3), "r_median_deg": float(np.median(er)),
            "r_rmse_deg": float(np.sqrt(np.mean(er**2))), "r_max_deg": float(er.max()),
            "iterations_median": float(np.median(iters)), "per_scan_ms": (secs * 1e3).round(3).tolist()}


def print_table(rows: list[dict]) -> None:
    cols = [("ms/scan", "median_ms", 8, 1), ("Hz", "hz", 6, 1), ("cpu ms", "cpu_median_ms", 8, 1),
            ("t med mm", "t_median_mm", 9, 2), ("t rmse mm", "t_rmse_mm", 10, 2), ("t max mm", "t_max_mm", 9, 1),
            ("r rmse deg", "r_rmse_deg", 11, 3), ("r max deg", "r_max_deg", 10, 3), ("iter", "iterations_median", 5, 0)]
    head = f"{'method':44s}" + "".join(f" {name:>{w}s}" for name, _, w, _ in cols)
    print(head + "\n" + "-" * len(head))
    for r in rows:
        print(f"{r['method']:44s}" + "".join(f" {r[key]:{w}.{d}f}" for _, key, w, d in cols))
    print("(ms/scan: wall time, median over scans of the per-scan median over repeats; cpu ms: the same in"
          " process CPU time, which other load on the machine does not inflate)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--source", default="synthetic",
                    choices=("synthetic", "rooms", "indoor_lab", "corridor", "forest", "hall"))
    ap.add_argument("--scans", type=int, default=20)
    ap.add_argument("--offset", type=float, default=0.2, help="initial translation error (m)")
    ap.add_argument("--angle", type=float, default=2.0, help="initial rotation error (deg)")
    ap.add_argument("--voxel", type=float, default=0.3, help="scan voxel filter (m), all methods")
    ap.add_argument("--resolution", type=float, default=1.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    exe = build_pcl_program()
    work = ROOT / "bench" / "out" / "ndt_vs_pcl" / f"{args.source}_{args.offset:g}m_{args.angle:g}deg"
    (work / "scans").mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(args.seed)
    t0 = time.perf_counter()
    if args.source == "synthetic":
        map_points, scans, truth = synthetic_data(args.scans, rng)
    elif args.source == "rooms":
        map_points, scans, truth = rooms_data(args.scans, 50 + args.seed)
    else:
        map_points, scans, truth = twin_data(args.source, args.scans, rng)
    guesses = np.stack([perturb(p, args.offset, args.angle, rng) for p in truth])
    print(f"data ({args.source}): map {len(map_points)} points, {len(scans)} scans of "
          f"{int(np.median([len(s) for s in scans]))} points (median), guesses {args.offset} m / {args.angle} deg off;"
          f" {time.perf_counter() - t0:.1f} s")

    cfg = NdtConfig(resolution=args.resolution, scan_voxel=args.voxel)
    map_pcd = work / "map.pcd"
    write_points(map_pcd, map_points)
    scan_pcds = []
    for k, scan in enumerate(scans):
        path = work / "scans" / f"{k:04d}.pcd"
        write_points(path, preprocess_scan(scan, cfg))
        scan_pcds.append(path)
    start = time.perf_counter()
    ndt_map = NdtMap.build(map_points, cfg)
    print(f"our map: {len(ndt_map)} cells in {time.perf_counter() - start:.2f} s;"
          f" scans after the {args.voxel} m filter: {int(np.median([len(preprocess_scan(s, cfg)) for s in scans]))}"
          " points (median)")

    import numba

    threads = numba.config.NUMBA_NUM_THREADS
    tol = cfg.translation_tolerance
    default = cfg.neighbor_search
    other = NeighborSearch.DIRECT7 if default is NeighborSearch.RADIUS else NeighborSearch.RADIUS
    methods = {
        f"PCL NDT (eps {tol:g} m, {cfg.rotation_tolerance:g} rad), 1 thread": lambda: run_pcl(
            exe, work, map_pcd, scan_pcds, guesses, cfg, tol**2, math.cos(cfg.rotation_tolerance), 1),
        "PCL NDT (usual eps 0.01), 1 thread": lambda: run_pcl(
            exe, work, map_pcd, scan_pcds, guesses, cfg, 0.01, 0.0, 1),
    }
    for n, method in [(1, default), (threads, default), (threads, other)]:
        run_cfg = replace(cfg, neighbor_search=method)
        label = f"ours NDT {method.value}, {n} thread{'s' if n > 1 else ''}"
        methods[label] = lambda run_cfg=run_cfg, n=n: run_ours(ndt_map, scans, guesses, run_cfg, 1, n)
    methods[f"small_gicp GICP, {threads} threads"] = lambda: run_gicp(map_points, scans, guesses, args.voxel, 1,
                                                                      threads)
    # repeats outermost: every method sees the same mix of load from other processes on the machine
    runs: dict[str, list] = {name: [] for name in methods}
    for _ in range(args.repeats):
        for name, run in methods.items():
            runs[name].append(run())
    rows = []
    for name, results in runs.items():
        secs = np.median([r[0] for r in results], axis=0)
        cpu = np.median([r[1] for r in results], axis=0)
        rows.append(summary(name, secs, cpu, results[0][2], truth, results[0][3]))
    print_table(rows)
    ours = {(n, m): rows[2 + i] for i, (n, m) in enumerate([(1, default), (threads, default), (threads, other)])}

    pcl, gicp = rows[0], rows[-1]
    best, single = ours[(threads, default)], ours[(1, default)]
    ratios = {"pcl_over_ours_time": pcl["median_ms"] / best["median_ms"],
              "pcl_over_ours_cpu_1_thread": pcl["cpu_median_ms"] / single["cpu_median_ms"],
              "pcl_over_ours_time_1_thread": pcl["median_ms"] / single["median_ms"],
              "gicp_over_ours_time": gicp["median_ms"] / best["median_ms"],
              "ours_over_pcl_t_rmse": best["t_rmse_mm"] / pcl["t_rmse_mm"],
              "ours_over_pcl_r_rmse": best["r_rmse_deg"] / pcl["r_rmse_deg"],
              "ours_over_gicp_t_rmse": best["t_rmse_mm"] / gicp["t_rmse_mm"]}
    print(f"PCL/ours time: {ratios['pcl_over_ours_time']:.1f}x (ours {threads} threads, wall), "
          f"{ratios['pcl_over_ours_time_1_thread']:.1f}x (1 thread each, wall), "
          f"{ratios['pcl_over_ours_cpu_1_thread']:.1f}x (1 thread each, CPU time); "
          f"GICP/ours time: {ratios['gicp_over_ours_time']:.2f}x; "
          f"RMSE ours/PCL: translation {ratios['ours_over_pcl_t_rmse']:.2f},"
          f" rotation {ratios['ours_over_pcl_r_rmse']:.2f};"
          f" translation RMSE ours/GICP: {ratios['ours_over_gicp_t_rmse']:.2f}")
    (work / "results.json").write_text(json.dumps({"args": vars(args), "rows": rows, "ratios": ratios}, indent=2))
    print(f"wrote {work / 'results.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
