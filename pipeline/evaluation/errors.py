"""The error raised when a pair of trajectories cannot be scored as asked."""

from __future__ import annotations


class EvaluationError(ValueError):
    """The trajectories are valid but cannot be scored with the requested settings
    (no matching stamps, degenerate alignment, orientation needed but absent, ...)."""
