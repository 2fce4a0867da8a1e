"""Checks on the poses themselves: count, stamp order, duplicates, and orientation validity.

Policies (documented here because they change what gets scored):
- Stamps must not decrease: a decrease is an error naming both lines.
- Equal consecutive stamps are a warning. By default every pose is kept, as evo 1.38.1 keeps
  them, so scores stay identical to evo's and pose counts match the dataset's; `duplicates="first"`
  keeps the first pose of each stamp and `"mean"` averages the positions (and the quaternions,
  sign-aligned, then normalised) of the poses sharing a stamp.
- Quaternions within QUAT_SILENT of unit norm are kept as read (text rounding; every consumer
  normalises, as evo's quaternion_matrix does, and normalising twice would change the last digits
  of UTM-scale scores); within
  QUAT_FIXABLE they are normalised with a warning; beyond that (or zero, as in GT_road03.csv)
  the orientation of the whole file is unusable: positions are kept, has_orientation=False, and
  the trajectory is scored position-only.
- KITTI rotation matrices are scored as they are, as evo does (real files print 9 digits and are
  off orthonormal by 1e-7..1e-6): they are kept beside their nearest-rotation quaternions. Far from
  a rotation (beyond QUAT_FIXABLE, or det <= 0) the orientation is unusable as above. Replacing them
  by their nearest rotations is an explicit choice (``repair_rotations``), reported as a warning.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from lidarbench.pipeline.diagnostics import Finding, InputError, Severity
from lidarbench.pipeline.trajectory.report import report_rows

# Finite but absurd values overflow the squares and products of alignment (1e300**2 is inf) and stand for no
# real run: 1e8 m is beyond any Earth-bound frame (ECEF and UTM stay under 1e7 m), 1e11 s is the year 5138.
MAX_ABS_POSITION_M = 1e8
MAX_ABS_STAMP_S = 1e11
QUAT_SILENT = 1e-5
QUAT_FIXABLE = 1e-2
DUPLICATE_POLICIES = ("keep", "first", "mean")
UNUSABLE_ORIENTATION = "orientation unusable"  # starts the finding of a file scored position-only

LineOf = Callable[[int], int]


def check_count(n: int, min_poses: int, path: str, findings: list[Finding]) -> None:
    """Raise InputError (with the findings so far) when there are fewer than `min_poses` poses."""
    if n < min_poses:
        message = f"only {n} pose{'s' if n != 1 else ''} in the file; at least {min_poses} are needed to score it"
        raise InputError([*findings, Finding(Severity.ERROR, message, path)])


def check_stamps(stamps: np.ndarray, line_of: LineOf, path: str, findings: list[Finding]) -> np.ndarray:
    """Append stamp-order errors and duplicate warnings; return the rows that repeat a stamp."""
    steps = np.diff(stamps)
    back = np.flatnonzero(steps < 0)
    report_rows(
        findings, Severity.ERROR, path, back + 1, line_of,
        lambda r: (
            f"stamp {float(stamps[r])!r} s is earlier than {float(stamps[r - 1])!r} s on line {line_of(r - 1)}: "
            "stamps must not decrease (sort the file by time)"
        ),
        "decreasing stamps",
    )  # fmt: skip
    return np.flatnonzero(steps == 0) + 1


def check_magnitudes(
    stamps: np.ndarray, positions: np.ndarray, line_of: LineOf, path: str, findings: list[Finding]
) -> None:
    """Append an error per row whose stamp or position is finite but beyond any real trajectory."""
    big = np.abs(positions) > MAX_ABS_POSITION_M
    rows = np.flatnonzero(big.any(axis=1) | (np.abs(stamps) > MAX_ABS_STAMP_S))

    def describe(r: int) -> str:
        if abs(stamps[r]) > MAX_ABS_STAMP_S:
            return f"stamp {float(stamps[r])!r} s is beyond {MAX_ABS_STAMP_S:g} s: not a real time"
        axis = "xyz"[int(np.argmax(big[r]))]
        value = float(positions[r, int(np.argmax(big[r]))])
        return f"position {axis} = {value!r} m is beyond {MAX_ABS_POSITION_M:g} m: not a real position"

    report_rows(findings, Severity.ERROR, path, rows, line_of, describe, "absurd magnitudes")


def report_duplicates(
    repeats: np.ndarray, stamps: np.ndarray, policy: str, line_of: LineOf, path: str, findings: list[Finding]
) -> None:
    if not len(repeats):
        return
    action = {
        "keep": "all poses kept, as evo does",
        "first": "only the first pose of each stamp kept",
        "mean": "poses sharing a stamp averaged into one",
    }[policy]
    report_rows(
        findings, Severity.WARNING, path, repeats, line_of,
        lambda r: f"stamp {float(stamps[r])!r} s repeats the stamp on line {line_of(r - 1)}",
        f"duplicate stamps ({action})",
    )  # fmt: skip
    if len(repeats) <= 5:
        findings.append(Finding(Severity.WARNING, f"{len(repeats)} duplicate stamps: {action}", path))


def apply_duplicates(
    stamps: np.ndarray, positions: np.ndarray, quaternions: np.ndarray, policy: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if policy == "keep":
        return stamps, positions, quaternions
    starts = np.flatnonzero(np.r_[True, np.diff(stamps) != 0])
    if policy == "first":
        return stamps[starts], positions[starts], quaternions[starts]
    group = np.cumsum(np.r_[True, np.diff(stamps) != 0]) - 1
    counts = np.bincount(group)[:, None]
    mean_pos = np.stack([np.bincount(group, positions[:, k]) for k in range(3)], axis=1) / counts
    # q and -q are one rotation: flip each to the hemisphere of its group's first quaternion.
    signs = np.sign(np.einsum("ij,ij->i", quaternions, quaternions[starts][group]))
    signs[signs == 0] = 1.0
    aligned = quaternions * signs[:, None]
    mean_q = np.stack([np.bincount(group, aligned[:, k]) for k in range(4)], axis=1)
    mean_q /= np.linalg.norm(mean_q, axis=1)[:, None]
    return stamps[starts], mean_pos, mean_q


def check_quaternions(q: np.ndarray, line_of: LineOf, path: str, findings: list[Finding]) -> tuple[np.ndarray, bool]:
    """Unit quaternions (identity when unusable) and whether the orientation is usable."""
    norms = np.sqrt(np.einsum("ij,ij->i", q, q))
    off = np.abs(norms - 1.0)
    if (off > QUAT_FIXABLE).any():
        bad = np.flatnonzero(off > QUAT_SILENT)
        _report_unusable(findings, path, bad, len(q), line_of, lambda r: f"quaternion norm {norms[r]:.6g}")
        return _identity(len(q)), False
    fixed = np.flatnonzero(off > QUAT_SILENT)
    report_rows(
        findings, Severity.WARNING, path, fixed, line_of,
        lambda r: f"quaternion norm {norms[r]:.9f} is not 1: normalised",
        "slightly non-unit quaternions (normalised)",
    )  # fmt: skip
    if not len(fixed):
        return q, True
    out = q.copy()
    out[fixed] /= norms[fixed, None]
    return out, True


def check_rotations(
    r: np.ndarray, line_of: LineOf, path: str, findings: list[Finding], repair: bool = False
) -> tuple[np.ndarray, np.ndarray | None, bool]:
    """(quaternions x, y, z, w of the nearest rotations, the matrices to score, usable) of KITTI
    rotation matrices. The matrices to score are the file's own unless ``repair``."""
    from lidarbench.pipeline.evaluation.se3 import matrices_to_quaternions, nearest_rotations

    gram = np.einsum("nji,njk->nik", r, r) - np.eye(3)
    off = np.max(np.abs(gram), axis=(1, 2))
    det = np.linalg.det(r)
    bad = np.flatnonzero((off > QUAT_FIXABLE) | (det <= 0))
    if len(bad):
        _report_unusable(
            findings, path, bad, len(r), line_of,
            lambda k: f"rotation is not orthonormal (max |R^T R - I| = {off[k]:.3g}, det = {det[k]:.3g})",
        )  # fmt: skip
        return _identity(len(r)), None, False
    nearest = nearest_rotations(r)
    if repair:
        fixed = np.flatnonzero(off > 0.0)
        if len(fixed):
            findings.append(
                Finding(
                    Severity.WARNING,
                    f"{len(fixed)} of {len(r)} rotation matrices replaced by their nearest rotations "
                    f"(--repair-rotations; largest max |R^T R - I| = {off.max():.3g}): scores differ from evo's",
                    path,
                )
            )
        return matrices_to_quaternions(nearest), nearest, True
    far = np.flatnonzero(off > QUAT_SILENT)
    report_rows(
        findings, Severity.WARNING, path, far, line_of,
        lambda k: f"rotation is not orthonormal (max |R^T R - I| = {off[k]:.3g}): scored as it is, as evo does",
        "non-orthonormal rotations (scored as they are; --repair-rotations uses the nearest rotations)",
    )  # fmt: skip
    return matrices_to_quaternions(nearest), np.ascontiguousarray(r, dtype=np.float64), True


def _report_unusable(
    findings: list[Finding], path: str, bad: np.ndarray, n: int, line_of: LineOf, what: Callable[[int], str]
) -> None:
    findings.append(
        Finding(
            Severity.WARNING,
            f"{UNUSABLE_ORIENTATION}: {len(bad)} of {n} orientations are not valid rotations "
            f"(first on line {line_of(bad[0])}: {what(bad[0])}); positions kept, scored position-only",
            path,
            line_of(bad[0]),
        )
    )
    if 1 < len(bad) < n:  # when only some are bad, say where
        report_rows(
            findings, Severity.WARNING, path, bad, line_of, lambda k: f"{what(k)}: not a valid rotation",
            "invalid orientations",
        )  # fmt: skip


def _identity(n: int) -> np.ndarray:
    q = np.zeros((n, 4))
    q[:, 3] = 1.0
    return q
