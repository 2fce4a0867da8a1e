"""The error raised when a pair of trajectories cannot be scored as asked."""

from __future__ import annotations

from lidarbench.pipeline.errors import LidarbenchError

# ValueError stays a second base: server/submitting.py catches scoring failures as ValueError (with the
# trajectory package's remaining ValueErrors).


class EvaluationError(LidarbenchError, ValueError):
    """The trajectories are valid but cannot be scored with the requested settings
    (no matching stamps, degenerate alignment, orientation needed but absent, ...)."""
