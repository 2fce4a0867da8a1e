"""The clock offset between two lidars, from the data: the solid-state lidar's frames, placed with the spinning
lidar's poses at their stamps shifted by a trial offset, fit the map best at the true offset.

The paper's lidars are PTP-synchronised with a latency below 5 ms (Sec. III-B). That is nothing for a still
platform, but turning at 0.5 rad/s, 3 ms moves a point 20 m away by 3 cm: on the realistic twins (3.1 ms between
the OS0 and the Avia) the dense map's completeness in the 20-40 m band was 0.878 without the offset and 0.900 with
it (road/305, raw voxel means). Still frames say nothing about the offset, so only the frames with the most motion
vote, and a recording without enough motion keeps offset 0 and says so."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class ClockConfig:
    """How the offset is searched for (`DenseConfig.clock`)."""

    enabled: bool = True
    search_ms: float = 10.0  # +-, twice the paper's stated latency bound
    step_ms: float = 1.0  # then a parabola through the best step and its neighbours
    frames: int = 12  # the frames whose points move most per ms of offset vote
    points_per_frame: int = 2000
    # a placed point is an inlier when a map point is this close: well above the map's few mm, and small against
    # what a few ms move the far points of a turning platform
    inlier_m: float = 0.03
    # mm per ms of offset (rotation rate x median range + speed) the best frame needs for the offset to be
    # observable: 1 ms then moves its points by a tenth of the inlier radius
    min_motion_mm_per_ms: float = 3.0


@dataclass(frozen=True)
class ClockOffset:
    """The offset to add to the solid-state lidar's stamps to put them on the spinning lidar's clock."""

    offset_s: float
    observable: bool
    frames: int  # frames that voted
    shifts_ms: tuple[float, ...] = ()  # the trial offsets and, per offset, the voting frames' inlier share
    inlier_share: tuple[float, ...] = ()
    note: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {
            "offset_ms": 1e3 * self.offset_s,
            "observable": self.observable,
            "frames": self.frames,
            "note": self.note,
            "inlier_share_at_zero": self._share_at(0.0),
            "inlier_share_at_offset": max(self.inlier_share) if self.inlier_share else None,
        }

    def _share_at(self, shift_ms: float) -> float | None:
        if not self.shifts_ms:
            return None
        return self.inlier_share[int(np.argmin(np.abs(np.asarray(self.shifts_ms) - shift_ms)))]


def fixed_offset(offset_s: float) -> ClockOffset:
    """An offset the user gave (no search)."""
    return ClockOffset(offset_s, True, 0, note="given")


def _peak(shifts: np.ndarray, share: np.ndarray) -> float:
    """The maximum of the parabola through the best trial offset and its neighbours; the middle of a run of equal
    best shares (a scene whose points all fit within the inlier radius over several steps); the best one at an
    end."""
    k = int(np.argmax(share))
    run = k
    while run + 1 < len(share) and share[run + 1] >= share[k] - 1e-12:
        run += 1
    if run > k and k > 0 and run < len(share) - 1:
        return float(0.5 * (shifts[k] + shifts[run]))
    if run == len(share) - 1:
        return float(shifts[-1])
    if k == 0 or k == len(share) - 1:
        return float(shifts[k])
    a, b, c = share[k - 1], share[k], share[k + 1]
    curve = a - 2 * b + c
    step = shifts[1] - shifts[0]
    return float(shifts[k] + (0.5 * (a - c) / curve * step if curve < 0 else 0.0))


def estimate_offset(motion_mm_per_ms: Sequence[float], place: Callable[[int, float], np.ndarray],
                    reference: np.ndarray, config: ClockConfig) -> ClockOffset:  # fmt: skip
    """The offset (s) at which frames fit `reference` (map points, (M, 3)) best. `motion_mm_per_ms[i]`: how far
    frame i's points move per ms of offset; `place(i, offset_s)`: frame i's sampled points in the map frame with
    its stamps shifted by offset_s."""
    from lidarbench.pipeline.mapping.kernels import PointGrid

    motion = np.asarray(motion_mm_per_ms, dtype=np.float64)
    if not len(motion) or not len(reference):
        return ClockOffset(0.0, False, 0, note="no solid-state frames or no map to fit them to")
    best = float(motion.max())
    if best < config.min_motion_mm_per_ms:
        return ClockOffset(0.0, False, 0, note=f"too little motion ({best:.2f} mm/ms at most): offset kept at 0")
    chosen = np.argsort(-motion, kind="stable")[: config.frames]
    chosen = chosen[motion[chosen] >= config.min_motion_mm_per_ms]
    grid = PointGrid.of(reference, config.inlier_m)
    n = int(round(config.search_ms / config.step_ms))
    shifts = config.step_ms * np.arange(-n, n + 1)
    share = np.zeros(len(shifts))
    for k, shift in enumerate(shifts):
        placed = [place(int(i), 1e-3 * shift) for i in chosen]
        inside = np.concatenate([grid.any_within(p, config.inlier_m) for p in placed if len(p)])
        share[k] = float(inside.mean()) if len(inside) else 0.0
    offset_ms = _peak(shifts, share)
    curve = (tuple(shifts.tolist()), tuple(share.tolist()))
    if abs(offset_ms) >= config.search_ms:  # the fit still improves past the search: no trusted offset
        note = f"best fit at the edge of the +-{config.search_ms:g} ms search: offset kept at 0"
        return ClockOffset(0.0, False, len(chosen), *curve, note=note)
    return ClockOffset(1e-3 * offset_ms, True, len(chosen), *curve)
