"""The ground-truth map with its trajectory: float32 positions re-centred on the map's centre (so
neither float16 rounding nor float32 far from the origin blurs it) and tiled levels of detail:
near tiles at full resolution, far ones voxel-downsampled, all within a point budget."""

from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from lidarbench.web.viewer.context import HIDDEN_LABEL
from lidarbench.web.viewer.host import ViewHost
from lidarbench.web.viewer.playback import colour_bar_html, colour_scalar, polyline_segments, scalar_range
from lidarbench.web.viewer.view import View
from scipy.spatial.transform import Rotation

COARSEST_POINTS = 50_000
DEFAULT_MAP_BUDGET = 1_500_000
DETAIL_PER_METRE = 0.002  # wanted voxel (m) per metre of camera distance: 20 m away -> 4 cm
TILE_M = 16.0
CEILING_BAND_M = 0.2
CEILING_SHARE = 0.10

Tile = tuple[int, int]


@dataclass(frozen=True)
class MapLevel:
    voxel: float  # 0 for the full-resolution level
    xyz: np.ndarray  # (N, 3) float32, relative to MapLevels.centre
    colours: np.ndarray  # (N, 3) uint8
    order: np.ndarray  # point indices sorted by tile
    spans: dict[Tile, tuple[int, int]]  # tile -> [start, end) in `order`

    def count(self, tile: Tile) -> int:
        a, b = self.spans.get(tile, (0, 0))
        return b - a

    def tile_points(self, tile: Tile) -> tuple[np.ndarray, np.ndarray]:
        a, b = self.spans.get(tile, (0, 0))
        idx = self.order[a:b]
        return self.xyz[idx], self.colours[idx]


@dataclass(frozen=True)
class MapLevels:
    path: Path
    centre: np.ndarray  # float64, map frame
    levels: tuple[MapLevel, ...]  # finest first
    tiles: tuple[Tile, ...]
    tile_centres: np.ndarray  # (T, 3), relative to centre
    height_range: tuple[float, float] = (0.0, 1.0)  # map-frame z the height colours span
    ceiling: float | None = None  # z (relative to centre) above which a flat ceiling lies, None: no ceiling

    @property
    def points(self) -> int:
        return len(self.levels[0].xyz)

    def plan(self, camera: np.ndarray | None, budget: int) -> dict[Tile, int]:
        """Level per tile: the coarsest whose voxel is still finer than what the camera resolves at
        that tile's distance (camera None: full detail wanted), then the farthest tiles coarsened
        until the total fits the budget."""
        n_levels = len(self.levels)
        if camera is None:
            dist = np.zeros(len(self.tiles))
        else:
            dist = np.linalg.norm(self.tile_centres - np.asarray(camera, dtype=np.float64), axis=1)
        voxels = np.array([lv.voxel for lv in self.levels])
        plan = {}
        for tile, d in zip(self.tiles, dist, strict=True):
            plan[tile] = int(np.flatnonzero(voxels <= max(d - TILE_M / 2, 0.0) * DETAIL_PER_METRE).max())
        total = sum(self.levels[lvl].count(t) for t, lvl in plan.items())
        far_first = [self.tiles[i] for i in np.argsort(-dist, kind="stable")]
        while total > budget:
            changed = False
            for tile in far_first:
                if total <= budget:
                    break
                lvl = plan[tile]
                if lvl < n_levels - 1:
                    total -= self.levels[lvl].count(tile) - self.levels[lvl + 1].count(tile)
                    plan[tile] = lvl + 1
                    changed = True
            if not changed:
                break
        return plan


def _voxel_downsample(xyz: np.ndarray, voxel: float) -> np.ndarray:
    """Indices of one point per occupied voxel (the first), in numpy to keep open3d optional here."""
    keys = np.floor(xyz / voxel).astype(np.int64)
    keys -= keys.min(axis=0)
    span = keys.max(axis=0) + 1
    flat = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]
    _, first = np.unique(flat, return_index=True)
    return np.sort(first)


def _tile_keys(xyz: np.ndarray) -> np.ndarray:
    ij = np.floor(xyz[:, :2] / TILE_M).astype(np.int64)
    return ij[:, 0] * 1_000_003 + ij[:, 1]


def _level(voxel: float, xyz: np.ndarray, colours: np.ndarray) -> MapLevel:
    keys = _tile_keys(xyz)
    order = np.argsort(keys, kind="stable")
    sorted_keys = keys[order]
    uniq, starts = np.unique(sorted_keys, return_index=True)
    ends = np.append(starts[1:], len(order))
    ij = np.floor(xyz[order[starts], :2] / TILE_M).astype(np.int64)
    spans = {(int(i), int(j)): (int(a), int(b)) for (i, j), a, b in zip(ij, starts, ends, strict=True)}
    return MapLevel(voxel, xyz, colours, order, spans)


