"""The ground-truth report, as Fig. 5 of the paper: per-axis spread of the ground truth over the still
periods, the difference to MOCAP or GNSS where the bag has them (max, RMSE, z over time), and on twin
bags the error against the exact truth (trajectory and map surface). JSON + PNG."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np
from lidarbench.pipeline.mapping.result import GroundTruthResult
from lidarbench.pipeline.mapping.still import StillPeriod
from lidarbench.pipeline.trajectory import Trajectory


def still_spread(traj: Trajectory, periods: list[StillPeriod]) -> list[dict[str, Any]]:
    """Per still period: number of poses, mean and standard deviation per axis (m)."""
    rows = []
    for p in periods:
        inside = (traj.stamps >= p.start) & (traj.stamps <= p.stop)
        if inside.sum() < 2:
            continue
        pos = traj.positions[inside]
        rows.append(
            {
                "start": p.start,
                "stop": p.stop,
                "poses": int(inside.sum()),
                "mean": pos.mean(axis=0).tolist(),
                "std": pos.std(axis=0).tolist(),
            }
        )
    return rows


def reference_from_bag(bag_path: Path) -> tuple[str, Trajectory] | None:
    """MOCAP poses (base_link) or GNSS ENU positions of the bag, whichever it has (MOCAP first)."""
    from lidarbench.pipeline.bags.reader import open_bag

    with open_bag(bag_path) as bag:
        if bag.has("MOCAP", "pose"):
            frames = list(bag.frames(["MOCAP"], roles=("pose",)))
            if len(frames) >= 3:
                return "MOCAP", Trajectory(
                    np.array([f.stamp for f in frames]),
                    np.array([f.position for f in frames]),
                    np.array([f.quaternion_xyzw for f in frames]),
                )
        if bag.has("GNSS", "fix"):
            frames = list(bag.frames(["GNSS"], roles=("fix",)))
            if len(frames) >= 3:
                q = np.tile([0.0, 0.0, 0.0, 1.0], (len(frames), 1))
                return "GNSS", Trajectory(
                    np.array([f.stamp for f in frames]), np.array([f.enu for f in frames]), q, has_orientation=False
                )
    return None


def twin_truth_paths(bag_path: Path) -> tuple[Path, Path] | None:
    """(truth TUM, scene mesh PLY) written by `lidarbench simulate` beside its bag."""
    from lidarbench.pipeline.twin.config import files_beside

    files = files_beside(bag_path)
    tum, mesh = files["trajectory"], files["mesh"]
    return (tum, mesh) if tum.exists() and mesh.exists() else None


def compare(ref: Trajectory, est: Trajectory, to_ref: np.ndarray | None = None) -> tuple[dict[str, Any], Any]:
    """APE of `est` against `ref` (positions interpolated in time) after an SE(3) fit, or carried by the given
    `to_ref` (4x4, est frame -> ref frame) without a fit: translation RMSE/max/mean (m), z difference, and
    rotation RMSE/max (deg) when both have orientations."""
    from lidarbench.pipeline.evaluation import ApeConfig, evaluate_ape

    align = "se3"
    if to_ref is not None:
        est, align = transformed(est, to_ref), "none"
    trans = evaluate_ape(ref, est, ApeConfig(interpolate=True, max_diff=0.02, align=align))
    dz = trans.est_positions[:, 2] - trans.ref_positions[:, 2]
    out: dict[str, Any] = {
        "matched": trans.matched,
        "coverage": trans.coverage,
        "translation_rmse_m": trans.stats["rmse"],
        "translation_max_m": trans.stats["max"],
        "translation_mean_m": trans.stats["mean"],
        "z_max_abs_m": float(np.abs(dz).max()),
        "z_rmse_m": float(np.sqrt(np.mean(dz**2))),
    }
    if ref.has_orientation and est.has_orientation:
        rot = evaluate_ape(ref, est, ApeConfig(interpolate=True, max_diff=0.02, pose_relation="rot", align=align))
        out.update(rotation_rmse_deg=rot.stats["rmse"], rotation_max_deg=rot.stats["max"])
    return out, trans


def _distance_stats(d: np.ndarray) -> dict[str, float]:
    if not len(d):
        return {"points": 0}
    return {
        "points": int(len(d)),
        "mean_m": float(d.mean()),
        "median_m": float(np.median(d)),
        "p95_m": float(np.percentile(d, 95)),
        "rmse_m": float(np.sqrt(np.mean(d**2))),
        "within_1cm": float(np.mean(d <= 0.01)),
    }


def map_surface_error(points: np.ndarray, to_world: np.ndarray, mesh_path: Path,
                      plants: tuple[Any, ...] = ()) -> dict[str, Any]:  # fmt: skip
    """Distance (m) from each map point, carried into the world frame, to the true surface: the static scene
    mesh and, on a twin with swaying plants (pipeline.twin.dynamic), each plant at the pose within its sway range
    nearest to the point. The plants are part of the world a ground-truth map holds (a forest's bushes), unlike
    walking people, which stay out of the truth. Beside the headline figures: the share of points nearest a
    plant, the points nearest the static mesh scored against it alone, and every point against the mesh alone
    (the figure before the plants were in the truth), so the plants hide nothing."""
    import open3d as o3d
    from lidarbench.pipeline.twin.dynamic import nearest_on_plants

    mesh = o3d.io.read_triangle_mesh(str(mesh_path))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    world = points @ to_world[:3, :3].T + to_world[:3, 3]
    d_mesh = scene.compute_distance(o3d.core.Tensor(world.astype(np.float32))).numpy().astype(np.float64)
    on_plant = np.zeros(len(d_mesh), dtype=bool)
    d = d_mesh
    if plants:
        d_plant, _, index = nearest_on_plants(world, plants, upper=d_mesh)
        on_plant = index >= 0
        d = np.where(on_plant, d_plant, d_mesh)
    out: dict[str, Any] = _distance_stats(d)
    if not plants:
        return {**out, "truth": "static scene mesh"}
    return {
        **out,
        "truth": "static scene mesh + swaying plants (each at its nearest pose within its sway range)",
        # a map point keeps no time, so which pose it saw is unknown: its distance to the nearest one is a lower
        # bound of its error (on_plants_share says how much of the map that bound applies to)
        "plant_pose": "nearest within the sway range, sampled to within 1 mm of the exact minimum",
        "plants": len(plants),
        "on_plants_share": float(on_plant.mean()) if len(d) else 0.0,
        "static_only": {**_distance_stats(d_mesh[~on_plant]), "points_of": "the points nearest the static mesh"},
        "all_to_mesh": {**_distance_stats(d_mesh), "points_of": "every point, scored against the mesh alone"},
    }


def map_to_world(truth: Trajectory, est: Trajectory) -> np.ndarray:
    """World <- map from whole poses: the mean over time of truth_i @ inv(est_i), the truth interpolated to the
    estimate's stamps (the nearest of a 200 Hz truth is up to 2.5 ms off, 2 mm at a cart's 0.8 m/s). Unlike a
    position-only (Umeyama) fit it stays defined on a straight path, where rotation about the path is free."""
    from lidarbench.pipeline.geometry import pose_matrices
    from scipy.spatial.transform import Rotation, Slerp

    t = np.clip(est.stamps, truth.stamps[0], truth.stamps[-1])
    rot = Slerp(truth.stamps, Rotation.from_quat(truth.quaternions))(t)
    pos = np.stack([np.interp(t, truth.stamps, truth.positions[:, k]) for k in range(3)], axis=1)
    each = pose_matrices(pos, rot.as_quat()) @ np.linalg.inv(pose_matrices(est.positions, est.quaternions))
    m = np.eye(4)
    m[:3, :3] = Rotation.from_matrix(each[:, :3, :3]).mean().as_matrix()
    # the translation that goes with that rotation: the mean of truth_i - R est_i
    m[:3, 3] = (pos - est.positions @ m[:3, :3].T).mean(axis=0)
    return m


def transformed(traj: Trajectory, m: np.ndarray) -> Trajectory:
    """`traj` carried by the rigid transform `m` (4x4)."""
    from dataclasses import replace

    from scipy.spatial.transform import Rotation

    rot = Rotation.from_matrix(m[:3, :3])
    return replace(traj, positions=traj.positions @ m[:3, :3].T + m[:3, 3],
                   quaternions=(rot * Rotation.from_quat(traj.quaternions)).as_quat(), rotations=None)


def build_report(bag_path: Path, gt: GroundTruthResult) -> tuple[dict[str, Any], dict[str, Any]]:
    """(report JSON, series for the plot)."""
    from lidarbench.pipeline.evaluation import EvaluationError

    traj = gt.trajectory
    spread = still_spread(traj, gt.map.periods)
    report: dict[str, Any] = {
        "bag": str(bag_path),
        "poses": len(traj),
        "frame": "base_link in the map frame",
        "ndt_poor_matches": int(np.sum(gt.localization.poor)),
        "refined_scans": None if gt.refined is None else int(np.sum(gt.refined)),
        "ndt_fitness_mean": float(np.mean(gt.localization.fitness)) if len(traj) else float("nan"),
        "still_periods": spread,
        "still_std_max_m": np.max([s["std"] for s in spread], axis=0).tolist() if spread else None,
        "submaps": [
            {"index": s.index, "fitness": s.fitness, "inlier_rmse": s.inlier_rmse, "poor": s.poor}
            for s in gt.map.submaps
        ],
        "map_points": len(gt.final_points),
        "prior_map_points": len(gt.map.points),
        "dense_map": gt.dense_notes or None,
        "timings_s": {**gt.map.timings, **gt.timings},
        "cpu_s": {**gt.map.cpu_timings, **gt.cpu_timings},
    }
    series: dict[str, Any] = {"traj": traj, "spread": spread}
    reference = reference_from_bag(bag_path)
    if reference is not None:
        kind, ref = reference
        try:
            report["reference"], ape = compare(ref, traj)
            series["reference"] = (kind, ape)
        except EvaluationError as exc:
            report["reference"] = {"error": str(exc)}
        report["reference"]["kind"] = kind
    truth_paths = twin_truth_paths(bag_path)
    if truth_paths is not None:
        from lidarbench.pipeline.trajectory import read_trajectory

        truth = read_trajectory(truth_paths[0], "tum").trajectory
        # one world <- map transform for the trajectory and the map, from whole poses: a position-only SE(3)
        # fit leaves the rotation about a straight path free and fits it to mm noise (short indoor twin, gyro
        # deskew: 1.2 mm, 0.255 deg that way against 0.007 deg from whole poses), the evo-style figures stay
        # beside it as "se3_aligned"
        to_world = map_to_world(truth, traj)
        try:
            report["truth"], ape = compare(truth, traj, to_world)
            report["truth"]["alignment"] = "map_to_world (whole poses)"
            report["truth"]["se3_aligned"] = compare(truth, traj)[0]
            series["truth"] = ("truth", ape)
        except EvaluationError as exc:
            report["truth"] = {"error": str(exc)}
        if gt.ndt_trajectory is not None:
            try:
                report["truth"]["ndt_only"] = compare(truth, gt.ndt_trajectory, to_world)[0]
            except EvaluationError as exc:
                report["truth"]["ndt_only"] = {"error": str(exc)}
        report["truth"]["map_to_world"] = to_world.tolist()
        from lidarbench.pipeline.mapping.twin_checks import sim_plants

        plants = sim_plants(bag_path)
        # the ground truth's map (the dense one when built); the prior map's figures under "prior_map"
        start = time.perf_counter()
        report["truth"]["map_surface"] = map_surface_error(gt.final_points, to_world, truth_paths[1], plants)
        report["truth"].update(twin_only_checks(bag_path, gt, truth, to_world, truth_paths[1]))
        if gt.dense_points is not None:
            report["truth"]["prior_map"] = {
                "map_surface": map_surface_error(gt.map.points, to_world, truth_paths[1], plants),
                "map_completeness": report["truth"].pop("prior_map_completeness"),
            }
        # the twin-only scoring (every return of the bag read again, the maps against the mesh) is evaluation, not
        # ground-truth making
        report["truth"]["twin_checks_s"] = time.perf_counter() - start
    return report, series


def twin_only_checks(bag_path: Path, gt: GroundTruthResult, truth: Trajectory, to_world: np.ndarray,
                     mesh_path: Path) -> dict[str, Any]:
    """Still intervals found against the twin's own, and the map's completeness on the observed true surface."""
    from lidarbench.pipeline.mapping.twin_checks import (
        map_completeness,
        observed_surface,
        sim_plants,
        sim_still_intervals,
        still_interval_coverage,
    )

    out: dict[str, Any] = {}
    intervals = sim_still_intervals(bag_path)
    if intervals is not None:
        out["still_intervals"] = still_interval_coverage(intervals, gt.map.periods)
    observed = observed_surface(bag_path, mesh_path, truth, list(gt.map.extrinsics), plants=sim_plants(bag_path))
    maps = {"map_completeness": gt.final_points}
    if gt.dense_points is not None:
        maps["prior_map_completeness"] = gt.map.points
    for key, points in maps.items():
        out[key] = map_completeness(points @ to_world[:3, :3].T + to_world[:3, 3], observed, truth.positions)
    return out


def plot_report(series: dict[str, Any], path: Path) -> Path:
    """Fig. 5: (a-c) x, y, z over the first still period with their means; (d) z over time against the
    reference (MOCAP/GNSS, or the twin's truth)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    traj, spread = series["traj"], series["spread"]
    fig, axes = plt.subplots(2, 2, figsize=(11, 7))
    t0 = traj.stamps[0] if len(traj) else 0.0
    for k, (ax, name) in enumerate(zip(axes.flat[:3], "XYZ", strict=True)):
        if spread:
            first = spread[0]
            inside = (traj.stamps >= first["start"]) & (traj.stamps <= first["stop"])
            ax.plot(traj.stamps[inside] - t0, traj.positions[inside, k], ".", ms=3, color="tab:blue")
            ax.axhline(first["mean"][k], color="red", lw=1)
            ax.set_title(f"({'abc'[k]}) {name}, first still period: std {100 * first['std'][k]:.2f} cm")
        ax.set_xlabel("time (s)")
        ax.set_ylabel(f"{name} (m)")
    ax = axes.flat[3]
    chosen = series.get("reference") or series.get("truth")
    if chosen is not None:
        kind, ape = chosen
        ax.plot(ape.stamps - t0, ape.est_positions[:, 2], color="green", lw=1, label="NDT ground truth (aligned)")
        ax.plot(ape.stamps - t0, ape.ref_positions[:, 2], color="red", lw=1, label=kind)
        dz = np.abs(ape.est_positions[:, 2] - ape.ref_positions[:, 2]).max()
        ax.set_title(f"(d) Z against {kind}: max |dz| {100 * dz:.2f} cm")
        ax.legend(loc="best", fontsize=8)
    else:
        ax.plot(traj.stamps - t0, traj.positions[:, 2], color="green", lw=1)
        ax.set_title("(d) Z over time (no MOCAP/GNSS in the bag)")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("Z (m)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_report(bag_path: Path, gt: GroundTruthResult, out_dir: Path) -> dict[str, Path]:
    report, series = build_report(bag_path, gt)
    files = {"report_json": out_dir / "report.json", "report_png": out_dir / "report.png"}
    files["report_json"].write_text(json.dumps(report, indent=2, default=float) + "\n")
    plot_report(series, files["report_png"])
    return files
