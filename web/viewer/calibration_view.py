"""Calibration overlay (the paper's Fig. 2): every lidar at one moment in base_link, with a
switch between extrinsic sets and the residual figures of each."""

from __future__ import annotations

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


def nn_residual(reference: np.ndarray, points: np.ndarray, gate: float = GATE_M) -> LiveResidual:
    if len(reference) == 0 or len(points) == 0:
        return LiveResidual(float("nan"), 0.0, len(points))
    d, _ = cKDTree(reference).query(points, distance_upper_bound=gate)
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


def neighbour_residuals(dense: dict[str, np.ndarray], drawn: dict[str, np.ndarray]) -> dict[str, NeighbourResidual]:
    """Each lidar's drawn points against the dense clouds of all the others (see NeighbourResidual)."""
    trees = {k: cKDTree(v) for k, v in dense.items() if len(v) >= 8}
    out = {}
    for key, pts in drawn.items():
        step = max(1, len(pts) // NEIGHBOUR_QUERIES)  # the drawn points are a random subset already
        pts64 = np.asarray(pts[::step], dtype=np.float64)
        best_near = np.full(len(pts64), np.inf)
        best_plane = np.full(len(pts64), np.inf)
        for other, tree in trees.items():
            if other == key or len(pts64) == 0:
                continue
            near, plane = _plane_distances(tree, np.asarray(dense[other], dtype=np.float64), pts64)
            better = near < best_near
            best_near[better], best_plane[better] = near[better], plane[better]
        ok = np.isfinite(best_plane)
        out[key] = NeighbourResidual(float(np.median(best_plane[ok])) if ok.any() else float("nan"),
                                     float(ok.mean()) if len(ok) else 0.0, len(pts64))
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

    def reset(self) -> None:
        self._rendered = None
        self.residuals = {}
        self.neighbours = {}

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
        for h in (self.kind, self.point_size):
            h.on_update(lambda _: self._mark())

    def _mark(self) -> None:
        self._rendered = None
        self.mark()

    def frame_camera(self) -> None:
        self.look(np.zeros(3), 8.0)

    def build_scene(self) -> None:
        self.node("base_link", self.client.scene.add_frame(f"{self.root_name}/base_link", axes_length=0.4,
                                                           axes_radius=0.015))

    def update(self, t: float) -> bool:
        ctx = self.ctx
        if ctx is None or ctx.source is None:
            self.table.content = "<i>No bag for this sequence.</i>"
            return False
        lidars = ctx.source.lidars()
        # Which message is nearest comes from the bag index: no decoding unless it changed.
        stamps = tuple(ctx.source.nearest_stamp(k, t) for k in lidars)
        state = (self.kind.value, stamps, self.point_size.value)
        if state == self._rendered:
            return False
        extrinsics = ctx.extrinsics(self.kind.value)
        clouds, dense = {}, {}
        for i, key in enumerate(lidars):
            raw = ctx.source.cloud(key, t)
            e = extrinsics.get(key, np.eye(4))
            clouds[key] = prepare_cloud(raw.points, key, raw.stamp, e, POINTS_PER_SENSOR, self.sampler,
                                        stamp_ns=raw.stamp_ns).xyz
            budget = REFERENCE_POINTS if key == REFERENCE else NEIGHBOUR_POINTS
            dense[key] = prepare_cloud(raw.points, key, raw.stamp, e, budget, self.sampler,
                                       stamp_ns=raw.stamp_ns).xyz
            self._draw(key, clouds[key], e, i)
        ref = dense.get(REFERENCE, np.zeros((0, 3), np.float32))
        self.residuals = {k: nn_residual(ref, v) for k, v in clouds.items() if k != REFERENCE}
        self.neighbours = neighbour_residuals(dense, clouds)
        self.table.content = self._table(lidars, extrinsics)
        self._rendered = state
        return True

    def _draw(self, key: str, xyz: np.ndarray, extrinsic: np.ndarray, index: int = 0) -> None:
        scene = self.client.scene
        x, y, z, w = Rotation.from_matrix(extrinsic[:3, :3]).as_quat()
        name = f"cloud/{key}"
        old = self.nodes.get(name)
        if old is not None:
            old.remove()
        self.node(name, scene.add_point_cloud(f"{self.root_name}/{name}", xyz, sensor_colour(key),
                                              point_size=float(self.point_size.value), point_shading="flat"))
        frame = self.nodes.get(f"sensor/{key}")
        if frame is None:
            frame = self.node(f"sensor/{key}", scene.add_frame(f"{self.root_name}/sensor/{key}", axes_length=0.15,
                                                               axes_radius=0.008))
            # The sensors sit centimetres apart: each label on its own height so none covers another.
            self.node(f"label/{key}", scene.add_label(f"{self.root_name}/sensor/{key}/label", key,
                                                      position=(0.0, 0.0, 0.15 + 0.3 * index)))
        frame.position = tuple(extrinsic[:3, 3])
        frame.wxyz = (w, x, y, z)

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
