"""A Hilti-SLAM-Challenge-style points score from the aligned position errors.

Each checkpoint earns points by its APE translation error, with the bands the Hilti SLAM Challenge
2023 published: < 0.5 cm: 20, < 1 cm: 10, < 3 cm: 6, < 6 cm: 5, < 10 cm: 3, < 40 cm: 1, otherwise 0
(a parameter, so other editions' bands can be used). The score is the points earned over the maximum
possible (20 per checkpoint), in percent. Checkpoints are
all matched poses by default, or ``checkpoints`` poses evenly spaced over the matched ones (the
challenge scores a few surveyed control points; ground-truth poses stand in for them here).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

HILTI_BANDS: tuple[tuple[float, int], ...] = ((0.005, 20), (0.01, 10), (0.03, 6), (0.06, 5), (0.10, 3), (0.40, 1))


@dataclass(frozen=True)
class PointsScore:
    """The points earned by the checkpoints and the bands that gave them."""

    score_percent: float
    points: int
    max_points: int
    checkpoints: int
    bands: tuple[tuple[float, int], ...] = HILTI_BANDS

    def to_dict(self) -> dict[str, object]:
        return {
            "score_percent": self.score_percent,
            "points": self.points,
            "max_points": self.max_points,
            "checkpoints": self.checkpoints,
            "bands": [{"max_error_m": e, "points": p} for e, p in self.bands],
        }


def points_score(
    errors: np.ndarray, bands: tuple[tuple[float, int], ...] = HILTI_BANDS, checkpoints: int | None = None
) -> PointsScore:
    """Score translation errors (metres). ``bands``: (error limit, points), sorted by limit; an error
    earns the points of the first band whose limit it is strictly below."""
    if checkpoints is not None and 0 < checkpoints < len(errors):
        errors = errors[np.linspace(0, len(errors) - 1, checkpoints).round().astype(int)]
    limits = np.array([b[0] for b in bands])
    values = np.array([b[1] for b in bands] + [0])
    # side="right": an error equal to a limit falls in the next band ("< 1 cm", not "<= 1 cm").
    earned = values[np.searchsorted(limits, errors, side="right")]
    best = int(values.max())
    total = int(earned.sum())
    maximum = best * len(errors)
    return PointsScore(100.0 * total / maximum if maximum else 0.0, total, maximum, len(errors), bands)
