"""Reading a trajectory file of any supported format into a checked Trajectory."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from lidarbench.pipeline.diagnostics import Finding, InputError, Severity
from lidarbench.pipeline.trajectory import validate
from lidarbench.pipeline.trajectory.core import Trajectory
from lidarbench.pipeline.trajectory.detect import Layout, detect_layout
from lidarbench.pipeline.trajectory.formats import spec_for, split_pose_columns
from lidarbench.pipeline.trajectory.table import Table, read_table
from lidarbench.pipeline.trajectory.text import check_text
from lidarbench.pipeline.trajectory.units import to_seconds


@dataclass(frozen=True)
class TrajectoryFile:
    """A trajectory as read from a file, with what the reader decided and found.

    format: one of FORMAT_NAMES; detected: True when auto-detected, False when given.
    time_unit: unit the stamps were read in ("s", "ns", also "us"/"ms"; "index" for KITTI).
    findings: warnings only (errors raise InputError), including the unit conversion note.
    """

    trajectory: Trajectory
    format: str
    time_unit: str
    findings: list[Finding]
    detected: bool
    path: str

    @property
    def warnings(self) -> list[str]:
        return [str(f) for f in self.findings]

    def describe(self) -> str:
        how = "auto-detected" if self.detected else "given"
        return f"{self.path}: {len(self.trajectory)} poses, format {self.format} ({how}), stamps in {self.time_unit}"


def read_trajectory(
    path: str | Path,
    fmt: str | None = None,
    *,
    min_poses: int = 2,
    duplicates: str = "keep",
    repair_rotations: bool = False,
) -> TrajectoryFile:
    """Read and check a trajectory file; `fmt` None auto-detects. Raises InputError (all findings).
    ``repair_rotations``: score KITTI matrices as their nearest rotations (evo scores them as they are)."""
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise InputError.single(f"cannot read the file: {exc.strerror or exc}", path) from None
    return parse_trajectory(
        data, str(path), fmt, min_poses=min_poses, duplicates=duplicates, repair_rotations=repair_rotations
    )


def parse_trajectory(
    data: bytes | str,
    name: str,
    fmt: str | None = None,
    *,
    min_poses: int = 2,
    duplicates: str = "keep",
    engine: str = "auto",
    repair_rotations: bool = False,
) -> TrajectoryFile:
    """Parse trajectory file contents (e.g. upload bytes); `name` is used in messages.

    duplicates: "keep" (default, as evo), "first" or "mean" — see pipeline.trajectory.validate.
    engine: "auto" (numpy for small files, pandas for large ones), or force "numpy", "pandas" or
    "python" (the line-by-line pass); all give the same result, which the tests check.
    """
    if duplicates not in validate.DUPLICATE_POLICIES:
        raise ValueError(f"duplicates must be one of {validate.DUPLICATE_POLICIES}, not {duplicates!r}")
    raw = data.encode("utf-8") if isinstance(data, str) else bytes(data)
    raw = check_text(raw, name)
    layout = detect_layout(raw, name, fmt)
    spec = spec_for(layout.fmt)
    findings = _header_note(layout, name)
    try:
        table = read_table(raw, layout, spec, name, engine=engine)
    except InputError as exc:
        raise InputError(findings + exc.findings + _format_hint(raw, layout, name, exc.findings)) from None
    return _build(table, layout, name, min_poses, duplicates, findings, repair_rotations)


def _header_note(layout: Layout, path: str) -> list[Finding]:
    if layout.header is None:
        return []
    message = f"read as a column header and skipped: {layout.header[:80]!r}"
    return [Finding(Severity.WARNING, message, path, layout.first_line - 1)]


def _format_hint(raw: bytes, layout: Layout, name: str, findings: list[Finding]) -> list[Finding]:
    """When a given format does not fit, say which format the file looks like."""
    if layout.detected or not any("columns for" in f.message for f in findings):
        return []
    try:
        guess = detect_layout(raw, name).fmt
    except InputError:
        return []
    if guess == layout.fmt:
        return []
    return [Finding(Severity.ERROR, f"the file looks like {guess}, not {layout.fmt}: check the format given", name)]


def _build(
    table: Table,
    layout: Layout,
    path: str,
    min_poses: int,
    duplicates: str,
    findings: list[Finding],
    repair_rotations: bool = False,
) -> TrajectoryFile:
    spec = spec_for(layout.fmt)
    values = table.values
    validate.check_count(len(values), min_poses, path, findings)
    positions, orientation = split_pose_columns(layout.fmt, values)
    if spec.stamp_unit == "index":
        stamps, unit = np.arange(len(values), dtype=np.float64), "index"
    else:
        stamps, stamp_unit = to_seconds(values[:, 0], table.int_stamps, spec.stamp_unit)
        unit = stamp_unit.unit
        if stamp_unit.note:
            findings.append(Finding(Severity.WARNING, stamp_unit.note, path))
    repeats = validate.check_stamps(stamps, table.line_of, path, findings)
    validate.check_magnitudes(stamps, positions, table.line_of, path, findings)
    if any(f.severity is Severity.ERROR for f in findings):
        raise InputError(findings)
    rotations = None
    if layout.fmt == "kitti":
        quaternions, rotations, usable = validate.check_rotations(
            orientation, table.line_of, path, findings, repair_rotations
        )
    else:
        quaternions, usable = validate.check_quaternions(orientation, table.line_of, path, findings)
    validate.report_duplicates(repeats, stamps, duplicates, table.line_of, path, findings)
    stamps, positions, quaternions = validate.apply_duplicates(stamps, positions, quaternions, duplicates)
    validate.check_count(len(stamps), min_poses, path, findings)
    trajectory = Trajectory(
        stamps=stamps,
        positions=np.ascontiguousarray(positions, dtype=np.float64),
        quaternions=np.ascontiguousarray(quaternions, dtype=np.float64),
        has_orientation=usable,
        has_stamps=spec.stamp_unit != "index",
        meta={"source": path, "format": layout.fmt, "time_unit": unit, "parser": table.engine},
        rotations=rotations,
    )
    return TrajectoryFile(trajectory, layout.fmt, unit, findings, layout.detected, path)
