"""The trajectory file formats lidarbench reads and writes, and where each keeps its numbers."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FormatSpec:
    """What a format's rows look like.

    column_counts: accepted numbers of values per row (without the empty field a trailing comma makes).
    column_names: names of the columns, used in messages ("column 3 (y)").
    stamp_unit: the unit the format specifies ("s", "ns"; "index" when it has no stamps). The
        reader still checks the magnitude and reports what it actually used.
    trailing_comma: written rows end with ", " (the TIERS CSVs); optional when reading.
    comma: written with commas (True) or spaces.
    """

    name: str
    column_counts: tuple[int, ...]
    column_names: tuple[str, ...]
    stamp_unit: str
    trailing_comma: bool
    comma: bool
    summary: str

    def column_label(self, column: int) -> str:
        """'column 3 (y)' for a 1-based column number."""
        name = self.column_names[column - 1] if column <= len(self.column_names) else "extra"
        return f"column {column} ({name})"

    def expected_columns(self) -> str:
        return " or ".join(str(n) for n in self.column_counts)


_TIERS_COLUMNS = ("stamp_ns", "x", "y", "z", "roll", "pitch", "yaw", "qx", "qy", "qz", "qw")
_EUROC_COLUMNS = (
    "timestamp [ns]", "p_RS_R_x", "p_RS_R_y", "p_RS_R_z", "q_RS_w", "q_RS_x", "q_RS_y", "q_RS_z",
    "v_RS_R_x", "v_RS_R_y", "v_RS_R_z", "b_w_RS_S_x", "b_w_RS_S_y", "b_w_RS_S_z",
    "b_a_RS_S_x", "b_a_RS_S_y", "b_a_RS_S_z",
)  # fmt: skip

FORMATS: dict[str, FormatSpec] = {
    "tum": FormatSpec(
        "tum", (8,), ("stamp", "x", "y", "z", "qx", "qy", "qz", "qw"), "s", False, False,
        "TUM: stamp x y z qx qy qz qw",
    ),
    "tiers_csv": FormatSpec(
        "tiers_csv", (11,), _TIERS_COLUMNS, "ns", True, True,
        "TIERS OptiTrack CSV: epoch ns, x, y, z, roll, pitch, yaw, qx, qy, qz, qw,",
    ),
    "fastlio_csv": FormatSpec(
        "fastlio_csv", (11,), _TIERS_COLUMNS, "ns", True, True,
        "FAST-LIO CSV: ns since sensor start, x, y, z, roll, pitch, yaw, qx, qy, qz, qw,",
    ),
    "kitti": FormatSpec(
        "kitti", (12,),
        ("r11", "r12", "r13", "tx", "r21", "r22", "r23", "ty", "r31", "r32", "r33", "tz"),
        "index", False, False,
        "KITTI: 12 values of the row-major 3x4 pose matrix, no stamps",
    ),
    "euroc": FormatSpec(
        "euroc", (8, 17), _EUROC_COLUMNS, "ns", False, True,
        "EuRoC ground truth CSV: ns, p_RS_R xyz, q_RS wxyz[, velocity, gyro bias, accel bias]",
    ),
}  # fmt: skip

FORMAT_NAMES = tuple(FORMATS)


def spec_for(fmt: str) -> FormatSpec:
    try:
        return FORMATS[fmt]
    except KeyError:
        raise ValueError(f"unknown trajectory format {fmt!r}; known: {', '.join(FORMAT_NAMES)}") from None


def split_pose_columns(fmt: str, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions (N, 3) and the orientation columns of a numeric table.

    The orientation is quaternions (N, 4) in x, y, z, w order, or for KITTI rotation matrices (N, 3, 3).
    """
    if fmt == "kitti":
        m = values[:, :12].reshape(-1, 3, 4)
        return np.ascontiguousarray(m[:, :, 3]), np.ascontiguousarray(m[:, :, :3])
    if fmt == "tum":
        return values[:, 1:4], values[:, 4:8]
    if fmt in ("tiers_csv", "fastlio_csv"):
        return values[:, 1:4], values[:, 7:11]
    if fmt == "euroc":
        return values[:, 1:4], values[:, [5, 6, 7, 4]]  # w, x, y, z on disk
    raise ValueError(f"unknown trajectory format {fmt!r}")