def read_map_points(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """(N, 3) float64 positions and (N, 3) uint8 colours (or None) of a .pcd/.ply map."""
    from lidarbench.pipeline.pointcloud import read_points_and_colours

    return read_points_and_colours(path)


def build_levels(path: Path, xyz: np.ndarray, colours: np.ndarray | None = None) -> MapLevels:
    """Levels finest first: full resolution, then voxel grids doubling from 5 cm until the
    coarsest has at most COARSEST_POINTS points; each level indexed by 16 m tiles. Coloured by
    height (2nd..98th percentile, the range the colour bar shows); `colours` is accepted for
    callers that read them but not drawn."""
    centre = (xyz.min(axis=0) + xyz.max(axis=0)) / 2
    rel = (xyz - centre).astype(np.float32)
    lo, hi = scalar_range(rel[:, 2])
    colours = colour_scalar(rel[:, 2], lo, hi)
    levels = [_level(0.0, rel, colours)]
    voxel = 0.05
    while len(levels[-1].xyz) > COARSEST_POINTS and voxel < 100:
        idx = _voxel_downsample(rel, voxel)
        if len(idx) < len(levels[-1].xyz):
            levels.append(_level(voxel, rel[idx], colours[idx]))
        voxel *= 2
    tiles = tuple(sorted(levels[0].spans))
    centres = np.array([levels[0].tile_points(t)[0].mean(axis=0) for t in tiles], dtype=np.float64)
    return MapLevels(Path(path), centre, tuple(levels), tiles, centres,
                     (lo + float(centre[2]), hi + float(centre[2])), find_ceiling(rel[:, 2]))


def find_ceiling(z: np.ndarray) -> float | None:
    """The height a flat ceiling starts at: an indoor map's top CEILING_BAND_M holds a large share of its
    points (28% in the twin's lab, against 1-2% per band of the same height on the walls); seen from
    above it is all one sees. None when the top band is not that dense (outdoors, or no ceiling)."""
    if len(z) == 0:
        return None
    top = float(z.max())
    share = float(np.count_nonzero(z > top - CEILING_BAND_M)) / len(z)
    return top - CEILING_BAND_M if share >= CEILING_SHARE else None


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

    def __init__(self, host: ViewHost) -> None:
        super().__init__(host)
        self.levels: MapLevels | None = None
        self.shown: dict[Tile, int] = {}
        self._size: tuple | None = None
        self._counts: dict[Tile, int] = {}  # points drawn per tile
        self.client.camera.on_update(lambda _: self._camera_moved())

    def reset(self) -> None:
        self.mesh_path = None
        self.shown = {}
        self._size = None
        self._counts = {}
        self.levels = None

    @property
    def budget_points(self) -> int:
        return int(self.budget.value) * 1000

    def build_gui(self) -> None:
        gui, ctx = self.client.gui, self.ctx
        assert ctx is not None
        self.info = gui.add_html("")
        self.colour_bar = gui.add_html("")
        # In thousands: the slider's number box is too narrow for seven digits.
        self.budget = gui.add_slider("Map points (thousands)", min=50, max=5_000, step=50,
                                     initial_value=DEFAULT_MAP_BUDGET // 1000)
        self.auto_lod = gui.add_checkbox("Detail by camera distance", True)
        self.point_size = gui.add_slider("Point size", min=0.005, max=0.1, step=0.005, initial_value=0.02)
        self.show_gt = gui.add_checkbox("Ground-truth trajectory", True, visible=not ctx.gt_hidden)
        self.hide_ceiling = gui.add_checkbox("Hide the ceiling", True, visible=False,
                                             hint="leave out the map's flat top layer, so the room shows from above")
        if ctx.gt_hidden:
            gui.add_html(f"<b style='color:#e9a23b'>{HIDDEN_LABEL}</b>")
        for handle, name in ((self.budget, "budget"), (self.auto_lod, "auto_lod"), (self.point_size, "point_size"),
                             (self.hide_ceiling, "hide_ceiling")):
            self.host.layout.bind(handle, f"map.{name}")
        for h in (self.budget, self.auto_lod, self.point_size, self.show_gt, self.hide_ceiling):
            h.on_update(lambda _: self._mark())
        if ctx.files.map is not None:
            try:
                self.levels = self.host.map_levels(Path(ctx.files.map))
            except (OSError, ValueError) as exc:
                ctx.errors.append(str(exc))
        if self.levels is not None:
            self.colour_bar.content = colour_bar_html(*self.levels.height_range, "map height (z)", " m")
        for h in (self.budget, self.auto_lod, self.point_size):
            h.visible = self.levels is not None
        self.hide_ceiling.visible = self.levels is not None and self.levels.ceiling is not None
        self.show_gt.visible = ctx.ground_truth is not None and not ctx.gt_hidden
        self.mesh_path = self.scene_mesh()
        self.show_mesh = gui.add_checkbox("Twin scene mesh", self.levels is None, visible=self.mesh_path is not None)
        self.show_mesh.on_update(lambda _: self._mark())

    def _mark(self) -> None:
        self.mark()

    def _camera_moved(self) -> None:
        if self.active and self.levels is not None and self.auto_lod.value and self._plan() != self.shown:
            self._mark()

    def _plan(self) -> dict[Tile, int]:
        assert self.levels is not None
        camera = np.asarray(self.client.camera.position) if self.auto_lod.value else None
        return self.levels.plan(camera, self.budget_points)

    @property
    def points_shown(self) -> int:
        """Points drawn (after the ceiling cut)."""
        if self.levels is None:
            return 0
        return sum(self._counts.get(t, 0) for t in self.shown)

    def frame_camera(self) -> None:
        if self.levels is not None:
            coarse = self.levels.levels[-1].xyz
            self.look(np.zeros(3), float(np.linalg.norm(coarse.max(axis=0) - coarse.min(axis=0))))
        elif self.ctx is not None and self.ctx.track is not None:
            pos = self._gt_positions()  # no map: the whole path in view
            self.look(pos.mean(axis=0), max(float(np.linalg.norm(pos.max(axis=0) - pos.min(axis=0))) * 0.8, 5.0))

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
            shown = [w for w, ok in (("the ground-truth path", ctx.ground_truth is not None and not ctx.gt_hidden),
                                     ("the twin's scene mesh", self.mesh_path is not None)) if ok]
            self.info.content = ("<i>No built map for this sequence (`lidarbench build-map` writes one)"
                                 + (f"; showing {' and '.join(shown)}" if shown else "") + ".</i>")
        else:
            rendered = self._show(self._plan())
        if self.mesh_path is not None:
            if "mesh" not in self.nodes and self.show_mesh.value:
                self.add_scene_mesh("mesh", self.mesh_path, self._origin())
                rendered = True
            if "mesh" in self.nodes:
                self.nodes["mesh"].visible = bool(self.show_mesh.value)
        self._update_gt(t)
        return rendered

    def _show(self, plan: dict[Tile, int]) -> bool:
        """Send the tiles whose level changed (all of them when the point size changed)."""
        assert self.levels is not None
        size = float(self.point_size.value)
        cut = self.levels.ceiling if self.hide_ceiling.value else None
        look = (size, cut)  # a new point size or ceiling cut sends every tile again
        changed = [tile for tile, lvl in plan.items() if self.shown.get(tile) != lvl or self._size != look]
        for tile in changed:
            name = f"tile/{tile[0]}_{tile[1]}"
            old = self.nodes.pop(name, None)
            if old is not None:
                old.remove()
            xyz, colours = self.levels.levels[plan[tile]].tile_points(tile)
            if cut is not None:
                below = xyz[:, 2] <= cut
                xyz, colours = xyz[below], colours[below]
            self._counts[tile] = len(xyz)
            if len(xyz):
                self.node(name, self.client.scene.add_point_cloud(
                    f"{self.root_name}/{name}", xyz, colours, point_size=size, precision="float32",
                    point_shading="flat"))
        self.shown, self._size = dict(plan), look
        if changed:
            used = np.bincount(list(plan.values()), minlength=len(self.levels.levels))
            mix = ", ".join(f"{n} at {self._voxel_label(i)}" for i, n in enumerate(used) if n)
            self.info.content = (
                f"{self.levels.path.name}: {self.levels.points:,} points in {len(plan)} tiles of {TILE_M:.0f} m; "
                f"showing {self.points_shown:,} ({mix}); re-centred on "
                f"({', '.join(f'{c:.2f}' for c in self.levels.centre)})")
        return bool(changed)

    def _voxel_label(self, index: int) -> str:
        assert self.levels is not None
        voxel = self.levels.levels[index].voxel
        return "full resolution" if voxel == 0 else f"{voxel * 100:.0f} cm"

    def _update_gt(self, t: float) -> None:
        ctx = self.ctx
        assert ctx is not None
        if ctx.ground_truth is None or ctx.track is None or ctx.gt_hidden:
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
