"""Trajectory comparison (the paper's Fig. 6): the ground truth and chosen submissions overlaid
after alignment, each in its colour or coloured by APE, with a legend of scores and an
error-over-time plot whose cursor follows the timeline."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from web.viewer.playback import colour_scalar, polyline_segments
from web.viewer.view import View

PALETTE = ((255, 99, 71), (65, 160, 255), (120, 220, 100), (230, 110, 230), (255, 200, 60),
           (80, 220, 220), (250, 150, 40), (170, 140, 255))
GT_COLOUR = (235, 235, 235)
PLOT_SAMPLES = 600


@dataclass(frozen=True)
class Candidate:
    """A trajectory the user can overlay: a submission of the database or a file given at start."""

    key: str  # "sub:<id>" or "file:<n>"
    label: str
    submission_id: int | None = None
    path: Path | None = None
    sensor: str | None = None
    frame: str | None = None


@dataclass
class Overlay:
    candidate: Candidate
    colour: tuple[int, int, int]
    stamps: np.ndarray
    errors: np.ndarray
    positions: np.ndarray  # aligned estimate, scene frame
    stats: dict[str, float]
    coverage: float
    warnings: list[str]


def load_candidate(candidate: Candidate, db_url: str) -> Any:
    """The candidate's Trajectory (parsed from the stored upload, or read from its file)."""
    from pipeline.trajectory import parse_trajectory, read_trajectory

    if candidate.submission_id is not None:
        from web.viewer.data import submission_file

        info, raw = submission_file(db_url, candidate.submission_id)
        fmt = info.format if info.format and info.format != "auto" else None
        return parse_trajectory(raw, info.filename, fmt).trajectory
    assert candidate.path is not None
    return read_trajectory(candidate.path).trajectory


def compute_overlay(ref: Any, est: Any, candidate: Candidate, colour: tuple[int, int, int], origin: np.ndarray,
                    extrinsic: np.ndarray | None, align: str) -> Overlay:
    from pipeline.evaluation import ApeConfig, evaluate_ape

    result = evaluate_ape(ref, est, ApeConfig(align=align, extrinsic=extrinsic))
    return Overlay(candidate, colour, result.stamps, result.errors, result.est_positions - origin,
                   dict(result.stats), result.coverage, list(result.warnings))


def error_plot_data(overlays: list[Overlay], t0: float, t1: float, now: float) -> tuple[np.ndarray, ...]:
    """uPlot data: a shared time axis (relative s), one error series per overlay and a cursor
    series drawn as a spike at `now` (three samples at x = now: 0, top, 0; zero elsewhere, on the
    axis). uPlot has no gaps in numeric arrays (NaN breaks its autoscale), so nothing is NaN:
    errors before/after an overlay's span hold its first/last value."""
    grid = np.linspace(t0, t1, PLOT_SAMPLES)
    now = float(np.clip(now, t0, t1))
    i = int(np.searchsorted(grid, now))
    xs = np.insert(grid, i, [now, now, now])
    series = []
    top = 0.0
    for o in overlays:
        y = np.interp(xs, o.stamps, o.errors) if len(o.stamps) else np.zeros(len(xs))
        series.append(y)
        top = max(top, float(y.max()) if len(y) else 0.0)
    cursor = np.zeros(len(xs))
    cursor[i + 1] = top * 1.05 if top > 0 else 1.0
    return (xs - t0, *series, cursor)


