"""Synthetic lidar data for the mapping tests: a furnished room as an open3d mesh, ray-cast by an
OS0-like spinning lidar (per-point times, so motion skews it) and an Avia-like forward cone."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d
from lidarbench.pipeline.geometry import invert
from scipy.spatial.transform import Rotation


@dataclass
class Frame:
    stamp: float
    points: np.ndarray


CLOUD_DTYPE = np.dtype([("x", "f4"), ("y", "f4"), ("z", "f4"), ("intensity", "f4"), ("time", "f4")])


def room_mesh() -> o3d.geometry.TriangleMesh:
    """A 12 x 9 x 3.5 m room (walls face inwards) with boxes and pillars, centred near the origin."""
    room = o3d.geometry.TriangleMesh.create_box(12.0, 9.0, 3.5)
    room.translate((-6.0, -4.5, -1.0))
    room.triangles = o3d.utility.Vector3iVector(np.asarray(room.triangles)[:, ::-1])
    parts = [room]
    for x, y, w, d, h in [
        (2.5, 1.5, 1.0, 0.6, 1.2),
        (-3.0, 2.0, 0.8, 0.8, 2.0),
        (1.0, -3.0, 2.0, 0.5, 0.9),
        (-2.0, -2.5, 0.5, 1.5, 1.5),
        (4.5, -1.0, 0.6, 0.6, 2.5),
    ]:
        box = o3d.geometry.TriangleMesh.create_box(w, d, h)
        box.translate((x, y, -1.0))
        parts.append(box)
    for x, y in [(3.5, 3.0), (-4.5, -1.0), (0.0, 3.5)]:
        pillar = o3d.geometry.TriangleMesh.create_cylinder(0.2, 3.5, resolution=48)
        pillar.translate((x, y, 0.75))
        parts.append(pillar)
    mesh = parts[0]
    for p in parts[1:]:
        mesh += p
    return mesh


def scene_of(mesh: o3d.geometry.TriangleMesh) -> o3d.t.geometry.RaycastingScene:
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    return scene


def pose_at(t: float, motion: list[tuple[float, float, np.ndarray, float]]) -> np.ndarray:
    """Piecewise motion: segments (t0, t1, displacement xyz, yaw change) between still periods."""
    pose = np.eye(4)
    for t0, t1, move, yaw in motion:
        s = float(np.clip((t - t0) / (t1 - t0), 0.0, 1.0))
        s = 0.5 - 0.5 * np.cos(np.pi * s)
        step = np.eye(4)
        step[:3, :3] = Rotation.from_euler("z", s * yaw).as_matrix()
        step[:3, 3] = s * np.asarray(move)
        pose = pose @ step
    return pose


def _cast(scene, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
    rays = np.concatenate([origins, directions], axis=1).astype(np.float32)
    return scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()


def spin_frame(
    scene,
    stamp: float,
    motion,
    extrinsic: np.ndarray,
    rng,
    sigma: float = 0.01,
    rings: int = 64,
    columns: int = 512,
    period: float = 0.1,
) -> Frame:
    elev = np.deg2rad(np.linspace(-45, 45, rings))
    az = np.arange(columns) / columns * 2 * np.pi
    e, a = np.meshgrid(elev, az, indexing="ij")
    times = np.broadcast_to(np.arange(columns) / columns * period, e.shape).ravel()
    dirs = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], axis=-1).reshape(-1, 3)
    return _sensor_frame(scene, stamp, motion, extrinsic, dirs, times, rng, sigma)


def cone_frame(
    scene,
    stamp: float,
    motion,
    extrinsic: np.ndarray,
    rng,
    sigma: float = 0.02,
    count: int = 20000,
    period: float = 0.1,
) -> Frame:
    az = rng.uniform(-np.deg2rad(35), np.deg2rad(35), count)
    el = rng.uniform(-np.deg2rad(38), np.deg2rad(38), count)
    dirs = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)
    times = np.sort(rng.uniform(0, period, count))
    return _sensor_frame(scene, stamp, motion, extrinsic, dirs, times, rng, sigma)


def _sensor_frame(scene, stamp, motion, extrinsic, dirs, times, rng, sigma) -> Frame:
    poses = np.array([pose_at(stamp + t, motion) @ extrinsic for t in np.unique(np.round(times, 4))])
    keys = np.searchsorted(np.unique(np.round(times, 4)), np.round(times, 4))
    world_dirs = np.einsum("nij,nj->ni", poses[keys, :3, :3], dirs)
    origins = poses[keys, :3, 3]
    t_hit = _cast(scene, origins, world_dirs)
    ok = np.isfinite(t_hit) & (t_hit > 0.3)
    r = t_hit[ok] + rng.normal(0, sigma, ok.sum())
    local = dirs[ok] * r[:, None]
    cloud = np.zeros(len(local), CLOUD_DTYPE)
    cloud["x"], cloud["y"], cloud["z"] = local.T
    cloud["time"] = times[ok]
    return Frame(stamp, cloud)


@dataclass
class Sequence:
    mesh: o3d.geometry.TriangleMesh
    spin: list[Frame]
    cone: list[Frame]
    truth: list[np.ndarray]  # base_link poses at spin stamps (world frame)
    spin_extrinsic: np.ndarray
    cone_extrinsic: np.ndarray
    motion: list


def make_sequence(
    duration: float = 6.0, seed: int = 0, motion=None, cone_every: int = 1, spin: bool = True
) -> Sequence:
    rng = np.random.default_rng(seed)
    mesh = room_mesh()
    scene = scene_of(mesh)
    motion = [(2.0, 3.5, np.array([1.0, 0.4, 0.0]), np.deg2rad(30.0))] if motion is None else motion
    spin_ext = np.eye(4)
    spin_ext[:3, :3] = Rotation.from_euler("z", np.deg2rad(45)).as_matrix()
    cone_ext = np.eye(4)
    cone_ext[:3, 3] = [0.06, 0.3, -0.12]
    stamps = np.arange(0.0, duration, 0.1)
    spin_frames = [spin_frame(scene, t, motion, spin_ext, rng) for t in stamps] if spin else []
    cone = [cone_frame(scene, t + 0.03, motion, cone_ext, rng) for t in stamps[::cone_every]]
    truth = [pose_at(t, motion) for t in stamps]
    return Sequence(mesh, spin_frames, cone, truth, spin_ext, cone_ext, motion)


def relative_truth(seq: Sequence) -> np.ndarray:
    """Truth in the odometry frame (base_link at the first stamp)."""
    first = invert(seq.truth[0])
    return np.array([first @ p for p in seq.truth])


def imu_of(
    motion, duration: float, rate: float = 200.0, gyro_sigma: float = 0.002, accel_sigma: float = 0.01, seed: int = 1
):
    """Body-frame angular rate and specific force of the moving platform, with white noise."""
    from lidarbench.pipeline.mapping.still import ImuSeries

    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration, 1.0 / rate)
    h = 1e-3
    poses = np.array([pose_at(x, motion) for x in t])
    ahead = np.array([pose_at(x + h, motion) for x in t])
    behind = np.array([pose_at(x - h, motion) for x in t])
    rel = np.einsum("nji,njk->nik", poses[:, :3, :3], ahead[:, :3, :3])
    gyro = Rotation.from_matrix(rel).as_rotvec() / h
    acc_world = (ahead[:, :3, 3] - 2 * poses[:, :3, 3] + behind[:, :3, 3]) / h**2 + np.array([0, 0, 9.81])
    accel = np.einsum("nji,nj->ni", poses[:, :3, :3], acc_world)
    return ImuSeries(t, gyro + rng.normal(0, gyro_sigma, gyro.shape), accel + rng.normal(0, accel_sigma, accel.shape))


TWO_MOVES = [
    (2.0, 3.5, np.array([1.0, 0.4, 0.0]), np.deg2rad(30.0)),
    (5.5, 7.0, np.array([-0.6, 0.8, 0.1]), np.deg2rad(-40.0)),
]
