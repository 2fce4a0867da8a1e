"""Furnished-room NDT cases made independently of the ground-truth pipeline: the twin's indoor-lab scene
generator (rooms with tables, shelves, pillars, lamps) at other seeds, a dense map ray-cast from many
viewpoints, OS0-128-like scans with 1.5 cm range noise from poses along the room's free path, and one
initial guess per scan 5 cm / 1 deg from the truth in a random direction. Used by tests and bench/."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from lidarbench.pipeline.twin.config import SceneConfig
from lidarbench.pipeline.twin.lidar import Caster
from lidarbench.pipeline.twin.meshkit import MeshBuilder
from lidarbench.pipeline.twin.scenes import Scene, build_scene
from scipy.spatial.transform import Rotation


@dataclass(frozen=True)
class RoomCase:
    scene: Scene
    map_points: np.ndarray  # (M, 3) world
    scans: list[np.ndarray]  # (N_i, 3) sensor frame
    truths: list[np.ndarray]  # 4x4 sensor -> world
    initials: list[np.ndarray]  # 4x4 guesses


def _directions(columns: int, beams: int, fov_deg: float) -> np.ndarray:
    az = np.linspace(0, 2 * np.pi, columns, endpoint=False)
    el = np.radians(np.linspace(-fov_deg / 2, fov_deg / 2, beams))
    a, e = np.meshgrid(az, el)
    return np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], -1).reshape(-1, 3)


def _cast(caster: Caster, origin: np.ndarray, directions: np.ndarray, noise: float,
          rng: np.random.Generator, min_range: float = 0.3) -> np.ndarray:
    t, _, _ = caster.cast(np.broadcast_to(origin, directions.shape).astype(np.float32), directions.astype(np.float32))
    keep = np.isfinite(t) & (t > min_range)
    r = t[keep] + rng.normal(0.0, noise, int(keep.sum())) if noise else t[keep]
    return directions[keep] * r[:, None]


def _path_poses(scene: Scene, count: int, rng: np.random.Generator) -> list[np.ndarray]:
    """Poses on the scene's free path (clear of the furniture by construction), random heading and height."""
    path = scene.path
    seg = rng.integers(len(path), size=count)
    s = rng.random(count)
    xy = path[seg] * (1 - s[:, None]) + path[(seg + 1) % len(path)] * s[:, None]
    poses = []
    for (x, y), yaw, z in zip(xy, rng.uniform(-np.pi, np.pi, count), rng.uniform(0.6, 1.4, count), strict=True):
        m = np.eye(4)
        m[:3, :3] = Rotation.from_euler("zyx", [yaw, rng.normal(0, 0.03), rng.normal(0, 0.03)]).as_matrix()
        m[:3, 3] = [x, y, z]
        poses.append(m)
    return poses


def perturbed(pose: np.ndarray, rng: np.random.Generator, metres: float, degrees: float) -> np.ndarray:
    axis_t, axis_r = rng.normal(size=3), rng.normal(size=3)
    out = pose.copy()
    out[:3, :3] = Rotation.from_rotvec(np.radians(degrees) * axis_r / np.linalg.norm(axis_r)).as_matrix() @ pose[:3, :3]
    out[:3, 3] += metres * axis_t / np.linalg.norm(axis_t)
    return out


def _with_people(scene: Scene, count: int, keep_clear: np.ndarray, rng: np.random.Generator) -> Scene:
    """The scene plus standing people (0.5 x 0.4 x 1.75 m boxes) near the path, at least 1 m from every scan
    position in `keep_clear` (a scan from inside one would see nothing else): in the scans, not in the map."""
    builder = MeshBuilder()
    placed = 0
    while placed < count:
        x, y = scene.path[rng.integers(len(scene.path))] + rng.normal(0, 0.8, 2)
        if np.min(np.hypot(keep_clear[:, 0] - x, keep_clear[:, 1] - y)) < 1.0:
            continue
        placed += 1
        builder.rotated_box(np.array([x, y, 0.875]), np.array([0.5, 0.4, 1.75]), rng.uniform(0, np.pi), 0.4)
    v, t, a = builder.arrays()
    return replace(scene, vertices=np.concatenate([scene.vertices, v]),
                   triangles=np.concatenate([scene.triangles, t + len(scene.vertices)]),
                   albedo=np.concatenate([scene.albedo, a]))


def room_case(seed: int, scans: int = 20, columns: int = 1024, noise: float = 0.015, map_views: int = 8,
              offset_m: float = 0.05, offset_deg: float = 1.0, size_scale: float = 0.5, map_noise: float = 0.002,
              people: int = 0) -> RoomCase:
    """`people` unmapped pedestrians in the scans and few `map_views` with `map_noise` make the harder cases."""
    rng = np.random.default_rng(1000 + seed)
    scene = build_scene(SceneConfig("indoor_lab", seed=seed, size_scale=size_scale))
    caster = Caster(scene)
    dense = _directions(2048, 192, 120.0)
    views = _path_poses(scene, map_views, rng)
    cloud = np.concatenate([_cast(caster, v[:3, 3], dense, map_noise, rng) + v[:3, 3] for v in views])
    keys = np.floor(cloud / 0.01).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    beams = _directions(columns, 128, 90.0)
    truths = _path_poses(scene, scans, rng)
    if people:
        caster = Caster(_with_people(scene, people, np.array([t[:3, 3] for t in truths]), rng))
    sensor_scans = [_cast(caster, t[:3, 3], beams @ t[:3, :3].T, noise, rng) @ t[:3, :3] for t in truths]
    initials = [perturbed(t, rng, offset_m, offset_deg) for t in truths]
    return RoomCase(scene, cloud[np.sort(first)], sensor_scans, truths, initials)
