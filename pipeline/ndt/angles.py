"""Rotation R(roll, pitch, yaw) = Rx(roll) Ry(pitch) Rz(yaw) (PCL's convention) and its first and
second derivatives (Magnusson 2009, eqs. 6.19 and 6.21); the compiled kernels compute them once per
NDT evaluation (_kernels.pose_derivatives), this is their plain entry point."""

from __future__ import annotations

import numpy as np
from lidarbench.pipeline.ndt import _kernels


def rotation_derivatives(angles: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """R (3, 3), dR/d(angle_k) (3, 3, 3) and d2R/d(angle_j)d(angle_k) (9, 3, 3), index 3 j + k."""
    return _kernels.pose_derivatives(np.eye(3), np.ascontiguousarray(angles, dtype=np.float64))
