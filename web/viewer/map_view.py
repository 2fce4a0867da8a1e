"""The ground-truth map with its trajectory: float32 positions re-centred on the map's centre (so
neither float16 rounding nor float32 far from the origin blurs it) and levels of detail picked by
the camera's distance within a point budget."""

from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from web.viewer.playback import colour_scalar, polyline_segments
from web.viewer.view import View

COARSEST_POINTS = 50_000
DEFAULT_MAP_BUDGET = 1_500_000
DETAIL_PER_METRE = 0.002  # wanted voxel (m) per metre of camera distance: 20 m away -> 4 cm


@dataclass(frozen=True)
class MapLevel:
    voxel: float  # 0 for the full-resolution level
    xyz: np.ndarray  # (N, 3) float32, relative to MapLevels.centre
    colours: np.ndarray  # (N, 3) uint8


@dataclass(frozen=True)
class MapLevels:
    path: Path
    centre: np.ndarray  # float64, map frame
    levels: tuple[MapLevel, ...]  # finest first

    @property
    def points(self) -> int:
        return len(self.levels[0].xyz)

    def choose(self, camera_distance: float, budget: int) -> int:
        """Index of the level to show: the coarsest whose voxel is still finer than what the camera
        distance can resolve, or else the finest level that fits the point budget."""
        wanted = camera_distance * DETAIL_PER_METRE
        ideal = max(i for i, lv in enumerate(self.levels) if lv.voxel <= wanted or i == 0)
        for i in range(ideal, len(self.levels)):
            if len(self.levels[i].xyz) <= budget:
                return i
        return len(self.levels) - 1


def _voxel_downsample(xyz: np.ndarray, voxel: float) -> np.ndarray:
    """Indices of one point per occupied voxel (the first), in numpy to keep open3d optional here."""
    keys = np.floor(xyz / voxel).astype(np.int64)
    keys -= keys.min(axis=0)
    span = keys.max(axis=0) + 1
    flat = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]
    _, first = np.unique(flat, return_index=True)
    return np.sort(first)


