"""Writing a Trajectory in every format lidarbench reads (synthetic estimates, exports).

Values are written with Python's shortest round-trip representation, so reading a written file
gives back exactly the same float64 numbers. Nanosecond formats get integer stamps computed from
whole seconds and the remainder, so epoch stamps do not lose digits.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from lidarbench.pipeline.trajectory.core import Trajectory
from lidarbench.pipeline.trajectory.formats import spec_for

EUROC_HEADER = "#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z []"


def stamps_ns(stamps: np.ndarray) -> np.ndarray:
    """float64 seconds -> int64 nanoseconds, rounded to the nearest nanosecond."""
    whole = np.floor(stamps)
    rest = np.rint((stamps - whole) * 1e9).astype(np.int64)
    return whole.astype(np.int64) * 1_000_000_000 + rest


def _rows(fmt: str, table: list[list[float | int]]) -> str:
    return "".join(fmt % tuple(row) for row in table)


def _tum(traj: Trajectory) -> str:
    table = np.column_stack([traj.stamps, traj.positions, traj.quaternions]).tolist()
    return _rows(" ".join(["%r"] * 8) + "\n", table)


def _tiers(traj: Trajectory) -> str:
    from scipy.spatial.transform import Rotation

    # The TIERS files' roll, pitch, yaw are the x-y-z angles of the quaternion (intrinsic Z-Y-X).
    rpy = Rotation.from_quat(traj.quaternions).as_euler("ZYX")[:, ::-1]
    table = np.column_stack([traj.positions, rpy, traj.quaternions]).tolist()
    ns = stamps_ns(traj.stamps).tolist()
    return _rows("%d," + ",".join(["%r"] * 10) + ", \n", [[s, *row] for s, row in zip(ns, table, strict=True)])


def _kitti(traj: Trajectory) -> str:
    from lidarbench.pipeline.geometry import pose_matrices

    table = pose_matrices(traj.positions, traj.quaternions)[:, :3, :].reshape(-1, 12).tolist()
    return _rows(" ".join(["%r"] * 12) + "\n", table)


def _euroc(traj: Trajectory) -> str:
    table = np.column_stack([traj.positions, traj.quaternions[:, [3, 0, 1, 2]]]).tolist()
    ns = stamps_ns(traj.stamps).tolist()
    body = _rows("%d," + ",".join(["%r"] * 7) + "\n", [[s, *row] for s, row in zip(ns, table, strict=True)])
    return EUROC_HEADER + "\n" + body


_WRITERS = {"tum": _tum, "tiers_csv": _tiers, "fastlio_csv": _tiers, "kitti": _kitti, "euroc": _euroc}


def format_trajectory(traj: Trajectory, fmt: str) -> str:
    """The text of `traj` in format `fmt` (one of FORMAT_NAMES).

    KITTI drops the stamps. fastlio_csv is written like tiers_csv; it only has 13-digit stamps
    when the trajectory's stamps are seconds since sensor start.
    """
    spec_for(fmt)
    return _WRITERS[fmt](traj)


def write_trajectory(path: str | Path, traj: Trajectory, fmt: str) -> Path:
    path = Path(path)
    path.write_text(format_trajectory(traj, fmt), encoding="utf-8")
    return path


def write_tum(path: str | Path, traj: Trajectory) -> Path:
    return write_trajectory(path, traj, "tum")


def write_tiers_csv(path: str | Path, traj: Trajectory) -> Path:
    return write_trajectory(path, traj, "tiers_csv")


def write_fastlio_csv(path: str | Path, traj: Trajectory) -> Path:
    return write_trajectory(path, traj, "fastlio_csv")


def write_kitti(path: str | Path, traj: Trajectory) -> Path:
    return write_trajectory(path, traj, "kitti")


def write_euroc(path: str | Path, traj: Trajectory) -> Path:
    return write_trajectory(path, traj, "euroc")
