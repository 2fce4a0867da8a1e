"""Uploads the ranking must refuse: a copy of the ground truth, and a trajectory someone already submitted.

Ground-truth copies. An estimate computed independently of the ground truth has errors at least as large as
the ground truth's own: with independent errors the variances add, so the APE RMSE is at least the ground
truth's 1-sigma accuracy. An APE RMSE far below that accuracy therefore means the estimate shares most of
the ground truth's own error, i.e. it was made from the ground-truth file: the file as downloaded, resampled
at other stamps (interpolation keeps the shape), re-framed (any rigid transform, or expressed in a sensor
frame: alignment removes it) or lightly perturbed (noise of a few mm adds little RMSE). Two tests, each
sufficient:

* RMSE < accuracy / 2 (an independent estimate would need to share 3/4 of the ground truth's error
  variance), whatever the stamps;
* RMSE < accuracy and at least half of the estimate's stamps are ground-truth stamps (within 0.1 ms):
  stamps taken from the file, the other sign of a copy.

The accuracies per ground-truth kind: SLAM/NDT-based 2.2 cm (the paper's stationary standard deviation,
smallest axis); MOCAP and GNSS-RTK 1 cm (marker-to-base_link calibration and RTK fix). So a MOCAP sequence
refuses an RMSE under 5 mm (10 mm with copied stamps), a SLAM+ICP one under 11 mm (22 mm). No published
method comes near: Table III's best is 15 mm mean APE on a MOCAP sequence (FAST-LIO, OS0, Indoor06) and
42 mm on a SLAM+ICP one (FAST-LIO, OS1, Indoor08). Measured on Indoor06: the downloaded file scores
2.4 mm, resampled at 10 Hz with 1 mm noise 1.7 mm; the demo estimates (drift + 1 cm noise) 27 mm.

Duplicates. Two uploads are the same trajectory when their parsed poses agree to 1 µs / 1 µm after rounding
(file format, comments, column spacing and number formatting do not matter): `fingerprint`."""

from __future__ import annotations

import hashlib
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

ACCURACY_M = {"mocap": 0.01, "gnss-rtk": 0.01, "slam": 0.022, "slam+icp": 0.022, "ndt": 0.022}
DEFAULT_ACCURACY_M = 0.01
STAMP_TOLERANCE_S = 1e-4
COPIED_STAMPS_SHARE = 0.5


@dataclass(frozen=True)
class CopyVerdict:
    rmse_m: float
    accuracy_m: float
    stamp_share: float
    reason: str


def ground_truth_accuracy(kind: str) -> float:
    return ACCURACY_M.get(kind.strip().lower(), DEFAULT_ACCURACY_M)


def stamp_share(est_stamps: np.ndarray, gt_stamps: np.ndarray, tolerance: float = STAMP_TOLERANCE_S) -> float:
    """Fraction of the estimate's stamps that are one of the ground truth's stamps."""
    est = np.asarray(est_stamps, dtype=np.float64)
    gt = np.sort(np.asarray(gt_stamps, dtype=np.float64))
    if len(est) == 0 or len(gt) == 0:
        return 0.0
    i = np.clip(np.searchsorted(gt, est), 1, len(gt) - 1) if len(gt) > 1 else np.zeros(len(est), dtype=int)
    nearest = np.minimum(np.abs(gt[i] - est), np.abs(gt[i - 1] - est)) if len(gt) > 1 else np.abs(gt[0] - est)
    return float(np.mean(nearest <= tolerance))


def copy_of_ground_truth(rmses_m: Iterable[float], est_stamps: np.ndarray, gt_stamps: np.ndarray,
                         gt_kind: str) -> CopyVerdict | None:
    """A verdict when the estimate reproduces the ground truth, else None. ``rmses_m``: the APE RMSE of
    each frame interpretation tried (as submitted; and as base_link, a downloaded file being in base_link)."""
    values = [float(r) for r in rmses_m if r is not None and np.isfinite(r)]
    if not values:
        return None
    rmse = min(values)
    accuracy = ground_truth_accuracy(gt_kind)
    share = stamp_share(est_stamps, gt_stamps)
    if rmse < accuracy / 2:
        why = f"APE RMSE {1000 * rmse:.1f} mm is below half the ground truth's own accuracy"
    elif rmse < accuracy and share >= COPIED_STAMPS_SHARE:
        why = (f"APE RMSE {1000 * rmse:.1f} mm is below the ground truth's own accuracy and {share:.0%} of "
               "the stamps are the ground truth's")
    else:
        return None
    reason = (f"this trajectory reproduces the ground truth ({why}, {1000 * accuracy:.0f} mm for {gt_kind} ground "
              "truth): an estimate from the sensors cannot agree with the ground truth better than the ground "
              "truth agrees with reality. Uploads made from the ground-truth file are not ranked.")
    return CopyVerdict(rmse, accuracy, share, reason)


def fingerprint(stamps: np.ndarray, positions: np.ndarray, quaternions: np.ndarray | None) -> str:
    """sha256 of the poses rounded to 1 µs / 1 µm / 1e-6 (quaternion sign fixed: q and -q are one rotation)."""
    h = hashlib.sha256()
    h.update(np.round(np.asarray(stamps, dtype=np.float64) * 1e6).astype(np.int64).tobytes())
    h.update(np.round(np.asarray(positions, dtype=np.float64) * 1e6).astype(np.int64).tobytes())
    if quaternions is not None:
        q = np.asarray(quaternions, dtype=np.float64)
        q = np.where(q[:, 3:4] < 0, -q, q)
        h.update(np.round(q * 1e6).astype(np.int64).tobytes())
    return h.hexdigest()
