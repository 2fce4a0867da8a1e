"""Small server-rendered SVG plots (no JavaScript needed): error over time, and xy paths."""

from __future__ import annotations

from dataclasses import dataclass
from html import escape

import numpy as np

MAX_POINTS = 1500


@dataclass(frozen=True)
class Box:
    width: int = 720
    height: int = 300
    left: int = 60
    right: int = 15
    top: int = 15
    bottom: int = 40

    @property
    def inner_w(self) -> float:
        return self.width - self.left - self.right

    @property
    def inner_h(self) -> float:
        return self.height - self.top - self.bottom


def _thin(n: int) -> np.ndarray:
    return np.unique(np.linspace(0, n - 1, min(n, MAX_POINTS)).round().astype(int)) if n else np.zeros(0, int)


def as_float(values: object) -> np.ndarray:
    """A float array of stored values, with null (None) as NaN: a diverged run stores nulls."""
    array = np.asarray(values, dtype=object)
    if array.size == 0:
        return np.zeros(array.shape, float)
    return np.where(array == None, np.nan, array).astype(float)  # noqa: E711 (elementwise)


def _ticks(lo: float, hi: float, count: int = 5) -> list[float]:
    if not (np.isfinite(lo) and np.isfinite(hi)) or not np.isfinite(hi - lo):
        return []
    if hi <= lo:
        return [lo]
    raw = (hi - lo) / count
    step = 10 ** np.floor(np.log10(raw))
    step *= min((m for m in (1, 2, 5, 10) if m * step >= raw), default=10)
    start = np.ceil(lo / step) * step
    if not np.isfinite(start) or start + step == start:  # the span is below the float resolution at lo
        return [lo, hi]
    return [float(v) for v in np.arange(start, hi + step * 1e-9, step)][: 4 * count]


def _polyline(xs: np.ndarray, ys: np.ndarray, css: str, label: str) -> str:
    pts = " ".join(f"{x:.1f},{y:.1f}" for x, y in zip(xs, ys, strict=True))
    return f'<polyline class="{css}" fill="none" points="{pts}"><title>{escape(label)}</title></polyline>'


def _frame(box: Box, xlabel: str, ylabel: str, xt: list[tuple[float, str]], yt: list[tuple[float, str]]) -> str:
    parts = [f'<rect x="{box.left}" y="{box.top}" width="{box.inner_w}" height="{box.inner_h}" class="plot-bg"/>']
    for px, text in xt:
        parts.append(f'<line x1="{px:.1f}" x2="{px:.1f}" y1="{box.top}" y2="{box.top + box.inner_h}" class="grid"/>'
                     f'<text x="{px:.1f}" y="{box.top + box.inner_h + 16}" text-anchor="middle">{text}</text>')
    for py, text in yt:
        parts.append(f'<line x1="{box.left}" x2="{box.left + box.inner_w}" y1="{py:.1f}" y2="{py:.1f}" class="grid"/>'
                     f'<text x="{box.left - 6}" y="{py + 4:.1f}" text-anchor="end">{text}</text>')
    parts.append(f'<text x="{box.left + box.inner_w / 2}" y="{box.height - 6}" text-anchor="middle">'
                 f'{escape(xlabel)}</text>')
    parts.append(f'<text transform="translate(14,{box.top + box.inner_h / 2}) rotate(-90)" text-anchor="middle">'
                 f'{escape(ylabel)}</text>')
    return "".join(parts)


def error_over_time(stamps: np.ndarray, errors: np.ndarray, title: str = "APE translation (m)") -> str:
    """Per-pose error against time since the first matched pose."""
    box = Box()
    stamps, errors = as_float(stamps), as_float(errors)
    keep = np.isfinite(stamps) & np.isfinite(errors) if stamps.shape == errors.shape else np.zeros(0, bool)
    stamps, errors = stamps[keep], errors[keep]
    if len(stamps) == 0 or not np.isfinite(stamps[-1] - stamps[0]):
        return ""
    idx = _thin(len(stamps))
    t = stamps[idx] - stamps[0]
    e = errors[idx]
    t_hi = float(max(t[-1], 1e-9))
    e_hi = float(max(e.max(), 1e-9)) * 1.05
    px = box.left + t / t_hi * box.inner_w
    py = box.top + box.inner_h - e / e_hi * box.inner_h
    xt = [(box.left + v / t_hi * box.inner_w, f"{v:g}") for v in _ticks(0, t_hi)]
    yt = [(box.top + box.inner_h - v / e_hi * box.inner_h, f"{v:.3g}") for v in _ticks(0, e_hi)]
    body = _frame(box, "time (s)", title, xt, yt) + _polyline(px, py, "est", "error")
    return _svg(box, body, "error-over-time")


def xy_paths(reference: np.ndarray | None, estimate: np.ndarray) -> str:
    """Top view (x right, y up) of the aligned estimate, and of the ground truth when it may be shown."""
    box = Box(width=520, height=520, left=60, right=15, top=15, bottom=40)
    estimate = _finite_xy(estimate)
    reference = None if reference is None else _finite_xy(reference)
    if len(estimate) == 0:
        return ""
    both = estimate if reference is None else np.vstack([reference, estimate])
    lo, hi = both.min(axis=0), both.max(axis=0)
    with np.errstate(over="ignore"):
        span = float(max(hi - lo)) * 1.05 or 1.0
    if not np.isfinite(span):
        return ""
    centre = (lo + hi) / 2
    origin = centre - span / 2
    scale = min(box.inner_w, box.inner_h) / span

    def to_px(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return box.left + (xy[:, 0] - origin[0]) * scale, box.top + box.inner_h - (xy[:, 1] - origin[1]) * scale

    xt = [(box.left + (v - origin[0]) * scale, f"{v:g}") for v in _ticks(origin[0], origin[0] + span)]
    yt = [(box.top + box.inner_h - (v - origin[1]) * scale, f"{v:g}") for v in _ticks(origin[1], origin[1] + span)]
    body = _frame(box, "x (m)", "y (m)", xt, yt)
    if reference is not None:
        body += _polyline(*to_px(reference[_thin(len(reference))]), "gt", "ground truth")
    body += _polyline(*to_px(estimate[_thin(len(estimate))]), "est", "estimate (SE(3)-aligned)")
    return _svg(box, body, "xy-paths")


def _finite_xy(points: object) -> np.ndarray:
    """The x, y columns of the rows that are finite (a stored path may hold nulls or overflowed values)."""
    xy = as_float(points)
    if xy.ndim != 2 or xy.shape[1] < 2:
        return np.zeros((0, 2))
    xy = xy[:, :2]
    return xy[np.isfinite(xy).all(axis=1)]


def _svg(box: Box, body: str, css_id: str) -> str:
    return (f'<svg id="{css_id}" class="plot" viewBox="0 0 {box.width} {box.height}" width="{box.width}" '
            f'height="{box.height}" xmlns="http://www.w3.org/2000/svg" role="img">{body}</svg>')