class CompareView(View):
    title = "Compare"
    root_name = "/compare"

    def __init__(self, session: Any) -> None:
        super().__init__(session)
        self.checks: dict[str, Any] = {}
        self.candidates: dict[str, Candidate] = {}
        self.overlays: dict[str, Overlay] = {}
        self.plot: Any = None
        self._drawn: tuple | None = None
        self._plot_state: tuple | None = None

    # --- candidates --------------------------------------------------------------------------------

    def _candidates(self) -> list[Candidate]:
        from web.viewer.data import list_submissions

        ctx = self.ctx
        assert ctx is not None
        out = [Candidate(f"sub:{s.id}", s.label + (f" {s.ape_rmse:.3f} m" if s.ape_rmse is not None else ""),
                         submission_id=s.id, sensor=s.sensor, frame=s.frame)
               for s in list_submissions(ctx.settings.database_url, ctx.files.name)]
        out += [Candidate(f"file:{i}", label, path=Path(path))
                for i, (label, path) in enumerate(ctx.settings.trajectories)]
        return out

    def build_gui(self) -> None:
        gui, ctx = self.client.gui, self.ctx
        assert ctx is not None
        self.checks.clear()
        self.overlays.clear()
        self._drawn = self._plot_state = None
        if ctx.ground_truth is None:
            gui.add_html("<i>No ground truth for this sequence: nothing to compare against.</i>")
        wanted = {f"sub:{i}" for i in ctx.selection.submissions}
        self.candidates = {c.key: c for c in self._candidates()}
        if not self.candidates:
            gui.add_html("<i>No submissions for this sequence yet.</i>")
        for key, c in self.candidates.items():
            self.checks[key] = gui.add_checkbox(c.label, key in wanted)
            self.checks[key].on_update(lambda _: self._mark())
        self.align = gui.add_dropdown("Alignment", ("se3", "sim3", "origin", "none"), initial_value="se3")
        self.by_error = gui.add_checkbox("Colour by APE error", False)
        self.legend = gui.add_html("")
        for h in (self.align, self.by_error):
            h.on_update(lambda _: self._mark())
        self.plot = None
        if ctx.ground_truth is not None:
            from viser import uplot

            self._uplot = uplot
            self.plot = gui.add_uplot((np.zeros(2), np.zeros(2)), (uplot.Series(label="t (s)"),
                                      uplot.Series(label="now", stroke="#888")), title="APE over time (m)",
                                      scales={"x": {"time": False}},
                                      aspect=1.6)

    def _mark(self) -> None:
        self._drawn = None
        self.session._dirty = True
        self.session._wake.set()

    def frame_camera(self) -> None:
        ctx = self.ctx
        if ctx is not None and ctx.track is not None:
            pos = ctx.track.positions
            extent = float(np.linalg.norm(pos.max(axis=0) - pos.min(axis=0)))
            self.look(pos.mean(axis=0), max(extent, 5.0))

    # --- computing and drawing -------------------------------------------------------------------

    def _extrinsic(self, c: Candidate) -> np.ndarray | None:
        """Estimates in a sensor's frame get that sensor's published extrinsic (as the server scores)."""
        ctx = self.ctx
        assert ctx is not None
        if not c.sensor or (c.frame or "").lower() in ("base_link", "base", ""):
            return None
        try:
            return ctx.extrinsic_sets["published"][ctx.manifest.sensor(c.sensor).key]
        except KeyError:
            return None

    def _refresh_overlays(self) -> None:
        ctx = self.ctx
        assert ctx is not None and ctx.track is not None and ctx.ground_truth is not None
        chosen = [k for k, cb in self.checks.items() if cb.value]
        for key in list(self.overlays):
            if key not in chosen or self.overlays[key].stats.get("_align") != self.align.value:
                del self.overlays[key]
        for n, key in enumerate(chosen):
            if key in self.overlays:
                continue
            c = self.candidates[key]
            try:
                est = load_candidate(c, ctx.settings.database_url)
                o = compute_overlay(ctx.ground_truth, est, c, PALETTE[n % len(PALETTE)], ctx.track.origin,
                                    self._extrinsic(c), self.align.value)
            except Exception as exc:  # bad uploads are shown, not raised
                ctx.errors.append(f"{c.label}: {exc}")
                continue
            o.stats["_align"] = self.align.value  # type: ignore[assignment]
            self.overlays[key] = o

    def update(self, t: float) -> bool:
        ctx = self.ctx
        if ctx is None or ctx.ground_truth is None or ctx.track is None:
            return False
        state = (tuple(k for k, cb in self.checks.items() if cb.value), self.align.value, self.by_error.value)
        rendered = False
        if state != self._drawn:
            self._refresh_overlays()
            self._draw()
            self._drawn = state
            self._plot_state = None
            rendered = True
        self._update_markers(t)
        self._update_plot(t)
        return rendered

    def _draw(self) -> None:
        ctx = self.ctx
        assert ctx is not None and ctx.track is not None
        scene = self.client.scene
        for name in [n for n in self.nodes if n.startswith(("est/", "marker/"))]:
            self.nodes.pop(name).remove()
        if "gt" not in self.nodes:
            self.node("gt", scene.add_line_segments(f"{self.root_name}/gt", polyline_segments(ctx.track.positions),
                                                    GT_COLOUR, thickness=3.0, thickness_units="screen"))
            self.node("gt_now", scene.add_icosphere(f"{self.root_name}/gt_now", radius=0.08,
                                                           color=GT_COLOUR))
        top = max([float(o.errors.max()) for o in self.overlays.values() if len(o.errors)] or [1.0])
        for key, o in self.overlays.items():
            if self.by_error.value:
                c = colour_scalar(o.errors, 0.0, top)
                colours: Any = np.stack([c[:-1], c[1:]], axis=1) if len(c) > 1 else o.colour
            else:
                colours = o.colour
            self.node(f"est/{key}", scene.add_line_segments(
                f"{self.root_name}/est/{key.replace(':', '_')}", polyline_segments(o.positions), colours,
                thickness=3.0, thickness_units="screen"))
            self.node(f"marker/{key}", scene.add_icosphere(f"{self.root_name}/now_{key.replace(':', '_')}",
                                                           radius=0.08, color=o.colour))
        self.legend.content = self._legend(top)
        self._make_plot()

    def _legend(self, top: float) -> str:
        rows = [f"<div><span style='color:rgb{GT_COLOUR}'>━</span> ground truth "
                f"({self.ctx.files.ground_truth.name if self.ctx and self.ctx.files.ground_truth else ''})</div>"]
        for o in self.overlays.values():
            s = o.stats
            rows.append(f"<div><span style='color:rgb{o.colour}'>━</span> {o.candidate.label}: "
                        f"APE rmse {s.get('rmse', float('nan')):.3f} m, mean {s.get('mean', float('nan')):.3f}, "
                        f"max {s.get('max', float('nan')):.3f}; coverage {o.coverage:.0%}</div>")
        if self.by_error.value and self.overlays:
            rows.append(f"<div>colour: APE 0 (blue) … {top:.2f} m (red)</div>")
        return "".join(rows)

    def _make_plot(self) -> None:
        if self.plot is None:
            return
        uplot = self._uplot
        series = [uplot.Series(label="t (s)")]
        series += [uplot.Series(label=o.candidate.label[:24], stroke="rgb({},{},{})".format(*o.colour), width=1.5)
                   for o in self.overlays.values()]
        series.append(uplot.Series(label="now", stroke="#bbbbbb", width=1.0))
        self.plot.series = tuple(series)

    def _update_plot(self, t: float) -> None:
        ctx = self.ctx
        if self.plot is None or ctx is None:
            return
        clock = self.session.clock
        state = (round(t, 1), len(self.overlays), self._drawn)
        if state == self._plot_state:
            return
        self._plot_state = state
        self.plot.data = error_plot_data(list(self.overlays.values()), clock.start, clock.end, t)

    def _update_markers(self, t: float) -> None:
        ctx = self.ctx
        assert ctx is not None and ctx.track is not None
        self.nodes["gt_now"].position = tuple(ctx.track.pose(t)[:3, 3])
        for key, o in self.overlays.items():
            if len(o.stamps) and f"marker/{key}" in self.nodes:
                p = [np.interp(t, o.stamps, o.positions[:, i]) for i in range(3)]
                self.nodes[f"marker/{key}"].position = tuple(p)
