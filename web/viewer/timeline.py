"""The timeline's data-presence strip: one row per stream, lit where the stream has messages
(gaps in a recording show as dark stretches), as HTML for a GUI element. No viser in here."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

BINS = 120


@dataclass(frozen=True)
class StreamRow:
    label: str
    colour: tuple[int, int, int]
    stamps: np.ndarray  # absolute seconds


def occupancy(stamps: np.ndarray, start: float, end: float, bins: int = BINS) -> np.ndarray:
    """(bins,) bool: whether any stamp falls in each of `bins` equal spans of [start, end]."""
    out = np.zeros(bins, bool)
    if len(stamps) == 0 or end <= start:
        return out
    idx = np.clip(((np.asarray(stamps) - start) / (end - start) * bins).astype(np.int64), 0, bins - 1)
    out[idx] = True
    return out


def _gradient(occupied: np.ndarray, colour: tuple[int, int, int]) -> str:
    on, off = f"rgb{colour}", "#2a2d33"
    stops, n = [], len(occupied)
    i = 0
    while i < n:
        j = i
        while j < n and occupied[j] == occupied[i]:
            j += 1
        c = on if occupied[i] else off
        stops.append(f"{c} {i * 100 / n:.2f}% {j * 100 / n:.2f}%")
        i = j
    return f"linear-gradient(to right, {', '.join(stops)})"


def presence_html(rows: list[StreamRow], start: float, end: float) -> str:
    if not rows:
        return ""
    lines = []
    for row in rows:
        bar = _gradient(occupancy(row.stamps, start, end), row.colour)
        lines.append(f"<div style='display:flex;align-items:center;gap:4px;font-size:0.7em;line-height:1.1'>"
                     f"<span style='width:6em;overflow:hidden;white-space:nowrap'>{row.label}</span>"
                     f"<span style='flex:1;height:6px;border-radius:1px;background:{bar}'></span></div>")
    return "".join(lines)


def slider_span(start: float, end: float) -> float:
    """The slider's length: the span rounded up to the slider's 0.01 s step (its end label read
    19.999727)."""
    return max(math.ceil(round((end - start) * 100, 6)) / 100, 0.01)
