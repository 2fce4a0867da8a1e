"""Small rigid-body helpers (quaternions in x, y, z, w order; 4x4 homogeneous matrices)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def pose_matrix(translation: np.ndarray, quaternion_xyzw: np.ndarray) -> np.ndarray:
    """One 4x4 matrix from a translation (3,) and a quaternion (4,)."""
    m = np.eye(4)
    m[:3, :3] = Rotation.from_quat(quaternion_xyzw).as_matrix()
    m[:3, 3] = translation
    return m


def pose_matrices(positions: np.ndarray, quaternions_xyzw: np.ndarray) -> np.ndarray:
    """(N, 4, 4) matrices from (N, 3) positions and (N, 4) quaternions."""
    m = np.zeros((len(positions), 4, 4))
    m[:, :3, :3] = Rotation.from_quat(quaternions_xyzw).as_matrix()
    m[:, :3, 3] = positions
    m[:, 3, 3] = 1.0
    return m


def matrices_to_pose(m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split (N, 4, 4) matrices into positions (N, 3) and quaternions xyzw (N, 4)."""
    return m[..., :3, 3].copy(), Rotation.from_matrix(m[..., :3, :3]).as_quat()


def ypr_matrix(x: float, y: float, z: float, yaw: float, pitch: float, roll: float) -> np.ndarray:
    """The transform of ROS static_transform_publisher `x y z yaw pitch roll` (and URDF rpy)."""
    m = np.eye(4)
    m[:3, :3] = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix()
    m[:3, 3] = [x, y, z]
    return m


def invert(m: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms (4, 4) or (N, 4, 4)."""
    r = np.swapaxes(m[..., :3, :3], -1, -2)
    out = np.zeros_like(m)
    out[..., :3, :3] = r
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", r, m[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out
