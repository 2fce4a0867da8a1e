"""Deciding whether stamps are seconds or (milli/micro/nano)seconds, and converting to seconds."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Stamps this large cannot be seconds (1e11 s is over 3000 years).
_NOT_SECONDS = 1e11
# A pose rate between 0.01 Hz and 10 kHz: how a candidate unit is judged plausible.
_MIN_STEP_S, _MAX_STEP_S = 1e-4, 100.0
_SCALES = {"ns": 1_000_000_000, "us": 1_000_000, "ms": 1_000}
_NAMES = {"ns": "nanoseconds", "us": "microseconds", "ms": "milliseconds"}


@dataclass(frozen=True)
class StampUnit:
    """The unit a file's stamps were read in, and the note that tells the user."""

    unit: str  # "s", "ms", "us", "ns" or "index"
    note: str | None  # what was done, for the user; None when stamps were plain seconds


def _median_step(stamps: np.ndarray) -> float:
    steps = np.diff(stamps)
    steps = steps[steps > 0]
    return float(np.median(steps)) if len(steps) else 0.0


def _pick_unit(stamps: np.ndarray) -> str:
    """The first of ns, us, ms whose pose rate is plausible; ns when none is."""
    step = _median_step(stamps)
    for unit, scale in _SCALES.items():
        if _MIN_STEP_S <= step / scale <= _MAX_STEP_S:
            return unit
    return "ns"


def _describe(unit: str, largest: float, expected: str) -> str:
    digits = len(str(int(largest)))
    what = f"{digits}-digit"
    if unit == "ns":
        what += ", epoch time" if digits >= 18 else ", time since sensor start, not epoch time"
    note = f"stamps read as {_NAMES[unit]} ({what}) and converted to seconds"
    if expected == "s":
        note += " (the format specifies seconds)"
    return note


def to_seconds(stamps: np.ndarray, int_stamps: np.ndarray | None, expected: str) -> tuple[np.ndarray, StampUnit]:
    """Stamps in float64 seconds and the unit they were read in.

    `int_stamps` (int64) holds the exact values when the file had integer stamps, so 19-digit
    nanoseconds are split into whole seconds and a remainder instead of losing digits in float64.
    `expected` is the unit the format specifies; a disagreement is said in the note.
    """
    largest = float(np.max(np.abs(stamps))) if len(stamps) else 0.0
    if largest < _NOT_SECONDS:
        note = None
        if expected == "ns" and len(stamps):
            note = "stamps are small enough to be seconds although the format specifies nanoseconds: read as seconds"
        return np.asarray(stamps, dtype=np.float64), StampUnit("s", note)
    unit = _pick_unit(stamps)
    scale = _SCALES[unit]
    if int_stamps is not None:
        whole, rest = np.divmod(int_stamps, scale)
        seconds = whole.astype(np.float64) + rest.astype(np.float64) / scale
    else:
        seconds = np.asarray(stamps, dtype=np.float64) / scale
    return seconds, StampUnit(unit, _describe(unit, largest, expected))
