"""Building blocks for procedural scenes: boxes, cylinders, height fields, with a reflectance
(albedo in [0, 1]) per triangle so the lidar models can return intensity and reflectivity."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

_BOX_TRIANGLES = np.array(
    [[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
     [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]],
    dtype=np.int32,
)  # fmt: skip


@dataclass
class MeshBuilder:
    """Accumulates triangles; `mesh()` returns the arrays once at the end (cheaper than open3d `+=`)."""

    _vertices: list[np.ndarray] = field(default_factory=list)
    _triangles: list[np.ndarray] = field(default_factory=list)
    _albedo: list[np.ndarray] = field(default_factory=list)
    _count: int = 0

    def add(self, vertices: np.ndarray, triangles: np.ndarray, albedo: float) -> None:
        self._vertices.append(np.asarray(vertices, dtype=np.float64))
        self._triangles.append(np.asarray(triangles, dtype=np.int32) + self._count)
        self._albedo.append(np.full(len(triangles), albedo, dtype=np.float32))
        self._count += len(vertices)

    def box(self, lo: tuple[float, float, float], hi: tuple[float, float, float], albedo: float) -> None:
        (x0, y0, z0), (x1, y1, z1) = lo, hi
        v = np.array(
            [[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0],
             [x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]]
        )  # fmt: skip
        self.add(v, _BOX_TRIANGLES, albedo)

    def rotated_box(
        self, center: np.ndarray, size: np.ndarray, yaw: float, albedo: float, tilt: np.ndarray | None = None
    ) -> None:
        """A box of `size` centred at `center`, turned by `yaw` about z (and optionally a rotation `tilt`)."""
        half = np.asarray(size) / 2
        corners = np.array([[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1],
                            [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]]) * half  # fmt: skip
        c, s = np.cos(yaw), np.sin(yaw)
        rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        if tilt is not None:
            rot = rot @ tilt
        self.add(corners @ rot.T + center, _BOX_TRIANGLES, albedo)

    def cylinder(
        self, base: np.ndarray, axis: np.ndarray, radius: float, height: float, albedo: float, segments: int = 16
    ) -> None:
        """A closed cylinder from `base` along the unit `axis` (used for trunks, pillars, poles)."""
        axis = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
        helper = np.array([1.0, 0, 0]) if abs(axis[0]) < 0.9 else np.array([0, 1.0, 0])
        u = np.cross(axis, helper)
        u /= np.linalg.norm(u)
        w = np.cross(axis, u)
        ang = np.linspace(0, 2 * np.pi, segments, endpoint=False)
        ring = radius * (np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * w)
        bottom, top = base + ring, base + ring + height * axis
        v = np.vstack([bottom, top, base, base + height * axis])
        i = np.arange(segments)
        j = (i + 1) % segments
        n = segments
        tris = np.vstack(
            [
                np.stack([i, j, n + j], 1),
                np.stack([i, n + j, n + i], 1),
                np.stack([np.full(n, 2 * n), j, i], 1),
                np.stack([np.full(n, 2 * n + 1), n + i, n + j], 1),
            ]
        )
        self.add(v, tris, albedo)

    def height_field(self, xs: np.ndarray, ys: np.ndarray, z: np.ndarray, albedo: float) -> None:
        """A terrain surface over the grid xs x ys with heights z[len(ys), len(xs)]."""
        gx, gy = np.meshgrid(xs, ys)
        v = np.stack([gx.ravel(), gy.ravel(), z.ravel()], 1)
        nx = len(xs)
        r, c = np.meshgrid(np.arange(len(ys) - 1), np.arange(nx - 1), indexing="ij")
        a = (r * nx + c).ravel()
        tris = np.vstack([np.stack([a, a + 1, a + nx + 1], 1), np.stack([a, a + nx + 1, a + nx], 1)])
        self.add(v, tris, albedo)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return np.vstack(self._vertices), np.vstack(self._triangles), np.concatenate(self._albedo)


def write_ply(path: Path, vertices: np.ndarray, triangles: np.ndarray, albedo: np.ndarray) -> None:
    """Binary PLY with a per-face `albedo` property (open3d and most viewers read it, ignoring albedo)."""
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment lidarbench digital twin scene (metres, world frame)\n"
        f"element vertex {len(vertices)}\nproperty double x\nproperty double y\nproperty double z\n"
        f"element face {len(triangles)}\nproperty list uchar int vertex_indices\nproperty float albedo\n"
        "end_header\n"
    )
    face = np.zeros(len(triangles), dtype=[("n", "u1"), ("idx", "<i4", (3,)), ("albedo", "<f4")])
    face["n"] = 3
    face["idx"] = triangles
    face["albedo"] = albedo
    with open(path, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(np.ascontiguousarray(vertices, dtype="<f8").tobytes())
        f.write(face.tobytes())
