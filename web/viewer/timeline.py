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


CURSOR_STEP = 0.25  # per cent of the strip: the cursor is redrawn when it moves this far, not every tick


def cursor_percent(t: float, start: float, end: float) -> float:
    """Where time t sits on the strip, in per cent, rounded to CURSOR_STEP."""
    if end <= start:
        return 0.0
    share = min(max((t - start) / (end - start), 0.0), 1.0) * 100
    return round(share / CURSOR_STEP) * CURSOR_STEP


@dataclass(frozen=True)
class PresenceStrip:
    """The strip of one sequence: the rows' bars are worked out once (a long bag's IMU has hundreds of
    thousands of stamps), the cursor is placed per call."""

    bars: tuple[tuple[str, str], ...]  # (label, CSS background) per row

    @classmethod
    def of(cls, rows: list[StreamRow], start: float, end: float) -> PresenceStrip:
        return cls(tuple((row.label, _gradient(occupancy(row.stamps, start, end), row.colour)) for row in rows))

    def html(self, cursor: float | None = None) -> str:
        """The strip, with the current-time cursor at `cursor` per cent (cursor_percent) when given:
        a white mark across every row at the same place."""
        mark = "" if cursor is None else (
            f"<span class='lb-cursor' style='position:absolute;left:calc({cursor:.2f}% - 1px);top:-2px;"
            "bottom:-2px;width:2px;background:#ff4040;box-shadow:0 0 2px #000'></span>")
        return "".join(
            f"<div style='display:flex;align-items:center;gap:4px;font-size:0.7em;line-height:1.1'>"
            f"<span style='width:6em;overflow:hidden;white-space:nowrap' title='{label}'>{label}</span>"
            f"<span style='flex:1;position:relative;height:6px;border-radius:1px;background:{bar}'>"
            f"{mark}</span></div>" for label, bar in self.bars)


def slider_span(start: float, end: float) -> float:
    """The slider's length: the span rounded up to the slider's 0.01 s step (its end label read
    19.999727)."""
    return max(math.ceil(round((end - start) * 100, 6)) / 100, 0.01)
