"""When a trajectory counts as diverged (reported as N/A, like Table III of the paper).

The paper prints N/A "when odometry estimations diverge" without a numeric rule. Ours, configurable:

* coverage below ``min_coverage`` (default 0.5): the estimate stopped, or lost track for, more than
  half of the ground-truth time span — the typical failure of a SLAM run that crashed or was reset;
* APE translation RMSE above ``max_rmse`` metres (default 5.0; the largest published value in
  Table III is 1.7 m, so 5 m separates "poor" from "lost");
* fewer than ``min_matched`` matched poses (default 2: nothing to score).

Either bound can be disabled with None.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass


@dataclass(frozen=True)
class DivergedRule:
    """The bounds of the module docstring; None disables one."""

    min_coverage: float | None = 0.5
    max_rmse: float | None = 5.0
    min_matched: int = 2

    def judge(self, coverage: float, matched: int, rmse_trans: float | None) -> tuple[bool, str | None]:
        """(diverged, reason). ``rmse_trans`` is the APE translation RMSE in metres (None if unknown)."""
        reasons = []
        if matched < self.min_matched:
            reasons.append(f"only {matched} matched poses (minimum {self.min_matched})")
        if self.min_coverage is not None and coverage < self.min_coverage:
            reasons.append(f"coverage {coverage:.1%} < {self.min_coverage:.0%} of the ground-truth span")
        if self.max_rmse is not None and rmse_trans is not None and rmse_trans > self.max_rmse:
            reasons.append(f"APE translation RMSE {rmse_trans:.3f} m > {self.max_rmse:g} m")
        return (bool(reasons), "; ".join(reasons) or None)

    def to_dict(self) -> dict[str, float | int | None]:
        return asdict(self)
