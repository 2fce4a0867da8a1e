"""Ray casting of one lidar frame with motion distortion, range noise and range limits.

Each ray leaves the sensor pose at that ray's own firing time, so a moving platform produces the
same skew a real sweep has; the point is reported in the sensor frame of that instant (direction
times measured range), which is what the drivers publish."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from lidarbench.pipeline.twin.motion import Motion
from lidarbench.pipeline.twin.patterns import FrameRays
from lidarbench.pipeline.twin.scenes import GLASS, Scene
from lidarbench.pipeline.twin.sensors import RANGE_REFLECTANCE, LidarSpec


class Caster:
    """open3d's Embree ray caster over the scene mesh, with the per-triangle albedo beside it."""

    def __init__(self, scene: Scene) -> None:
        self._build(scene.vertices, scene.triangles, scene.albedo)

    @classmethod
    def from_mesh(cls, vertices: np.ndarray, triangles: np.ndarray, albedo: np.ndarray) -> Caster:
        """A caster over a bare mesh (e.g. one frame's dynamic objects)."""
        out = cls.__new__(cls)
        out._build(vertices, triangles, albedo)
        return out

    def _build(self, vertices: np.ndarray, triangles: np.ndarray, albedo: np.ndarray) -> None:
        import open3d as o3d

        self._o3d = o3d
        self._scene = o3d.t.geometry.RaycastingScene()
        mesh = o3d.t.geometry.TriangleMesh()
        mesh.vertex.positions = o3d.core.Tensor(vertices.astype(np.float32))
        mesh.triangle.indices = o3d.core.Tensor(triangles.astype(np.int32))
        self._scene.add_triangles(mesh)
        self.albedo = albedo.astype(np.float32)
        self.glass = self.albedo == np.float32(GLASS)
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
        t, prim, _, cos = self.cast_normals(origins, directions)
        return t, prim, cos

    def cast_normals(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, ...]:
        """Distances, triangle ids, the hit triangles' unit normals (N, 3) and |cos| of the incidence angle."""
        rays = np.empty((len(origins), 6), dtype=np.float32)
        rays[:, :3] = origins
        rays[:, 3:] = directions
        hit = self._scene.cast_rays(self._o3d.core.Tensor(rays))
        self.rays_cast += len(rays)
        t = hit["t_hit"].numpy()
        prim = hit["primitive_ids"].numpy()
        n = hit["primitive_normals"].numpy()
        cos = np.abs(n[:, 0] * rays[:, 3] + n[:, 1] * rays[:, 4] + n[:, 2] * rays[:, 5])
        return t, prim, n, cos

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


GLASS_LAYERS = 4  # glass faces a bounced beam may cross before its return


@dataclass(frozen=True)
class GlassModel:
    """What a beam does at a GLASS-albedo triangle (shares of beams; the rest return from the pane itself).
    Real lidars see mostly through window glass, with specular ghosts mirrored behind it and drop-outs."""

    through: float
    mirror: float
    dropout: float
    rng: np.random.Generator


@dataclass
class _Hits:
    """Per-ray result of the casts: distance along the ray, reflectance, |cos| of incidence, max range."""

    t: np.ndarray
    albedo: np.ndarray
    cos: np.ndarray
    reach: np.ndarray


def _static_hits(caster: Caster, origins: np.ndarray, dirs: np.ndarray, max_range_m: float,
                 glass: GlassModel | None) -> _Hits:  # fmt: skip
    if glass is None:
        t, prim, cos = caster.cast(origins, dirs)
        tri = np.where(np.isfinite(t), prim, 0)  # misses carry an invalid id; they fail the range test anyway
        return _Hits(t, caster.albedo[tri], cos, caster.reach(max_range_m)[tri])
    t, prim, normals, cos = caster.cast_normals(origins, dirs)
    tri = np.where(np.isfinite(t), prim, 0)
    hits = _Hits(t, caster.albedo[tri], cos, caster.reach(max_range_m)[tri])
    on_glass = np.nonzero(np.isfinite(t) & caster.glass[tri])[0]
    if len(on_glass):
        _glass_returns(caster, hits, on_glass, origins, dirs, normals, max_range_m, glass)
    return hits


