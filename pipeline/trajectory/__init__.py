"""Trajectories: the shared type, reading every supported file format with checks, and writing.

Importing this package is cheap; pandas is imported on the first read.
"""

from lidarbench.pipeline.trajectory.core import Trajectory
from lidarbench.pipeline.trajectory.formats import FORMAT_NAMES, FORMATS
from lidarbench.pipeline.trajectory.read import TrajectoryFile, parse_trajectory, read_trajectory
from lidarbench.pipeline.trajectory.write import (
    format_trajectory,
    write_euroc,
    write_fastlio_csv,
    write_kitti,
    write_tiers_csv,
    write_trajectory,
    write_tum,
)

__all__ = [
    "FORMATS",
    "FORMAT_NAMES",
    "Trajectory",
    "TrajectoryFile",
    "format_trajectory",
    "parse_trajectory",
    "read_trajectory",
    "write_euroc",
    "write_fastlio_csv",
    "write_kitti",
    "write_tiers_csv",
    "write_trajectory",
    "write_tum",
]