def read_map_points(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """(N, 3) float64 positions and (N, 3) uint8 colours (or None) of a .pcd/.ply map."""
    import open3d as o3d

    cloud = o3d.io.read_point_cloud(str(path))
    xyz = np.asarray(cloud.points, dtype=np.float64)
    if len(xyz) == 0:
        raise ValueError(f"{path}: map has no points (or open3d cannot read it)")
    colours = (np.asarray(cloud.colors) * 255).astype(np.uint8) if cloud.has_colors() else None
    return xyz, colours


def build_levels(path: Path, xyz: np.ndarray, colours: np.ndarray | None = None) -> MapLevels:
    """Levels finest first: full resolution, then voxel grids doubling from 5 cm until the
    coarsest has at most COARSEST_POINTS points. Colours: the map's own, else height."""
    centre = (xyz.min(axis=0) + xyz.max(axis=0)) / 2
    rel = (xyz - centre).astype(np.float32)
    if colours is None:
        colours = colour_scalar(rel[:, 2])
    levels = [MapLevel(0.0, rel, colours)]
    voxel = 0.05
    while len(levels[-1].xyz) > COARSEST_POINTS and voxel < 100:
        idx = _voxel_downsample(rel, voxel)
        if len(idx) < len(levels[-1].xyz):
            levels.append(MapLevel(voxel, rel[idx], colours[idx]))
        voxel *= 2
    return MapLevels(Path(path), centre, tuple(levels))


class MapCache:
    """Levels per map file, shared by the tabs of one process (read-only once built)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._items: dict[tuple[str, float], MapLevels] = {}

    def get(self, path: Path) -> MapLevels:
        key = (str(path), path.stat().st_mtime)
        with self._lock:
            if key not in self._items:
                xyz, colours = read_map_points(path)
                self._items = {key: build_levels(path, xyz, colours)}  # keep one map
            return self._items[key]


class MapView(View):
    title = "Map"
    root_name = "/map"

    def __init__(self, session: Any) -> None:
        super().__init__(session)
        self.levels: MapLevels | None = None
        self.level_index: int | None = None
        self._shown: tuple | None = None
        self.client.camera.on_update(lambda _: self._camera_moved())

    def build_gui(self) -> None:
        gui, ctx = self.client.gui, self.ctx
        assert ctx is not None
        self.info = gui.add_html("")
        self.budget = gui.add_slider("Map point budget", min=50_000, max=5_000_000, step=50_000,
                                     initial_value=DEFAULT_MAP_BUDGET)
        self.auto_lod = gui.add_checkbox("Detail by camera distance", True)
        self.point_size = gui.add_slider("Point size", min=0.005, max=0.1, step=0.005, initial_value=0.02)
        self.show_gt = gui.add_checkbox("Ground-truth trajectory", True)
        for h in (self.budget, self.auto_lod, self.point_size, self.show_gt):
            h.on_update(lambda _: self._mark())
        self._shown = None
        self.levels = None
        if ctx.files.map is not None:
            try:
                self.levels = self.session.app.maps.get(Path(ctx.files.map))
            except (OSError, ValueError) as exc:
                ctx.errors.append(str(exc))

    def _mark(self) -> None:
        self._shown = None
        self.session._dirty = True
        self.session._wake.set()

    def _camera_moved(self) -> None:
        if self.active and self.levels is not None and self.auto_lod.value:
            if self._choose() != self.level_index:
                self._mark()

    def _camera_distance(self) -> float:
        cam = self.client.camera
        centre = np.zeros(3) if self.root is None else np.asarray(self.root.position)
        return float(np.linalg.norm(np.asarray(cam.position) - centre))

    def _choose(self) -> int:
        assert self.levels is not None
        distance = self._camera_distance() if self.auto_lod.value else 0.0
        return self.levels.choose(distance, int(self.budget.value))

    def frame_camera(self) -> None:
        if self.levels is not None:
            coarse = self.levels.levels[-1].xyz
            self.look(np.zeros(3), float(np.linalg.norm(coarse.max(axis=0) - coarse.min(axis=0))))
        elif self.ctx is not None and self.ctx.track is not None:
            self.look(self._gt_positions().mean(axis=0), 20.0)

    def _origin(self) -> np.ndarray:
        """Map frame -> scene: the map centre sits at the scene origin."""
        return self.levels.centre if self.levels is not None else np.zeros(3)

    def _gt_positions(self) -> np.ndarray:
        ctx = self.ctx
        assert ctx is not None and ctx.track is not None
        return ctx.track.positions + ctx.track.origin - self._origin()

    def update(self, t: float) -> bool:
        ctx = self.ctx
        if ctx is None:
            return False
        rendered = False
        if self.levels is None:
            self.info.content = "<i>No built map for this sequence (build-map writes one).</i>"
        else:
            index = self._choose()
            state = (index, self.point_size.value)
            if state != self._shown:
                self._show_level(index)
                self._shown = state
                rendered = True
        self._update_gt(t)
        return rendered

    def _show_level(self, index: int) -> None:
        assert self.levels is not None
        level = self.levels.levels[index]
        old = self.nodes.pop("points", None)
        if old is not None:
            old.remove()
        self.node("points", self.client.scene.add_point_cloud(
            f"{self.root_name}/points", level.xyz, level.colours, point_size=float(self.point_size.value),
            precision="float32", point_shading="flat"))
        self.level_index = index
        voxel = "full resolution" if level.voxel == 0 else f"{level.voxel * 100:.0f} cm voxels"
        self.info.content = (f"{self.levels.path.name}: {self.levels.points:,} points; showing level {index} "
                             f"({voxel}, {len(level.xyz):,} points); re-centred on "
                             f"({', '.join(f'{c:.2f}' for c in self.levels.centre)})")

    def _update_gt(self, t: float) -> None:
        ctx = self.ctx
        assert ctx is not None
        if ctx.ground_truth is None or ctx.track is None:
            return
        if "gt" not in self.nodes:
            pts = self._gt_positions()
            step = max(1, len(pts) // 5000)
            pts = pts[::step]
            colours = colour_scalar(np.linspace(0, 1, len(pts)), 0.0, 1.0)
            seg_colours = np.stack([colours[:-1], colours[1:]], axis=1) if len(pts) > 1 else (255, 255, 255)
            self.node("gt", self.client.scene.add_line_segments(
                f"{self.root_name}/gt", polyline_segments(pts), seg_colours, thickness=3.0,
                thickness_units="screen"))
            self.node("platform", self.client.scene.add_frame(f"{self.root_name}/platform", axes_length=0.5,
                                                              axes_radius=0.02))
        self.nodes["gt"].visible = bool(self.show_gt.value)
        pose = ctx.track.pose(t)
        x, y, z, w = Rotation.from_matrix(pose[:3, :3]).as_quat()
        self.nodes["platform"].position = tuple(pose[:3, 3] + ctx.track.origin - self._origin())
        self.nodes["platform"].wxyz = (w, x, y, z)
