"""Telling when an estimate is expressed in another body frame than its reference.

A trajectory computed from the OS0 and scored against base_link ground truth has every orientation
turned by the OS0's mounting rotation (45 deg about z): T_world_os0 = T_world_base @ E. Alignment
absorbs a world-frame rotation but not this body-frame one, so APE translation hardly notices
(0.027 m either way on Indoor06) while RPE over metres of travel turns it into a confident wrong
number (0.719 m per metre instead of 0.025). The body-frame offset D_i = R_ref_i^T R_est_i is then
the same large rotation at every pose; when it is, we say so and name the manifest sensor whose
sensor-to-base_link rotation it matches, so the user can pass ``--extrinsic SENSOR``.
"""

from __future__ import annotations

import numpy as np
from lidarbench.pipeline.evaluation.alignment import Alignment
from lidarbench.pipeline.evaluation.se3 import nearest_rotations, quaternions_to_matrices, rotation_angles
from lidarbench.pipeline.evaluation.sync import Association

# A body-frame offset smaller than this is calibration noise or drift, not a frame mix-up.
MIN_OFFSET_DEG = 10.0
# The offsets of the poses must agree with their mean to within this (or a quarter of the offset).
MAX_SPREAD_DEG = 5.0
# A sensor is named when its mounting rotation is this close to the offset.
MATCH_DEG = 5.0
_SAMPLE = 2000  # poses looked at: the check must cost nothing next to the score itself


def body_offset(ref_rot: np.ndarray, est_rot: np.ndarray) -> tuple[np.ndarray, float, float]:
    """(mean offset rotation, its angle in degrees, 90th-percentile deviation from it in degrees)."""
    d = np.matmul(np.swapaxes(ref_rot, 1, 2), est_rot)
    mean = nearest_rotations(d.mean(axis=0)[None])[0]
    dev = np.rad2deg(rotation_angles(np.matmul(mean.T[None], d)))
    # the 90th percentile by partition: np.percentile imports numpy.ma on first use (~10 ms)
    k = int(0.9 * (len(dev) - 1))
    return mean, float(np.rad2deg(rotation_angles(mean[None])[0])), float(np.partition(dev, k)[k])


def rotation_offset_warning(
    assoc: Association,
    alignment: Alignment,
    ref_rot: np.ndarray | None,
    est_rot: np.ndarray | None,
    extrinsic_given: bool,
) -> str | None:
    """A warning when the estimate's orientations are consistently offset from the reference's by a
    large fixed rotation, or None."""
    n = len(assoc)
    if n < 3:
        return None
    pick = np.linspace(0, n - 1, min(n, _SAMPLE)).round().astype(np.intp)
    pick = pick[np.r_[True, np.diff(pick) > 0]]  # not np.unique: it imports numpy.ma (~10 ms)
    if ref_rot is None or est_rot is None:
        ref_rot = _matrices(assoc.ref, pick)
        est_rot = alignment.apply_rotations(_matrices(assoc.est, pick))
    else:
        ref_rot, est_rot = ref_rot[pick], est_rot[pick]
    mean, angle, spread = body_offset(ref_rot, est_rot)
    if angle < MIN_OFFSET_DEG or spread > min(MAX_SPREAD_DEG, angle / 4.0):
        return None
    axis = _axis(mean)
    text = (
        f"the estimate's orientation is offset from the reference's by a fixed {angle:.1f} deg rotation "
        f"(about {axis}, within {spread:.1f} deg at 90 % of the poses): the two describe different body frames"
    )
    if extrinsic_given:
        return text + "; the --extrinsic given does not account for it"
    sensor = _matching_sensor(mean)
    if sensor:
        return text + f"; it matches the {sensor} mounting rotation: score with --extrinsic {sensor}"
    return text + "; score with --extrinsic SENSOR (the sensor the estimate was computed from)"


def _matrices(traj: object, pick: np.ndarray) -> np.ndarray:
    rotations = getattr(traj, "rotations", None)
    if rotations is not None:
        return rotations[pick]
    return quaternions_to_matrices(traj.quaternions[pick])  # type: ignore[attr-defined]


def _axis(r: np.ndarray) -> str:
    v = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    norm = np.linalg.norm(v)
    if norm < 1e-9:
        return "an axis near 180 deg"
    v = v / norm
    names = ("x", "y", "z")
    k = int(np.argmax(np.abs(v)))
    if abs(v[k]) > 0.98:
        return f"{'-' if v[k] < 0 else ''}{names[k]}"
    return f"axis ({v[0]:.2f}, {v[1]:.2f}, {v[2]:.2f})"


def _matching_sensor(offset: np.ndarray) -> str | None:
    """The manifest sensor (key) whose published sensor-to-base_link rotation is closest to
    ``offset``, within MATCH_DEG; None when none is or the manifest cannot be read."""
    from lidarbench.pipeline.manifest_view import published_rotations

    try:
        rotations = published_rotations()
    except (OSError, ValueError, KeyError):
        return None
    best, best_angle = None, MATCH_DEG
    for key, r in rotations.items():
        angle = float(np.rad2deg(rotation_angles((r.T @ offset)[None])[0]))
        if angle <= best_angle:
            best, best_angle = key, angle
    return best
