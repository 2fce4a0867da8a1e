"""Calibration overlay (the paper's Fig. 2): every lidar at one moment in base_link, with a
switch between extrinsic sets and the residual figures of each."""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
from lidarbench.pipeline.calibration.extrinsics import ExtrinsicSet
from lidarbench.web.viewer.host import ViewHost
from lidarbench.web.viewer.playback import Downsampler, prepare_cloud, sensor_colour
from lidarbench.web.viewer.view import View
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

REFERENCE = "OS0"
POINTS_PER_SENSOR = 25_000  # drawn per lidar
REFERENCE_POINTS = 150_000  # of the OS0 for the residual: dense, so the figure measures fit, not spacing
GATE_M = 0.3
NEIGHBOUR_POINTS = 60_000  # of each lidar as the others' target surface
NEIGHBOUR_QUERIES = 8_000  # drawn points per lidar whose distance to the others' surfaces is measured


@dataclass(frozen=True)
class LiveResidual:
    """Nearest-neighbour distance from a sensor's points to the reference's, within GATE_M."""

    median_m: float
    overlap: float
    points: int


@dataclass
class LocalFrame:
    """One lidar message prepared once, in its own sensor frame: what is drawn, the dense cloud the other
    lidars are measured against and its KD-tree (built on first use). Distances are the same in any
    frame, so switching the extrinsic set moves the query points, never rebuilds a tree."""

    drawn: np.ndarray  # (N, 3) float32
    dense: np.ndarray  # (M, 3) float64
    _tree: cKDTree | None = None

    @property
    def tree(self) -> cKDTree:
        if self._tree is None:
            self._tree = cKDTree(self.dense)
        return self._tree


def _moved(points: np.ndarray, m: np.ndarray) -> np.ndarray:
    return np.asarray(points, dtype=np.float64) @ m[:3, :3].T + m[:3, 3]


def nn_residual(reference: LocalFrame | None, points: np.ndarray, to_reference: np.ndarray,
                gate: float = GATE_M) -> LiveResidual:
    """`points` (their sensor frame) mapped by `to_reference` into the reference's frame, against its cloud."""
    if reference is None or len(reference.dense) == 0 or len(points) == 0:
        return LiveResidual(float("nan"), 0.0, len(points))
    d, _ = reference.tree.query(_moved(points, to_reference), distance_upper_bound=gate)
    ok = np.isfinite(d)
    return LiveResidual(float(np.median(d[ok])) if ok.any() else float("nan"), float(ok.mean()), len(points))


@dataclass(frozen=True)
class NeighbourResidual:
    """How far a lidar's drawn points lie from the other lidars' surfaces: per point, the plane of the
    8 nearest points of the closest other cloud (within GATE_M); the median of those distances.
    Point to plane, so the figure measures the fit and not the other cloud's point spacing."""

    median_m: float
    overlap: float  # share of the points with another cloud within GATE_M
    points: int


