"""Which sequence a trajectory belongs to, from its stamps: the ground truth whose time span it overlaps
most (every TIERS sequence was recorded at a different time, so spans do not overlap)."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass


@dataclass(frozen=True)
class Span:
    sequence: str
    start: float
    end: float


@dataclass(frozen=True)
class Suggestion:
    sequence: str
    overlap: float  # fraction of the trajectory's span inside the ground truth's


def suggest_sequence(start: float, end: float, spans: Iterable[Span], min_overlap: float = 0.2) -> Suggestion | None:
    """The best-overlapping span's sequence, or None when none covers ``min_overlap`` of [start, end]."""
    length = max(end - start, 1e-9)
    best: Suggestion | None = None
    for span in spans:
        inside = max(0.0, min(end, span.end) - max(start, span.start))
        if end - start <= 0:  # a single stamp: inside or not
            inside = length if span.start <= start <= span.end else 0.0
        overlap = inside / length
        if overlap >= min_overlap and (best is None or overlap > best.overlap):
            best = Suggestion(span.sequence, overlap)
    return best
