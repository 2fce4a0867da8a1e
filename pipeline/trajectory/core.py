"""The Trajectory type shared by readers, evaluation, server and viewer."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Trajectory:
    """Poses over time.

    stamps: (N,) float64 seconds (for stamp-less formats such as KITTI: the pose index).
    positions: (N, 3) float64 metres.
    quaternions: (N, 4) float64 in x, y, z, w order (TUM order), unit norm to within 1e-5 (as read:
        consumers normalise, as evo does).
    has_orientation: False when the orientations are unusable (e.g. non-unit quaternions in the
        source file); evaluation is then position-only.
    has_stamps: False for formats without time (KITTI); association is then by index.
    rotations: (N, 3, 3) rotation matrices exactly as the file gave them (KITTI), or None. Evaluation
        uses them instead of the quaternions, as evo uses a KITTI file's matrices as they are (printed
        with 9 digits they are off orthonormal by 1e-7..1e-6); ``quaternions`` then hold the nearest
        rotations, for display and conversion.
    """

    stamps: np.ndarray
    positions: np.ndarray
    quaternions: np.ndarray
    has_orientation: bool = True
    has_stamps: bool = True
    meta: dict[str, str] = field(default_factory=dict, compare=False)
    rotations: np.ndarray | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        n = len(self.stamps)
        if self.positions.shape != (n, 3) or self.quaternions.shape != (n, 4):
            raise ValueError(
                f"inconsistent trajectory shapes: stamps {self.stamps.shape}, "
                f"positions {self.positions.shape}, quaternions {self.quaternions.shape}"
            )
        if self.rotations is not None and self.rotations.shape != (n, 3, 3):
            raise ValueError(f"rotations must have shape ({n}, 3, 3), got {self.rotations.shape}")

    def __len__(self) -> int:
        return len(self.stamps)

    @property
    def duration(self) -> float:
        return float(self.stamps[-1] - self.stamps[0]) if len(self) else 0.0

    def subset(self, index: np.ndarray) -> Trajectory:
        return Trajectory(
            self.stamps[index],
            self.positions[index],
            self.quaternions[index],
            self.has_orientation,
            self.has_stamps,
            dict(self.meta),
            None if self.rotations is None else self.rotations[index],
        )

    def path_length(self) -> float:
        if len(self) < 2:
            return 0.0
        return float(np.linalg.norm(np.diff(self.positions, axis=0), axis=1).sum())