def _plane_distances(tree: cKDTree, data: np.ndarray, pts: np.ndarray, k: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """(nearest distance, point-to-plane distance) of pts to the cloud in `tree`; inf where no k
    neighbours lie within GATE_M."""
    d, idx = tree.query(pts, k=k, distance_upper_bound=GATE_M)
    ok = np.isfinite(d).all(axis=1)
    near = np.where(ok, d[:, 0], np.inf)
    plane = np.full(len(pts), np.inf)
    if ok.any():
        nb = data[idx[ok]]  # (M, k, 3)
        centre = nb.mean(axis=1)
        rel = nb - centre[:, None, :]
        _, vecs = np.linalg.eigh(np.einsum("mki,mkj->mij", rel, rel))
        normal = vecs[:, :, 0]  # the smallest eigenvalue's vector
        plane[ok] = np.abs(np.einsum("mi,mi->m", pts[ok] - centre, normal))
    return near, plane


def queries(frame: LocalFrame) -> np.ndarray:
    """The drawn points whose distances the table reports (at most NEIGHBOUR_QUERIES, float64): the drawn
    points are a random subset already, so every n-th is one too."""
    step = max(1, len(frame.drawn) // NEIGHBOUR_QUERIES)
    return np.asarray(frame.drawn[::step], dtype=np.float64)


def neighbour_residuals(frames: dict[str, LocalFrame],
                        extrinsics: dict[str, np.ndarray]) -> dict[str, NeighbourResidual]:
    """Each lidar's drawn points against the dense clouds of all the others (see NeighbourResidual), with
    the lidars placed by `extrinsics` (sensor -> base_link). The closest other cloud of a point is found
    with one nearest-neighbour query per cloud; only that cloud's 8 neighbours and plane are computed
    (a third of the plane fits of querying every cloud for 8, the cost of this table)."""
    out = {}
    for key, frame in frames.items():
        pts = queries(frame)
        others = [o for o in frames if o != key and len(frames[o].dense) >= 8]
        plane = np.full(len(pts), np.inf)
        if len(pts) and others:
            moved = {o: _moved(pts, np.linalg.inv(extrinsics[o]) @ extrinsics[key]) for o in others}
            nearest = np.stack([frames[o].tree.query(moved[o], distance_upper_bound=GATE_M)[0] for o in others])
            best = np.argmin(nearest, axis=0)
            for i, other in enumerate(others):
                mine = (best == i) & np.isfinite(nearest[i])
                if mine.any():
                    plane[mine] = _plane_distances(frames[other].tree, frames[other].dense, moved[other][mine])[1]
        ok = np.isfinite(plane)
        out[key] = NeighbourResidual(float(np.median(plane[ok])) if ok.any() else float("nan"),
                                     float(ok.mean()) if len(ok) else 0.0, len(pts))
    return out


def difference(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(translation cm, rotation deg) between two extrinsics."""
    delta = np.linalg.inv(b) @ a
    return (float(np.linalg.norm(a[:3, 3] - b[:3, 3]) * 100),
            float(np.degrees(np.linalg.norm(Rotation.from_matrix(delta[:3, :3]).as_rotvec()))))


class CalibrationView(View):
    title = "Calibration"
    root_name = "/calib"

    def __init__(self, host: ViewHost) -> None:
        super().__init__(host)
        self.sampler = Downsampler(seed=7)
        self._rendered: tuple | None = None
        self.residuals: dict[str, LiveResidual] = {}
        self.neighbours: dict[str, NeighbourResidual] = {}
        # Prepared frames by (lidar, stamp) and residual tables by (extrinsic set, stamps): a switch
        # between sets or back to a moment shown before neither decodes nor builds a tree again.
        self._frames: OrderedDict[tuple[str, float], LocalFrame] = OrderedDict()
        self._tables: OrderedDict[tuple, tuple[dict, dict]] = OrderedDict()
        self._drawn: dict[str, float] = {}  # lidar -> stamp of the cloud it shows

    def reset(self) -> None:
        self._rendered = None
        self.residuals = {}
        self.neighbours = {}
        self.clear_caches()

    def clear_caches(self) -> None:
        """Forget prepared frames and residual tables (a new sequence; bench/calibration_view.py's reference)."""
        self._frames.clear()
        self._tables.clear()
        self._drawn = {}
        self._rendered = None
        for name in [n for n in self.nodes if n.startswith("cloud/")]:
            self.nodes.pop(name).remove()

    def build_gui(self) -> None:
        gui, ctx = self.client.gui, self.ctx
        assert ctx is not None
        kinds = [k for k in ("nominal", "published", "calibrated", "twin") if k in ctx.extrinsic_sets]
        default = "calibrated" if "calibrated" in kinds else kinds[-1]
        gui.add_html("All lidars at the timeline's moment, in base_link (OS0 rotated 45° about z).")
        self.kind = gui.add_dropdown("Extrinsics", tuple(kinds), initial_value=default)
        self.point_size = gui.add_slider("Point size", min=0.005, max=0.08, step=0.005, initial_value=0.02)
        self.table = gui.add_html("")
        self.host.layout.bind(self.point_size, "calibration.point_size")
        self.kind.on_update(lambda _: self._mark())
        self.point_size.on_update(lambda _: self._resize())

    def _mark(self) -> None:
        self._rendered = None
        self.mark()

    def _resize(self) -> None:
        """A new point size is a property of the drawn clouds: nothing is computed or sent again."""
        for name, handle in self.nodes.items():
            if name.startswith("cloud/"):
                handle.point_size = float(self.point_size.value)
        if self._rendered is not None:
            self._rendered = (*self._rendered[:2], self.point_size.value)

    def frame_camera(self) -> None:
        if self.ctx is None or self.ctx.source is not None:
            self.look(np.zeros(3), 8.0)
        else:  # only the sensor frames, centimetres apart, and their labels stacked up to ~1.4 m: come close
            self.look(np.array([0.0, 0.0, 0.6]), 3.0)

    def build_scene(self) -> None:
        self.node("base_link", self.client.scene.add_frame(f"{self.root_name}/base_link", axes_length=0.4,
                                                           axes_radius=0.015))

    def _frame(self, key: str, t: float, stamp: float) -> LocalFrame:
        """The lidar's message at t prepared in its own frame, from the cache when it was shown before."""
        ctx = self.ctx
        assert ctx is not None and ctx.source is not None
        slot = (key, stamp)
        frame = self._frames.get(slot)
        if frame is None:
            raw = ctx.source.cloud(key, t)
            budget = REFERENCE_POINTS if key == REFERENCE else NEIGHBOUR_POINTS
            dense = prepare_cloud(raw.points, key, raw.stamp, np.eye(4), budget, self.sampler,
                                  stamp_ns=raw.stamp_ns).xyz
            # The drawn points: a fixed random share of the dense ones (one decode, not two).
            pick = np.sort(np.random.default_rng(7).permutation(len(dense))[:POINTS_PER_SENSOR])
            frame = LocalFrame(dense[pick], dense.astype(np.float64))
            self._frames[slot] = frame
            while len(self._frames) > 2 * len(ctx.source.lidars()):  # this moment and the one before
                self._frames.popitem(last=False)
        else:
            self._frames.move_to_end(slot)
        return frame

    def update(self, t: float) -> bool:
        ctx = self.ctx
        if ctx is None:
            return False
        if ctx.source is None:
            return self._mounting_only()
        lidars = ctx.source.lidars()
        # Which message is nearest comes from the bag index: no decoding unless it changed.
        stamps = tuple(ctx.source.nearest_stamp(k, t) for k in lidars)
        state = (self.kind.value, stamps, self.point_size.value)
        if state == self._rendered:
            return False
        extrinsics = ctx.extrinsics(self.kind.value)
        mounts = {k: extrinsics.get(k, np.eye(4)) for k in lidars}
        frames = {k: self._frame(k, t, s) for k, s in zip(lidars, stamps, strict=True)}
        for i, key in enumerate(lidars):
            self._draw(key, frames[key], stamps[i], mounts[key], i)
        table_key = (self.kind.value, stamps)
        cached = self._tables.get(table_key)
        if cached is None:
            ref = frames.get(REFERENCE)
            to_ref = np.linalg.inv(mounts[REFERENCE]) if ref is not None else np.eye(4)
            residuals = {k: nn_residual(ref, queries(f), to_ref @ mounts[k])
                         for k, f in frames.items() if k != REFERENCE}
            cached = (residuals, neighbour_residuals(frames, mounts))
            self._tables[table_key] = cached
            while len(self._tables) > 16:
                self._tables.popitem(last=False)
        self.residuals, self.neighbours = cached
        self.table.content = self._table(lidars, extrinsics)
        self._rendered = state
        return True

    def _mounting_only(self) -> bool:
        """No bag: the lidars' frames of the chosen set where they sit on the platform, with each one's
        difference to the published set (the clouds need the bag)."""
        ctx = self.ctx
        assert ctx is not None
        state = (self.kind.value, (), self.point_size.value)
        if state == self._rendered:
            return False
        extrinsics = ctx.extrinsics(self.kind.value)
        lidars = [s.key for s in ctx.manifest.sensors if s.is_lidar and s.key in extrinsics]
        for i, key in enumerate(lidars):
            self._place_sensor(key, extrinsics[key], i)
        self.table.content = ("<i>No bag for this sequence: the lidars' mounting in this extrinsic set (the "
                              "clouds and their residuals need the bag).</i>" + self._table(lidars, extrinsics))
        self._rendered = state
        return True

    def _place_sensor(self, key: str, extrinsic: np.ndarray, index: int) -> None:
        scene = self.client.scene
        sensor = self.nodes.get(f"sensor/{key}")
        if sensor is None:
            sensor = self.node(f"sensor/{key}", scene.add_frame(f"{self.root_name}/sensor/{key}", axes_length=0.15,
                                                                axes_radius=0.008))
            # The sensors sit centimetres apart: each label on its own height so none covers another.
            self.node(f"label/{key}", scene.add_label(f"{self.root_name}/sensor/{key}/label", key,
                                                      position=(0.0, 0.0, 0.15 + 0.3 * index)))
        x, y, z, w = Rotation.from_matrix(extrinsic[:3, :3]).as_quat()
        sensor.position = tuple(extrinsic[:3, 3])
        sensor.wxyz = (w, x, y, z)

    def _draw(self, key: str, frame: LocalFrame, stamp: float, extrinsic: np.ndarray, index: int = 0) -> None:
        """The cloud hangs under its sensor's frame node in sensor coordinates: another extrinsic set
        moves the frame, the points are sent only for a new message."""
        scene = self.client.scene
        self._place_sensor(key, extrinsic, index)
        name = f"cloud/{key}"
        if self._drawn.get(key) == stamp and name in self.nodes:
            return
        old = self.nodes.pop(name, None)
        if old is not None:
            old.remove()
        self.node(name, scene.add_point_cloud(f"{self.root_name}/sensor/{key}/cloud", frame.drawn, sensor_colour(key),
                                              point_size=float(self.point_size.value), point_shading="flat"))
        self._drawn[key] = stamp

    def _table(self, lidars: list[str], extrinsics: ExtrinsicSet) -> str:
        ctx = self.ctx
        assert ctx is not None
        from lidarbench.web.viewer.data import read_calibration_residuals

        stored = read_calibration_residuals(ctx.files.calibration, ctx.manifest) if ctx.files.calibration else {}
        by_key = {}
        for name, values in stored.items():
            try:
                by_key[ctx.manifest.sensor(name).key] = values
            except KeyError:
                continue
        published = ctx.extrinsic_sets["published"]
        rows = ["<tr><th>lidar</th><th>to neighbours (cm)</th><th>NN to OS0 (cm)</th><th>overlap</th>"
                "<th>Δ publ. (cm / °)</th><th>job p2plane (cm)</th></tr>"]
        for key in lidars:
            live = self.residuals.get(key)
            nb = self.neighbours.get(key)
            nb_s = f"{nb.median_m * 100:.1f} ({nb.overlap:.0%})" if nb is not None and np.isfinite(nb.median_m) else "–"
            nn = "ref." if key == REFERENCE else f"{live.median_m * 100:.1f}" if live else "–"
            ov = "" if key == REFERENCE or live is None else f"{live.overlap:.0%}"
            dt, dr = difference(extrinsics.get(key, np.eye(4)), published.get(key, np.eye(4)))
            job = by_key.get(key, {}).get("residuals", {}).get("median_point_to_plane_m")
            job_s = f"{job * 100:.1f}" if isinstance(job, int | float) else "–"
            colour = f"rgb{sensor_colour(key)}"
            rows.append(f"<tr><td><span style='color:{colour}'>■</span> {key}</td><td>{nb_s}</td><td>{nn}</td>"
                        f"<td>{ov}</td><td>{dt:.1f} / {dr:.2f}</td><td>{job_s}</td></tr>")
        note = extrinsics.note()
        return ("<table style='font-size:0.8em;width:100%'>" + "".join(rows) + "</table>"
                f"<small>to neighbours: median point-to-plane distance to the nearest other lidar's surface "
                f"(share of points with one within {GATE_M * 100:.0f} cm); NN: median distance to the "
                f"{REFERENCE} cloud within {GATE_M * 100:.0f} cm."
                + (f"<br>{note}" if note else "") + "</small>")
