"""Trajectory comparison (the paper's Fig. 6): the ground truth and chosen submissions overlaid
after alignment, each in its colour or coloured by APE, with a legend of scores and an
error-over-time plot whose cursor follows the timeline.

Scores come from pipeline.benchmark.policy, as the leaderboard's do: the same ground-truth file, the
same extrinsic (the twin's own on a twin sequence), the same diverged rule; with the leaderboard's
alignment (se3) the legend shows the leaderboard's figures, and a diverged run shows N/A.

For a sequence whose ground truth the server hides (benchmark test set) the view reads no ground
truth: the submissions are drawn as uploaded (in base_link, not aligned), with no per-pose
errors, no error plot, no colouring by error, and as scores only what the leaderboard publishes
(the APE mean, std, RMSE and coverage stored in the submissions table)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from lidarbench.pipeline.benchmark.policy import LEADERBOARD_ALIGN
from lidarbench.web.viewer.context import HIDDEN_LABEL, ViewContext
from lidarbench.web.viewer.host import ViewHost
from lidarbench.web.viewer.playback import PoseTrack, colour_bar_html, colour_scalar, polyline_segments
from lidarbench.web.viewer.view import View

if TYPE_CHECKING:
    from lidarbench.pipeline.benchmark.policy import Benchmark, BenchmarkScore
    from lidarbench.pipeline.manifest import Manifest
    from lidarbench.pipeline.trajectory.core import Trajectory

PALETTE = ((255, 99, 71), (65, 160, 255), (120, 220, 100), (230, 110, 230), (255, 200, 60),
           (80, 220, 220), (250, 150, 40), (170, 140, 255))
GT_COLOUR = (235, 235, 235)
ERROR_SCALES = ("shared", "per run")


def distinct_colours(n: int) -> list[tuple[int, int, int]]:
    """n colours, all different: the palette first, then hues spaced by the golden angle."""
    import colorsys

    out = list(PALETTE[:n])
    for i in range(len(out), n):
        r, g, b = colorsys.hsv_to_rgb((i * 0.618034) % 1.0, 0.65, 0.95)
        out.append((int(r * 255), int(g * 255), int(b * 255)))
    return out


def submission_label(sub_id: int, method: str, user: str, sensor: str | None, rmse: float | None) -> str:
    """"#7 KISS-ICP · OS0 · 0.123 m" (the user added only when the method does not already name
    it: the demo's methods read "KISS-ICP (demo)")."""
    who = "" if not user or user == "?" or user.lower() in method.lower() else f" ({user})"
    score = "N/A" if rmse is None else f"{rmse:.3f}\u00a0m"
    return f"#{sub_id} {method}{who} · {sensor or '?'} · {score}"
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
    published: dict[str, float | None] | None = None  # the leaderboard's figures (submissions only)
    # The checkbox shows no score: the panel's narrow label breaks numbers; the legend table beside it has them.
    toggle_label: str | None = None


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
    score: BenchmarkScore | None = None  # None: a figures-only overlay (hidden ground truth)


def load_candidate(candidate: Candidate, db_url: str) -> Any:
    """The candidate's Trajectory (parsed from the stored upload, or read from its file)."""
    from lidarbench.pipeline.trajectory import parse_trajectory, read_trajectory

    if candidate.submission_id is not None:
        from lidarbench.web.viewer.data import submission_file

        info, raw = submission_file(db_url, candidate.submission_id)
        fmt = info.format if info.format and info.format != "auto" else None
        return parse_trajectory(raw, info.filename, fmt).trajectory
    assert candidate.path is not None
    return read_trajectory(candidate.path).trajectory


def submission_candidates(db_url: str, sequence: str) -> list[Candidate]:
    """The sequence's live submissions as candidates, with the figures the leaderboard publishes."""
    from lidarbench.web.viewer.data import list_submissions

    return [Candidate(f"sub:{s.id}", submission_label(s.id, s.method, s.user, s.sensor, s.ape_rmse),
                      submission_id=s.id, sensor=s.sensor, frame=s.frame,
                      toggle_label=submission_label(s.id, s.method, s.user, s.sensor, None).removesuffix(" · N/A"),
                      published={"ape_mean": s.ape_mean, "ape_std": s.ape_std, "ape_rmse": s.ape_rmse,
                                 "coverage": s.coverage})
            for s in list_submissions(db_url, sequence)]


def compute_overlay(bench: Benchmark, manifest: Manifest, ref: Trajectory, est: Trajectory, candidate: Candidate,
                    colour: tuple[int, int, int], origin: np.ndarray, align: str) -> Overlay:
    """Score `est` by the benchmark policy (as the server does) and keep what the view draws."""
    scored = bench.score(manifest, ref, est, candidate.sensor, candidate.frame, align)
    result = scored.result
    return Overlay(candidate, colour, result.stamps, result.errors, result.est_positions - origin,
                   dict(result.stats), scored.coverage, list(scored.warnings), scored)


def benchmark_reference(ctx: ViewContext) -> tuple[Trajectory, PoseTrack] | None:
    """The ground truth the leaderboard scores the sequence against and its pose track (the views' own when it
    is the same file); None when the sequence cannot be scored or its ground truth is hidden."""
    bench = ctx.files.benchmark
    if bench is None or ctx.gt_hidden:
        return None
    if ctx.ground_truth is not None and ctx.track is not None and ctx.files.ground_truth == bench.ground_truth.path:
        return ctx.ground_truth, ctx.track
    try:
        ref = bench.ground_truth.load()
    except Exception as exc:  # a broken file must not take the tab down
        ctx.errors.append(f"{bench.ground_truth.path}: {exc}")
        return None
    return ref, PoseTrack(ref)


def score_text(o: Overlay) -> str:
    """The legend's figures of one overlay: N/A with the reason when the leaderboard's rule calls it diverged."""
    s, score = o.stats, o.score
    if score is not None and score.diverged:
        return f"APE N/A (diverged: {score.diverged_reason}); coverage {o.coverage:.0%}"
    return (f"APE rmse {s.get('rmse', float('nan')):.3f} m, mean {s.get('mean', float('nan')):.3f}, "
            f"max {s.get('max', float('nan')):.3f}; coverage {o.coverage:.0%}")


def figures_only_overlay(candidate: Candidate, colour: tuple[int, int, int]) -> Overlay:
    """A submission on a hidden sequence: its leaderboard figures only. Its trajectory is not drawn,
    because a good estimate would show the hidden ground truth to within its error."""
    return Overlay(candidate, colour, np.zeros(0), np.zeros(0), np.zeros((0, 3)), {}, float("nan"), [])


def published_figures(p: dict[str, float | None] | None) -> str:
    if not p or all(v is None for v in p.values()):
        return "no published score"

    def fmt(v: float | None, unit: str = "") -> str:
        return "n/a" if v is None else f"{v:.3f}{unit}"

    cov = "n/a" if p.get("coverage") is None else f"{p['coverage']:.0%}"
    return (f"APE mean {fmt(p.get('ape_mean'), ' m')}, std {fmt(p.get('ape_std'))}, "
            f"rmse {fmt(p.get('ape_rmse'))}; coverage {cov} (as published)")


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

    def __init__(self, host: ViewHost) -> None:
        super().__init__(host)
        self.checks: dict[str, Any] = {}
        self.candidates: dict[str, Candidate] = {}
        self.overlays: dict[str, Overlay] = {}
        self.plot: Any = None
        self._drawn: tuple | None = None
        self._plot_state: tuple | None = None
        self.hidden = False
        self.reference: tuple[Any, PoseTrack] | None = None  # (ground truth, its track) of the benchmark

    # --- candidates --------------------------------------------------------------------------------

    def _candidates(self) -> list[Candidate]:
        ctx = self.ctx
        assert ctx is not None
        out = submission_candidates(ctx.settings.database_url, ctx.files.name)
        out += [Candidate(f"file:{i}", label, path=Path(path))
                for i, (label, path) in enumerate(ctx.settings.trajectories)]
        return out

    def reset(self) -> None:
        self.checks.clear()
        self.candidates.clear()
        self.overlays = {}
        self._drawn = self._plot_state = None
        self.plot = None

    def build_gui(self) -> None:
        gui, ctx = self.client.gui, self.ctx
        assert ctx is not None
        self.hidden = ctx.gt_hidden
        self.reference = None if self.hidden else benchmark_reference(ctx)
        if self.hidden:
            gui.add_html(f"<b style='color:#e9a23b'>{HIDDEN_LABEL}</b><br><i>Only the leaderboard's scores are "
                         "shown: a submission's trajectory would reveal the ground truth to within its error.</i>")
        elif self.reference is None:
            gui.add_html("<i>No ground truth for this sequence: nothing to compare against.</i>")
        wanted = {f"sub:{i}" for i in ctx.selection.submissions}
        self.candidates = {c.key: c for c in self._candidates()}
        if not self.candidates:
            gui.add_html("<i>No submissions for this sequence yet.</i>")
        for key, c in self.candidates.items():
            self.checks[key] = gui.add_checkbox(c.toggle_label or c.label, key in wanted, hint=c.label)
            self.checks[key].on_update(lambda _: self._mark())
        self.legend = gui.add_html("")
        self.plot = self.align = self.by_error = self.error_scale = None
        if self.hidden:
            return
        self.align = gui.add_dropdown("Alignment", ("se3", "sim3", "origin", "none"), initial_value=LEADERBOARD_ALIGN)
        self.by_error = gui.add_checkbox("Colour by APE error", False)
        self.error_scale = gui.add_dropdown("Error scale", ERROR_SCALES, initial_value="shared",
                                            hint="one ramp for every run, or each run on its own (a bar each)")
        self.host.layout.bind(self.by_error, "compare.by_error")
        self.host.layout.bind(self.error_scale, "compare.error_scale")
        for h in (self.align, self.by_error, self.error_scale):
            h.on_update(lambda _: self._mark())
        if self.reference is not None:
            from viser import uplot

            self._uplot = uplot
            self.plot = gui.add_uplot((np.zeros(2), np.zeros(2)), (uplot.Series(label="t (s)"),
                                      uplot.Series(label="now", stroke="#888")), title="APE over time (m)",
                                      scales={"x": {"time": False}},
                                      aspect=1.6, visible=bool(self.checks))  # no runs: no errors to plot

    def _mark(self) -> None:
        self._drawn = None
        self.mark()

    def _track(self) -> PoseTrack | None:
        """The track the view draws against: the benchmark ground truth's, else the session's."""
        if self.reference is not None:
            return self.reference[1]
        return self.ctx.track if self.ctx is not None else None

    def frame_camera(self) -> None:
        track = self._track()
        if self.hidden and self.overlays:
            pos = np.concatenate([o.positions for o in self.overlays.values()])
        elif track is not None:
            pos = track.positions
        else:
            return
        if len(pos):
            extent = float(np.linalg.norm(pos.max(axis=0) - pos.min(axis=0)))
            self.look(pos.mean(axis=0), max(extent, 5.0))

    # --- computing and drawing -------------------------------------------------------------------

    def _refresh_overlays(self) -> dict[str, Overlay]:
        """The overlays of the chosen candidates (kept ones re-used); published after drawing."""
        ctx = self.ctx
        track = self._track()
        assert ctx is not None and track is not None and (self.hidden or self.reference is not None)
        align = None if self.hidden else self.align.value
        chosen = [k for k, cb in self.checks.items() if cb.value]
        overlays = {k: o for k, o in self.overlays.items() if k in chosen and o.stats.get("_align") == align}
        # A colour per candidate, not per position among the chosen: a kept overlay and a new one
        # can never share one.
        colours = dict(zip(self.candidates, distinct_colours(len(self.candidates)), strict=True))
        for key in chosen:
            if key in overlays:
                continue
            c = self.candidates[key]
            colour = colours[key]
            if self.hidden:
                overlays[key] = figures_only_overlay(c, colour)
                continue
            try:
                est = load_candidate(c, ctx.settings.database_url)
                assert self.reference is not None and ctx.files.benchmark is not None
                o = compute_overlay(ctx.files.benchmark, ctx.manifest, self.reference[0], est, c, colour,
                                    track.origin, align)
            except Exception as exc:  # bad uploads are shown, not raised
                ctx.errors.append(f"{c.label}: {exc}")
                continue
            o.stats["_align"] = align  # type: ignore[assignment]
            overlays[key] = o
        return {k: overlays[k] for k in chosen if k in overlays}

    def _state(self) -> tuple:
        chosen = tuple(k for k, cb in self.checks.items() if cb.value)
        if self.hidden:
            return (chosen, None, False)
        return (chosen, self.align.value, self.by_error.value, self.error_scale.value)

    def update(self, t: float) -> bool:
        ctx = self.ctx
        if ctx is None or self._track() is None or (self.reference is None and not self.hidden):
            return False
        state = self._state()
        rendered = False
        if state != self._drawn:
            # The selection changed: read the setting again first, so that nothing is computed
            # against a ground truth an admin has just hidden (the host reloads the sequence).
            if self.host.recheck_hidden():
                return False
            first = self._drawn is None or not self.overlays
            overlays = self._refresh_overlays()
            self._draw(overlays)
            self.overlays = overlays  # tests (and other threads) see overlays with their nodes drawn
            self._drawn = state
            self._plot_state = None
            rendered = True
            if self.hidden:
                self._fit_clock()
                if first and self.overlays:
                    self.frame_camera()
        self._update_markers(t)
        self._update_plot(t)
        return rendered

    def _fit_clock(self) -> None:
        """Without a bag (and, hidden, without ground truth) the timeline spans the submissions."""
        ctx = self.ctx
        if ctx is None or ctx.source is not None or not self.overlays:
            return
        stamps = [o.stamps for o in self.overlays.values() if len(o.stamps)]
        if stamps:
            self.host.fit_time_range(min(float(s[0]) for s in stamps), max(float(s[-1]) for s in stamps))

    def _draw(self, overlays: dict[str, Overlay]) -> None:
        track = self._track()
        assert track is not None
        scene = self.client.scene
        for name in [n for n in self.nodes if n.startswith(("est/", "marker/"))]:
            self.nodes.pop(name).remove()
        if "gt" not in self.nodes and not self.hidden:
            self.node("gt", scene.add_line_segments(f"{self.root_name}/gt", polyline_segments(track.positions),
                                                    GT_COLOUR, thickness=3.0, thickness_units="screen"))
            self.node("gt_now", scene.add_icosphere(f"{self.root_name}/gt_now", radius=0.08,
                                                           color=GT_COLOUR))
        top = max([float(o.errors.max()) for o in overlays.values() if len(o.errors)] or [1.0])
        per_run = not self.hidden and self.error_scale.value == "per run"
        for key, o in overlays.items() if not self.hidden else ():
            if not self.hidden and self.by_error.value:
                c = colour_scalar(o.errors, 0.0, self._top(o) if per_run else top)
                colours: Any = np.stack([c[:-1], c[1:]], axis=1) if len(c) > 1 else o.colour
            else:
                colours = o.colour
            self.node(f"est/{key}", scene.add_line_segments(
                f"{self.root_name}/est/{key.replace(':', '_')}", polyline_segments(o.positions), colours,
                thickness=3.0, thickness_units="screen"))
            self.node(f"marker/{key}", scene.add_icosphere(f"{self.root_name}/now_{key.replace(':', '_')}",
                                                           radius=0.08, color=o.colour))
        self.legend.content = self._legend(overlays, top)
        self._make_plot(overlays)

    @staticmethod
    def _top(o: Overlay) -> float:
        return float(o.errors.max()) if len(o.errors) and float(o.errors.max()) > 0 else 1.0

    def _legend(self, overlays: dict[str, Overlay], top: float) -> str:
        """A table, one row per run: colour, label, then the figures (numbers never wrap)."""
        cell = "<td style='white-space:nowrap;padding:0 3px'>"
        if self.hidden:
            return "".join(f"<div><span style='color:rgb{o.colour}'>━━</span> {o.candidate.label}: "
                           f"{published_figures(o.candidate.published)}</div>" for o in overlays.values())
        bench = self.ctx.files.benchmark if self.ctx is not None else None
        gt_name = Path(bench.ground_truth.label).name if bench is not None else ""
        rows = [f"<tr><td style='color:rgb{GT_COLOUR}'>━━</td><td colspan=4>ground truth ({gt_name})</td></tr>"]
        if overlays:
            rows.append("<tr style='opacity:0.7'><td></td><td>run</td>" + cell + "APE rmse</td>" + cell + "max</td>"
                        + cell + "cover.</td></tr>")
        for o in overlays.values():
            s, score = o.stats, o.score
            if score is not None and score.diverged:  # the leaderboard's rule: no figure for a diverged run
                figures = f"<td colspan=2 title='{score.diverged_reason}'>N/A (diverged)</td>"
            else:
                figures = (f"{cell}{s.get('rmse', float('nan')):.3f}&nbsp;m</td>"
                           f"{cell}{s.get('max', float('nan')):.3f}</td>")
            rows.append(f"<tr><td style='color:rgb{o.colour}'>━━</td><td>{o.candidate.label}</td>{figures}"
                        f"{cell}{o.coverage:.0%}</td></tr>")
        html = "<table style='font-size:0.8em;border-collapse:collapse'>" + "".join(rows) + "</table>"
        if self.align is not None and self.align.value != LEADERBOARD_ALIGN and overlays:
            html += f"<div><i>alignment {self.align.value}: the leaderboard's figures use {LEADERBOARD_ALIGN}</i></div>"
        if self.by_error.value and overlays:
            if self.error_scale.value == "per run":
                html += "".join(colour_bar_html(0.0, self._top(o), f"APE of {o.candidate.label}", " m", 3)
                                for o in overlays.values())
            else:
                html += colour_bar_html(0.0, top, "APE (all runs)", " m", 3)
        return html

    def _make_plot(self, overlays: dict[str, Overlay]) -> None:
        if self.plot is None:
            return
        uplot = self._uplot
        series = [uplot.Series(label="t (s)")]
        series += [uplot.Series(label=o.candidate.label.split(" · ")[0][:28], stroke="rgb({},{},{})".format(*o.colour),
                                width=1.5)
                   for o in overlays.values()]
        series.append(uplot.Series(label="now", stroke="#bbbbbb", width=1.0))
        self.plot.series = tuple(series)

    def _update_plot(self, t: float) -> None:
        ctx = self.ctx
        if self.plot is None or ctx is None:
            return
        clock = self.host.clock
        state = (round(t, 1), len(self.overlays), self._drawn)
        if state == self._plot_state:
            return
        self._plot_state = state
        self.plot.data = error_plot_data(list(self.overlays.values()), clock.start, clock.end, t)

    def _update_markers(self, t: float) -> None:
        track = self._track()
        assert track is not None
        if "gt_now" in self.nodes:
            self.nodes["gt_now"].position = tuple(track.pose(t)[:3, 3])
        for key, o in self.overlays.items():
            if len(o.stamps) and f"marker/{key}" in self.nodes:
                p = [np.interp(t, o.stamps, o.positions[:, i]) for i in range(3)]
                self.nodes[f"marker/{key}"].position = tuple(p)
