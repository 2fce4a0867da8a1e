"""Procedural, seeded scenes of the TIERS environments (indoor lab, corridor, hall, forest, road).

Each builder lays out the platform's path first (a closed loop, so any duration fits) and then
places walls and objects keeping a clearance from it, which guarantees the trajectory stays in
free space. Albedo values are per-material reflectances used by the lidar intensity model."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from lidarbench.pipeline.twin.config import SceneConfig
from lidarbench.pipeline.twin.meshkit import MeshBuilder
from scipy.interpolate import RegularGridInterpolator
from scipy.spatial import cKDTree

WALL, FLOOR, CEILING, WOOD, METAL, DOOR, SIGN = 0.6, 0.3, 0.7, 0.45, 0.25, 0.35, 0.95
BARK, SOIL, LEAF, ASPHALT, CONCRETE, GLASS = 0.3, 0.2, 0.5, 0.1, 0.55, 0.15


@dataclass(frozen=True)
class Scene:
    """Triangles in the world frame (z up, metres), a closed path for the platform, the ground height."""

    name: str
    vertices: np.ndarray  # (V, 3) float64
    triangles: np.ndarray  # (T, 3) int32
    albedo: np.ndarray  # (T,) float32
    path: np.ndarray  # (N, 2) waypoints of a closed loop (first point not repeated)
    ground: Callable[[np.ndarray], np.ndarray]  # (N, 2) xy -> (N,) ground z

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.vertices.min(0), self.vertices.max(0)


def build_scene(config: SceneConfig) -> Scene:
    builders = {"indoor_lab": _indoor_lab, "corridor": _corridor, "hall": _hall, "forest": _forest, "road": _road}
    return builders[config.name](config, np.random.default_rng(config.seed))


def _flat(xy: np.ndarray) -> np.ndarray:
    return np.zeros(len(xy))


def _loop(rx: float, ry: float, wiggle: float, rng: np.random.Generator, n: int = 72) -> np.ndarray:
    """A smooth random closed curve around the origin (an ellipse with low-order radial harmonics)."""
    theta = np.linspace(0, 2 * np.pi, n, endpoint=False)
    radial = np.ones(n)
    for k in (2, 3, 4):
        radial += wiggle / k * np.cos(k * theta + rng.uniform(0, 2 * np.pi))
    return np.stack([rx * radial * np.cos(theta), ry * radial * np.sin(theta)], 1)


def _stadium(x0: float, x1: float, lane: float, turn: float, step: float = 2.0) -> np.ndarray:
    """Out along y=-lane, a wide U-turn beyond x1, back along y=+lane, a U-turn before x0."""
    out = np.arange(x0, x1, step)
    ang = np.linspace(-np.pi / 2, np.pi / 2, 7)[1:-1]
    far = np.stack([x1 + turn * np.cos(ang), turn * np.sin(ang)], 1)
    near = np.stack([x0 - turn * np.cos(ang), -turn * np.sin(ang)], 1)
    going = np.stack([out, np.full(len(out), -lane)], 1)
    coming = np.stack([out[::-1] + step / 2, np.full(len(out), lane)], 1)
    return np.vstack([going, [[x1, -lane]], far, [[x1, lane]], coming, near])


class _Clearance:
    """Distance from the path (densely resampled closed polyline) for placing objects."""

    def __init__(self, path: np.ndarray) -> None:
        closed = np.vstack([path, path[:1]])
        seg = np.diff(closed, axis=0)
        n = np.maximum(1, (np.linalg.norm(seg, axis=1) / 0.05).astype(int))
        pts = [closed[i] + seg[i] * np.linspace(0, 1, n[i], endpoint=False)[:, None] for i in range(len(seg))]
        self._tree = cKDTree(np.vstack(pts))

    def ok(self, xy: np.ndarray, margin: float) -> bool:
        return bool(self._tree.query(np.asarray(xy)[:2])[0] > margin)


def _room(b: MeshBuilder, x: tuple[float, float], y: tuple[float, float], height: float, t: float = 0.2) -> None:
    (x0, x1), (y0, y1) = x, y
    b.box((x0 - t, y0 - t, -t), (x1 + t, y1 + t, 0.0), FLOOR)
    b.box((x0 - t, y0 - t, height), (x1 + t, y1 + t, height + t), CEILING)
    b.box((x0 - t, y0 - t, 0), (x0, y1 + t, height), WALL)
    b.box((x1, y0 - t, 0), (x1 + t, y1 + t, height), WALL)
    b.box((x0, y0 - t, 0), (x1, y0, height), WALL)
    b.box((x0, y1, 0), (x1, y1 + t, height), WALL)


def _scatter_boxes(
    b: MeshBuilder,
    rng: np.random.Generator,
    clear: _Clearance,
    count: int,
    area: tuple[tuple[float, float], tuple[float, float]],
    sizes: list[tuple[float, float, float]],
    margin: float,
    albedos: tuple[float, ...] = (WOOD, METAL, WALL),
) -> None:
    (x0, x1), (y0, y1) = area
    placed, tries = 0, 0
    while placed < count and tries < count * 30:
        tries += 1
        size = np.array(sizes[rng.integers(len(sizes))]) * rng.uniform(0.8, 1.2, 3)
        center = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1), size[2] / 2])
        if not clear.ok(center, margin + np.hypot(size[0], size[1]) / 2):
            continue
        b.rotated_box(center, size, rng.uniform(0, np.pi), float(rng.choice(albedos)))
        placed += 1


FURNITURE = [(1.6, 0.8, 0.75), (0.5, 0.5, 0.9), (0.4, 1.8, 2.0), (1.2, 0.6, 1.1), (0.9, 0.9, 0.5)]


def _indoor_lab(cfg: SceneConfig, rng: np.random.Generator) -> Scene:
    s = cfg.size_scale
    path = _loop(4.5 * s, 2.8 * s, 0.08, rng)
    clear, b = _Clearance(path), MeshBuilder()
    hx, hy = 7.0 * s, 5.0 * s
    _room(b, (-hx, hx), (-hy, hy), 3.0)
    _scatter_boxes(b, rng, clear, int(16 * cfg.clutter), ((-hx + 0.5, hx - 0.5), (-hy + 0.5, hy - 0.5)), FURNITURE, 0.9)
    for _ in range(int(3 * cfg.clutter) + 1):
        xy = rng.uniform([-hx + 1, -hy + 1], [hx - 1, hy - 1])
        if clear.ok(xy, 1.2):
            b.cylinder(np.array([*xy, 0.0]), np.array([0, 0, 1.0]), 0.25, 3.0, CONCRETE)
    for x in np.arange(-hx + 1.5, hx, 3.0):  # ceiling lamps break the flat ceiling
        b.box((x - 0.6, -0.15, 2.85), (x + 0.6, 0.15, 3.0), SIGN)
    b.box((hx - 0.05, -1.0, 1.0), (hx, 1.0, 2.0), SIGN)  # a whiteboard: high-reflectivity target
    return Scene("indoor_lab", *b.arrays(), path, _flat)


def _wall_with_openings(
    b: MeshBuilder, y: float, side: int, x0: float, x1: float, rng: np.random.Generator, height: float
) -> None:
    """A corridor wall at `y` (facing the corridor from `side` = +1 or -1) with doors and alcoves."""
    x, t = x0, 0.2
    while x < x1:
        solid = rng.uniform(2.0, 6.0)
        end = min(x + solid, x1)
        b.box((x, min(y, y + side * t), 0), (end, max(y, y + side * t), height), WALL)
        x = end
        if x >= x1 - 3:
            continue
        if rng.uniform() < 0.65:  # a door: shallow recess, lintel, door leaf
            w, d = 1.0, 0.25
            yb = y + side * d
            b.box((x, min(yb, yb + side * 0.05), 0), (x + w, max(yb, yb + side * 0.05), 2.1), DOOR)
            b.box((x, min(y, yb), 2.1), (x + w, max(y, yb), height), WALL)
            for xs in (x, x + w):
                b.box((xs - 0.02, min(y, yb), 0), (xs + 0.02, max(y, yb), 2.1), METAL)
        else:  # an alcove or side opening
            w, d = rng.uniform(1.5, 3.0), rng.uniform(0.8, 2.0)
            yb = y + side * d
            b.box((x, min(yb, yb + side * t), 0), (x + w, max(yb, yb + side * t), height), WALL)
            b.box((x - t, min(y, yb), 0), (x, max(y, yb), height), WALL)
            b.box((x + w, min(y, yb), 0), (x + w + t, max(y, yb), height), WALL)
            b.box((x, min(y, yb), height - 0.4), (x + w, max(y, yb), height), CEILING)
            if rng.uniform() < 0.5:
                b.rotated_box(np.array([x + w / 2, yb - side * 0.3, 0.5]), np.array([0.8, 0.4, 1.0]), 0.0, METAL)
        x += w


def _corridor(cfg: SceneConfig, rng: np.random.Generator) -> Scene:
    length, half, height = 60.0 * cfg.size_scale, 1.3, 2.8
    path = _stadium(-1.0, length + 1.0, 0.3, 1.5)
    b = MeshBuilder()
    b.box((-6, -3, -0.2), (length + 6, 3, 0), FLOOR)
    b.box((0, -half, height), (length, half, height + 0.2), CEILING)
    for side in (-1, 1):
        _wall_with_openings(b, side * half, side, 0.0, length, rng, height)
    for x0 in (-5.0, length):  # turning rooms at both ends
        b.box((x0, -2.8, 0), (x0 + 5, -2.5, height), WALL)
        b.box((x0, 2.5, 0), (x0 + 5, 2.8, height), WALL)
        b.box((x0, -2.8, height), (x0 + 5, 2.8, height + 0.2), CEILING)
        b.box((x0, -2.5, 0), (x0 + 5, -half, 0.01), FLOOR)
        b.rotated_box(np.array([x0 + 2.5, 2.1, 0.45]), np.array([1.2, 0.6, 0.9]), 0.0, WOOD)
    b.box((-5.2, -2.8, 0), (-5.0, 2.8, height), WALL)
    b.box((length + 5.0, -2.8, 0), (length + 5.2, 2.8, height), WALL)
    x = rng.uniform(2.0, 6.0)
    while x < length - 1:  # beams and ducts across the ceiling: along-track structure for scan matching
        depth = rng.uniform(0.2, 0.45)
        b.box((x, -half, height - depth), (x + rng.uniform(0.2, 0.5), half, height), CONCRETE)
        x += rng.uniform(4.0, 9.0)
    for x in np.arange(1.0, length, 2.5):  # ceiling lamps and wall-mounted clutter along the way
        b.box((x, -0.2, height - 0.08), (x + 0.6, 0.2, height), SIGN)
        if rng.uniform() < 0.4 * cfg.clutter:
            side = rng.choice([-1, 1])
            size = np.array([rng.uniform(0.4, 1.5), rng.uniform(0.1, 0.25), rng.uniform(0.4, 1.6)])
            b.rotated_box(np.array([x + 1.2, side * (half - size[1] / 2), size[2] / 2]), size, 0.0, METAL)
    return Scene("corridor", *b.arrays(), path, _flat)


def _hall(cfg: SceneConfig, rng: np.random.Generator) -> Scene:
    s = cfg.size_scale
    hx, hy, height = 20.0 * s, 15.0 * s, 10.0
    path = _loop(13.0 * s, 9.0 * s, 0.1, rng)
    clear, b = _Clearance(path), MeshBuilder()
    _room(b, (-hx, hx), (-hy, hy), height)
    for x in np.arange(-hx + 4, hx - 1, 8.0):
        for y in np.arange(-hy + 3.5, hy - 1, 7.0):
            if clear.ok((x, y), 1.6):
                b.box((x - 0.4, y - 0.4, 0), (x + 0.4, y + 0.4, height), CONCRETE)
    crates = [(1.2, 1.0, 1.0), (2.4, 1.2, 2.4), (0.8, 0.8, 1.8), (4.0, 2.0, 3.0)]
    _scatter_boxes(b, rng, clear, int(25 * cfg.clutter), ((-hx + 1, hx - 1), (-hy + 1, hy - 1)), crates, 1.2)
    b.box((-hx, hy - 4, 4.0), (hx, hy, 4.3), CONCRETE)  # mezzanine along one wall
    for x in np.arange(-hx + 2, hx, 4.0):
        b.box((x - 0.1, hy - 4.1, 4.3), (x + 0.1, hy - 4.0, 5.3), METAL)
    return Scene("hall", *b.arrays(), path, _flat)


def _terrain(rng: np.random.Generator, half: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    xs = np.arange(-half, half + 0.25, 0.5)
    gx, gy = np.meshgrid(xs, xs)
    z = np.zeros_like(gx)
    for wavelength, amp in ((23.0, 0.35), (9.0, 0.15), (3.5, 0.05)):
        k = 2 * np.pi / wavelength
        a, p = rng.uniform(0, np.pi), rng.uniform(0, 2 * np.pi, 2)
        z += amp * np.sin(k * (np.cos(a) * gx + np.sin(a) * gy) + p[0]) * np.cos(k * gy * 0.7 + p[1])
    z += rng.normal(0, 0.015, z.shape)  # roots and litter roughness
    return xs, xs, z


def _forest(cfg: SceneConfig, rng: np.random.Generator) -> Scene:
    s = cfg.size_scale
    half = 30.0 * s
    path = _loop(14.0 * s, 11.0 * s, 0.15, rng)
    clear, b = _Clearance(path), MeshBuilder()
    xs, ys, z = _terrain(rng, half)
    b.height_field(xs, ys, z, SOIL)
    ground_grid = RegularGridInterpolator((ys, xs), z, bounds_error=False, fill_value=0.0)

    def ground(xy: np.ndarray) -> np.ndarray:
        return ground_grid(np.asarray(xy)[:, ::-1])

    n_trunks = int(0.12 * (2 * half) ** 2 * cfg.clutter)
    for _ in range(n_trunks):
        xy = rng.uniform(-half + 1, half - 1, 2)
        radius = float(np.clip(rng.lognormal(np.log(0.16), 0.4), 0.06, 0.5))
        if not clear.ok(xy, 1.0 + radius):
            continue
        lean = np.radians(rng.uniform(0, 10))
        azim = rng.uniform(0, 2 * np.pi)
        axis = np.array([np.sin(lean) * np.cos(azim), np.sin(lean) * np.sin(azim), np.cos(lean)])
        base = np.array([*xy, float(ground(xy[None])[0]) - 0.2])
        b.cylinder(base, axis, radius, rng.uniform(8, 18), BARK, segments=12)
    for _ in range(int(500 * s * s * cfg.clutter)):  # undergrowth: tilted small boxes near the ground
        xy = rng.uniform(-half + 1, half - 1, 2)
        size = rng.uniform(0.1, 0.6, 3) * np.array([1, 1, 1.5])
        if not clear.ok(xy, 0.7 + size.max()):
            continue
        tilt = _small_tilt(rng, 0.4)
        center = np.array([*xy, float(ground(xy[None])[0]) + size[2] * 0.4])
        b.rotated_box(center, size, rng.uniform(0, np.pi), LEAF, tilt)
    return Scene("forest", *b.arrays(), path, ground)


def _small_tilt(rng: np.random.Generator, max_rad: float) -> np.ndarray:
    ax, ay = rng.uniform(-max_rad, max_rad, 2)
    rx = np.array([[1, 0, 0], [0, np.cos(ax), -np.sin(ax)], [0, np.sin(ax), np.cos(ax)]])
    ry = np.array([[np.cos(ay), 0, np.sin(ay)], [0, 1, 0], [-np.sin(ay), 0, np.cos(ay)]])
    return rx @ ry


def _road(cfg: SceneConfig, rng: np.random.Generator) -> Scene:
    length = 160.0 * cfg.size_scale
    path = _stadium(0.0, length, 1.0, 2.5)
    b = MeshBuilder()
    b.box((-30, -3.5, -0.1), (length + 30, 3.5, 0.0), ASPHALT)
    for side in (-1, 1):
        b.box((-30, min(side * 3.5, side * 40), -0.1), (length + 30, max(side * 3.5, side * 40), 0.15), CONCRETE)
        x = -25.0
        while x < length + 25:
            w, d, h = rng.uniform(10, 25), rng.uniform(8, 15), rng.uniform(6, 20)
            y0 = side * rng.uniform(9, 12)
            b.box(
                (x, min(y0, y0 + side * d), 0),
                (x + w, max(y0, y0 + side * d), h),
                float(rng.choice([CONCRETE, WALL, GLASS])),
            )
            x += w + rng.uniform(2, 8)
        for x in np.arange(rng.uniform(0, 10), length, rng.uniform(15, 25)):
            b.cylinder(np.array([x, side * 4.5, 0.0]), np.array([0, 0, 1.0]), 0.12, rng.uniform(6, 8), METAL, 10)
            b.box((x - 0.3, side * 4.4 - 0.02, 2.0), (x + 0.3, side * 4.4 + 0.02, 2.6), SIGN)
        for x in np.arange(5.0, length - 5, 9.0):
            if rng.uniform() < 0.35 * cfg.clutter:
                b.rotated_box(np.array([x, side * 3.0 * 1.0, 0.75]), np.array([4.2, 1.8, 1.5]), 0.0, METAL)
    for x0 in (-14.0, length + 14.0):  # facades closing the road beyond the turning areas
        b.box((x0 - 0.3, -9, 0), (x0 + 0.3, 9, 12), CONCRETE)
    return Scene("road", *b.arrays(), path, _flat)
