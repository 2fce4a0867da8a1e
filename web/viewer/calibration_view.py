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

    def reset(self) -> None:
        self._rendered = None
        self.residuals = {}

    def build_gui(self) -> None:
        gui, ctx = self.client.gui, self.ctx
        assert ctx is not None
        kinds = [k for k in ("nominal", "published", "calibrated", "twin") if k in ctx.extrinsic_sets]
        default = "calibrated" if "calibrated" in kinds else kinds[-1]
        gui.add_html("All lidars at the timeline's moment, in base_link (OS0 rotated 45° about z).")
        self.kind = gui.add_dropdown("Extrinsics", tuple(kinds), initial_value=default)
        self.point_size = gui.add_slider("Point size", min=0.005, max=0.08, step=0.005, initial_value=0.02)
        self.table = gui.add_html("")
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
        clouds = {}
        ref = np.zeros((0, 3), np.float32)
        for key in lidars:
            raw = ctx.source.cloud(key, t)
            e = extrinsics.get(key, np.eye(4))
            clouds[key] = prepare_cloud(raw.points, key, raw.stamp, e, POINTS_PER_SENSOR, self.sampler,
                                        stamp_ns=raw.stamp_ns).xyz
            if key == REFERENCE:
                ref = prepare_cloud(raw.points, key, raw.stamp, e, REFERENCE_POINTS, self.sampler,
                                    stamp_ns=raw.stamp_ns).xyz
            self._draw(key, clouds[key], e)
        self.residuals = {k: nn_residual(ref, v) for k, v in clouds.items() if k != REFERENCE}
        self.table.content = self._table(lidars, extrinsics)
        self._rendered = state
        return True

    def _draw(self, key: str, xyz: np.ndarray, extrinsic: np.ndarray) -> None:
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
            self.node(f"label/{key}", scene.add_label(f"{self.root_name}/sensor/{key}/label", key))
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
        rows = ["<tr><th>lidar</th><th>NN med. (cm)</th><th>overlap</th><th>Δ publ. (cm / °)</th>"
                "<th>job p2plane (cm)</th></tr>"]
        for key in lidars:
            live = self.residuals.get(key)
            nn = "ref." if key == REFERENCE else f"{live.median_m * 100:.1f}" if live else "–"
            ov = "" if key == REFERENCE or live is None else f"{live.overlap:.0%}"
            dt, dr = difference(extrinsics.get(key, np.eye(4)), published.get(key, np.eye(4)))
            job = by_key.get(key, {}).get("residuals", {}).get("median_point_to_plane_m")
            job_s = f"{job * 100:.1f}" if isinstance(job, int | float) else "–"
            colour = f"rgb{sensor_colour(key)}"
            rows.append(f"<tr><td><span style='color:{colour}'>■</span> {key}</td><td>{nn}</td><td>{ov}</td>"
                        f"<td>{dt:.1f} / {dr:.2f}</td><td>{job_s}</td></tr>")
        note = extrinsics.note()
        return ("<table style='font-size:0.8em;width:100%'>" + "".join(rows) + "</table>"
                f"<small>NN: median distance to the {REFERENCE} cloud within {GATE_M * 100:.0f} cm."
                + (f"<br>{note}" if note else "") + "</small>")
