"""Ray casting of one lidar frame with motion distortion, range noise and range limits.

Each ray leaves the sensor pose at that ray's own firing time, so a moving platform produces the
same skew a real sweep has; the point is reported in the sensor frame of that instant (direction
times measured range), which is what the drivers publish."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from lidarbench.pipeline.twin.motion import Motion
from lidarbench.pipeline.twin.patterns import FrameRays
from lidarbench.pipeline.twin.scenes import Scene
from lidarbench.pipeline.twin.sensors import RANGE_REFLECTANCE, LidarSpec


class Caster:
    """open3d's Embree ray caster over the scene mesh, with the per-triangle albedo beside it."""

    def __init__(self, scene: Scene) -> None:
        import open3d as o3d

        self._o3d = o3d
        self._scene = o3d.t.geometry.RaycastingScene()
        mesh = o3d.t.geometry.TriangleMesh()
        mesh.vertex.positions = o3d.core.Tensor(scene.vertices.astype(np.float32))
        mesh.triangle.indices = o3d.core.Tensor(scene.triangles.astype(np.int32))
        self._scene.add_triangles(mesh)
        self.albedo = scene.albedo.astype(np.float32)
        self.rays_cast = 0
        self._reach: dict[float, np.ndarray] = {}

    def reach(self, max_range_m: float) -> np.ndarray:
        """Per-triangle maximum detection range: the datasheet range at 80 % reflectance, shorter on dark
        surfaces because the return's energy falls as reflectance / r^2."""
        if max_range_m not in self._reach:
            ratio = np.clip(self.albedo / RANGE_REFLECTANCE, 0.0, 1.0)
            self._reach[max_range_m] = (max_range_m * np.sqrt(ratio)).astype(np.float32)
        return self._reach[max_range_m]

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Distances (inf on a miss), triangle ids, and |cos| of the incidence angle."""
        rays = np.empty((len(origins), 6), dtype=np.float32)
        rays[:, :3] = origins
        rays[:, 3:] = directions
        hit = self._scene.cast_rays(self._o3d.core.Tensor(rays))
        self.rays_cast += len(rays)
        t = hit["t_hit"].numpy()
        prim = hit["primitive_ids"].numpy()
        n = hit["primitive_normals"].numpy()
        cos = np.abs(n[:, 0] * rays[:, 3] + n[:, 1] * rays[:, 4] + n[:, 2] * rays[:, 5])
        return t, prim, cos

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Unsigned distance from points to the nearest surface (for free-space and on-surface checks)."""
        query = self._o3d.core.Tensor(np.asarray(points, dtype=np.float32))
        return self._scene.compute_distance(query).numpy()


@dataclass(frozen=True)
class Scan:
    """One simulated frame in the sensor frame. Rays without a valid return have valid=False, range 0."""

    stamp: float  # simulation time of the frame (first ray)
    rays: FrameRays
    points: np.ndarray  # (M, 3) float32 sensor frame at each ray's time (0 where invalid)
    range_m: np.ndarray  # (M,) float32 measured range (0 where invalid)
    valid: np.ndarray  # (M,) bool
    albedo: np.ndarray  # (M,) surface reflectance of the hit (0 where invalid)
    cos_incidence: np.ndarray  # (M,)


# Poses are evaluated exactly on this grid and interpolated linearly to each ray's time: over 0.5 ms
# the interpolation error is below 1e-7 m and 1e-7 rad, far under the range noise and float32 precision,
# and it makes per-point poses (Livox, VLP-16: ~30k distinct times per frame) cheap.
POSE_GRID_S = 5e-4


def sensor_poses(motion: Motion, mount: np.ndarray, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R_world_sensor (K, 3, 3), origin (K, 3)) of a mounted sensor at simulation times."""
    times = np.asarray(times, dtype=np.float64)
    lo, hi = float(times.min()), float(times.max())
    n = int(np.ceil((hi - lo) / POSE_GRID_S)) + 2
    exact = n >= len(times)
    grid = times if exact else lo + POSE_GRID_S * np.arange(n)
    r_wb, p_wb = motion.poses(grid)
    r_ws, origin = r_wb @ mount[:3, :3], p_wb + r_wb @ mount[:3, 3]
    if exact:
        return r_ws, origin
    f = (times - lo) / POSE_GRID_S
    i = np.clip(np.floor(f).astype(np.int64), 0, n - 2)
    w = (f - i)[:, None]
    return r_ws[i] + (r_ws[i + 1] - r_ws[i]) * w[..., None], origin[i] + (origin[i + 1] - origin[i]) * w


def _rotate(r: np.ndarray, d: np.ndarray) -> np.ndarray:
    """r[..., :, :] @ d[..., :] written out per component: several times faster than einsum/matmul on
    millions of 3-vectors (numpy's batched 3x3 products are dominated by per-item overhead)."""
    out = np.empty(np.broadcast_shapes(r.shape[:-1], d.shape), dtype=np.result_type(r, d))
    for i in range(3):
        out[..., i] = d[..., 0] * r[..., i, 0] + d[..., 1] * r[..., i, 1] + d[..., 2] * r[..., i, 2]
    return out


def scan(
    spec: LidarSpec,
    rays: FrameRays,
    stamp: float,
    motion: Motion,
    mount: np.ndarray,
    caster: Caster,
    rng: np.random.Generator,
) -> Scan:
    r_ws, origin = sensor_poses(motion, mount, stamp + rays.pose_offsets)
    idx = rays.pose_index
    r32 = r_ws.astype(np.float32)
    if rays.shape is not None and len(rays.pose_offsets) == rays.shape[1]:
        # organised: one pose per column, so rotate a (rows, columns) grid without gathering matrices
        world_dirs = _rotate(r32[None], rays.directions.reshape(*rays.shape, 3)).reshape(-1, 3)
    else:
        world_dirs = _rotate(r32 if len(r32) == len(rays) else r32[idx], rays.directions)
    t_hit, prim, cos = caster.cast(origin if len(origin) == len(rays) else origin[idx], world_dirs)
    tri = np.where(np.isfinite(t_hit), prim, 0)  # misses carry an invalid id; they fail the range test anyway
    measured = t_hit
    if spec.sigma_m > 0:
        measured = t_hit + np.float32(spec.sigma_m) * rng.standard_normal(len(t_hit), dtype=np.float32)
    valid = (measured >= spec.min_range_m) & (measured <= caster.reach(spec.max_range_m)[tri])
    rng_m = np.where(valid, measured, np.float32(0))
    albedo = np.where(valid, caster.albedo[tri], np.float32(0))
    return Scan(stamp, rays, rays.directions * rng_m[:, None], rng_m, valid, albedo, cos)
