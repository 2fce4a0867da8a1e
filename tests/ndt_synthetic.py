"""A ray-cast synthetic scene (room + corridor with pillars and boxes) for NDT tests and the
ndt_vs_pcl bench when no digital-twin bag is at hand: exact poses, lidar-like scans, a map."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from lidarbench.pipeline.geometry import ypr_matrix


@dataclass(frozen=True)
class LidarPattern:
    """A spinning lidar: `rings` beams evenly over `vfov_deg` (centred on the horizon) and
    `columns` azimuth steps. The default is an Ouster OS0-128 (90 deg, 2048 columns)."""

    rings: int = 128
    columns: int = 2048
    vfov_deg: float = 90.0
    max_range: float = 50.0

    def directions(self) -> np.ndarray:
        elev = np.radians(np.linspace(-self.vfov_deg / 2, self.vfov_deg / 2, self.rings))
        azim = np.linspace(0.0, 2 * np.pi, self.columns, endpoint=False)
        el, az = np.meshgrid(elev, azim, indexing="ij")
        return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1).reshape(-1, 3)


SCENE_SHIFT = (0.37, 0.21, 0.13)


def _box(o3d: object, lo: tuple[float, float, float], hi: tuple[float, float, float]) -> object:
    size = np.subtract(hi, lo)
    box = o3d.geometry.TriangleMesh.create_box(*size)  # type: ignore[attr-defined]
    box.translate(lo)
    return box


def scene_mesh() -> object:
    """A 20 x 12 x 4 m room opening into a 3 m wide, 16 m long corridor, with pillars, boxes and
    a slanted panel so that every direction and rotation is constrained."""
    import open3d as o3d

    t = 0.2
    parts = [
        ((-10, -6, -t), (10, 6, 0)),  # floor
        ((-10, -6, 4), (10, 6, 4 + t)),  # ceiling
        ((-10 - t, -6, 0), (-10, 6, 4)),
        ((-10, -6 - t, 0), (10, -6, 4)),
        ((-10, 6, 0), (10, 6 + t, 4)),
        ((10, -6, 0), (10 + t, -1.5, 4)),  # east wall with the corridor opening
        ((10, 1.5, 0), (10 + t, 6, 4)),
        ((10, -1.5 - t, -t), (26, -1.5, 3)),  # corridor walls, floor, ceiling, end
        ((10, 1.5, -t), (26, 1.5 + t, 3)),
        ((10, -1.5, -t), (26, 1.5, 0)),
        ((10, -1.5, 3), (26, 1.5, 3 + t)),
        ((26, -1.5, 0), (26 + t, 1.5, 3)),
        ((-6, -3, 0), (-5.4, -2.4, 4)),  # pillars
        ((-1, 2.5, 0), (-0.4, 3.1, 4)),
        ((4, -3.5, 0), (4.6, -2.9, 4)),
        ((-8, 3, 0), (-6.5, 5, 1.2)),  # boxes
        ((1, -5, 0), (3, -4, 0.8)),
        ((6, 3.5, 0), (7, 5.5, 2.0)),
        ((14, 0.8, 0), (15, 1.5, 1.0)),  # corridor cabinets break its symmetry
        ((19, -1.5, 0), (20.5, -0.9, 1.8)),
        ((23, 0.5, 0), (23.4, 1.5, 2.2)),
    ]
    mesh = o3d.geometry.TriangleMesh()
    for lo, hi in parts:
        mesh += _box(o3d, lo, hi)
    panel = _box(o3d, (0, 0, 0), (2.5, 0.1, 1.5))
    panel.rotate(ypr_matrix(0, 0, 0, 0.6, 0.3, 0.2)[:3, :3], center=(0, 0, 0))
    panel.translate((-3.0, -4.5, 0.8))
    mesh += panel
    # off the cell grid: walls exactly on cell faces would be a degenerate special case
    mesh.translate(SCENE_SHIFT)
    mesh.compute_triangle_normals()
    return mesh


class SyntheticScene:
    """Ray casting into scene_mesh() (or a given legacy TriangleMesh)."""

    def __init__(self, mesh: object | None = None) -> None:
        import open3d as o3d

        self.mesh = mesh if mesh is not None else scene_mesh()
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(self.mesh))

    def cast(self, rays: np.ndarray) -> np.ndarray:
        """Distance along each ray (N, 6: origin, unit direction) to the first hit, inf on a miss."""
        import open3d as o3d

        return self._scene.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))["t_hit"].numpy().astype(np.float64)

    def scan(
        self,
        pose: np.ndarray,
        pattern: LidarPattern = LidarPattern(),
        range_noise: float = 0.0,
        rng: np.random.Generator | None = None,
    ) -> np.ndarray:
        """Points (N, 3) in the sensor frame of a lidar at `pose` (4x4, sensor to scene); misses
        are dropped; range_noise (m, 1 sigma) is added along each beam."""
        import open3d as o3d

        dirs_s = pattern.directions()
        dirs_w = dirs_s @ pose[:3, :3].T
        rays = np.hstack([np.broadcast_to(pose[:3, 3], dirs_w.shape), dirs_w]).astype(np.float32)
        hit = self._scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().astype(np.float64)
        ok = np.isfinite(hit) & (hit < pattern.max_range)
        r = hit[ok]
        if range_noise > 0:
            r = r + (rng or np.random.default_rng(0)).normal(0.0, range_noise, len(r))
        return dirs_s[ok] * r[:, None]

    def map_points(self, viewpoints: list[np.ndarray], pattern: LidarPattern = LidarPattern(), voxel: float = 0.05,
                   range_noise: float = 0.0, rng: np.random.Generator | None = None) -> np.ndarray:
        """A prior map: scans from the given poses merged in the scene frame, voxel-thinned."""
        from lidarbench.pipeline.ndt import NdtConfig, preprocess_scan

        clouds = []
        for pose in viewpoints:
            pts = self.scan(pose, pattern, range_noise, rng)
            clouds.append(pts @ pose[:3, :3].T + pose[:3, 3])
        merged = np.ascontiguousarray(np.vstack(clouds))
        return preprocess_scan(merged, NdtConfig(scan_voxel=voxel)) if voxel > 0 else merged


def default_viewpoints() -> list[np.ndarray]:
    """Mapping poses spread over the room and the corridor, 1.2 m above the floor."""
    spots = [(-7, -3), (-7, 3), (-2, 0), (2, -3), (3, 3), (7, 0), (12, 0), (17, 0), (22, 0), (25, 0)]
    sx, sy, sz = SCENE_SHIFT
    return [ypr_matrix(x + sx, y + sy, 1.2 + sz, 0.0, 0.0, 0.0) for x, y in spots]


def trajectory(n: int, rate_hz: float = 10.0, speed: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Stamps (n,) and poses (n, 4, 4) along a gentle S-curve through the room towards the corridor."""
    stamps = np.arange(n) / rate_hz
    s = stamps * speed
    x = -6.0 + s + SCENE_SHIFT[0]
    y = 1.5 * np.sin(s / 3.0) + SCENE_SHIFT[1]
    yaw = np.arctan2(1.5 / 3.0 * np.cos(s / 3.0), 1.0)
    poses = np.stack([ypr_matrix(xi, yi, 1.1 + SCENE_SHIFT[2] + 0.05 * np.sin(si), ya, 0.02 * np.sin(si), 0.01)
                      for xi, yi, ya, si in zip(x, y, yaw, s, strict=True)])
    return stamps, poses