def _glass_returns(caster: Caster, hits: _Hits, idx: np.ndarray, origins: np.ndarray, dirs: np.ndarray,
                   normals: np.ndarray, max_range_m: float, glass: GlassModel) -> None:  # fmt: skip
    """Beams through the pane return from what is behind it; mirrored ones from what the reflection meets,
    reported along the original beam (a ghost behind the glass); dropped ones return nothing."""
    u = glass.rng.uniform(size=len(idx))
    through = u < glass.through
    mirror = (u >= glass.through) & (u < glass.through + glass.mirror)
    drop = (u >= glass.through + glass.mirror) & (u < glass.through + glass.mirror + glass.dropout)
    hits.t[idx[drop]] = np.inf
    bounce = through | mirror
    if not bounce.any():
        return
    i = idx[bounce]
    d = dirs[i].astype(np.float32)
    n = normals[i]
    reflected = d - 2 * (d * n).sum(1, keepdims=True) * n
    d2 = np.where(mirror[bounce][:, None], reflected, d).astype(np.float32)
    eps = np.float32(1e-3)
    o2 = origins[i] + d * hits.t[i][:, None] + d2 * eps
    travelled = hits.t[i] + eps
    for _ in range(GLASS_LAYERS):  # a pane has two faces (and a ray may cross more panes): go on through glass
        t2, prim2, cos2 = caster.cast(o2, d2)
        tri2 = np.where(np.isfinite(t2), prim2, 0)
        again = np.isfinite(t2) & caster.glass[tri2]
        if not again.any():
            break
        step = np.where(again, t2 + eps, 0).astype(np.float32)
        o2 = o2 + d2 * step[:, None]
        travelled = travelled + step
    hits.t[i] = travelled + t2
    hits.albedo[i], hits.cos[i], hits.reach[i] = caster.albedo[tri2], cos2, caster.reach(max_range_m)[tri2]


@dataclass(frozen=True)
class DynamicGeometry:
    """One frame's moving objects: a caster over their mesh and their bounding spheres (K, 4)."""

    caster: Caster
    spheres: np.ndarray


def _dynamic_hits(hits: _Hits, dynamic: DynamicGeometry, origins: np.ndarray, dirs: np.ndarray,
                  max_range_m: float) -> None:  # fmt: skip
    """Keep the nearer of the static and the dynamic return, per ray; only rays meeting a bounding sphere are cast."""
    candidate = np.zeros(len(dirs), dtype=bool)
    for cx, cy, cz, r in dynamic.spheres:
        oc = np.array([cx, cy, cz], dtype=np.float32) - origins
        along = (oc * dirs).sum(1)
        candidate |= (along > -r) & ((oc * oc).sum(1) - along * along <= r * r)
    sel = np.nonzero(candidate)[0]
    if not len(sel):
        return
    t, prim, cos = dynamic.caster.cast(origins[sel], dirs[sel])
    closer = t < hits.t[sel]
    nearer, tri = sel[closer], prim[closer]
    hits.t[nearer], hits.cos[nearer] = t[closer], cos[closer]
    hits.albedo[nearer], hits.reach[nearer] = dynamic.caster.albedo[tri], dynamic.caster.reach(max_range_m)[tri]


def scan(
    spec: LidarSpec,
    rays: FrameRays,
    stamp: float,
    motion: Motion,
    mount: np.ndarray,
    caster: Caster,
    rng: np.random.Generator,
    glass: GlassModel | None = None,
    dynamic: DynamicGeometry | None = None,
) -> Scan:
    """One frame. `glass` (realistic preset) changes returns at GLASS triangles; `dynamic` is the frame's moving
    geometry (people, swaying plants), cast apart from the static scene with the nearer hit kept."""
    r_ws, origin = sensor_poses(motion, mount, stamp + rays.pose_offsets)
    idx = rays.pose_index
    r32 = r_ws.astype(np.float32)
    organised = rays.shape is not None and len(rays.pose_offsets) == rays.shape[1]
    if organised:
        # organised: one pose per column, so rotate a (rows, columns) grid without gathering matrices
        world_dirs = _rotate(r32[None], rays.directions.reshape(*rays.shape, 3)).reshape(-1, 3)
    else:
        world_dirs = _rotate(r32 if len(r32) == len(rays) else r32[idx], rays.directions)
    origins = origin if len(origin) == len(rays) else origin[idx]
    if rays.origins is not None:  # beams leaving off-axis (Ouster beam origin): rotate their offsets too
        shape = (*rays.shape, 3) if organised and rays.shape else rays.origins.shape
        offsets = _rotate(r32[None] if organised else (r32 if len(r32) == len(rays) else r32[idx]),
                          rays.origins.reshape(shape)).reshape(-1, 3)  # fmt: skip
        origins = origins + offsets
    hits = _static_hits(caster, origins, world_dirs, spec.max_range_m, glass)
    if dynamic is not None:
        _dynamic_hits(hits, dynamic, origins, world_dirs, spec.max_range_m)
    measured = hits.t
    if spec.sigma_m > 0:
        measured = hits.t + np.float32(spec.sigma_m) * rng.standard_normal(len(hits.t), dtype=np.float32)
    valid = (measured >= spec.min_range_m) & (measured <= hits.reach)
    rng_m = np.where(valid, measured, np.float32(0))
    albedo = np.where(valid, hits.albedo, np.float32(0))
    if rays.origins is None:
        return Scan(stamp, rays, rays.directions * rng_m[:, None], rng_m, valid, albedo, hits.cos)
    points = np.where(valid[:, None], rays.origins + rays.directions * rng_m[:, None], np.float32(0))
    reported = np.where(valid, rng_m + np.float32(rays.range_offset_m), np.float32(0))
    return Scan(stamp, rays, points.astype(np.float32), reported, valid, albedo, hits.cos)
