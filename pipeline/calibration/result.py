"""Calibration results: per-sensor extrinsic, residuals, difference to the published values; written as JSON
(read back through pipeline.calibration.extrinsics, the one reader) and as a URDF fragment.

A calibration keeps its reference lidar: base_link is the OS0 frame turned 45 degrees, so the OS0's extrinsic
is the published one by definition; the JSON records it as "reference_extrinsic" and the URDF has its joint."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from lidarbench.pipeline.calibration.extrinsics import extrinsic_entry, extrinsics_document, write_extrinsics
from lidarbench.pipeline.calibration.residuals import Residuals
from lidarbench.pipeline.manifest import Manifest, load_manifest
from scipy.spatial.transform import Rotation


@dataclass(frozen=True)
class Difference:
    translation_cm: float
    rotation_deg: float


def difference(a: np.ndarray, b: np.ndarray) -> Difference:
    delta = np.linalg.inv(b) @ a
    angle = np.degrees(np.linalg.norm(Rotation.from_matrix(delta[:3, :3]).as_rotvec()))
    return Difference(float(np.linalg.norm(a[:3, 3] - b[:3, 3]) * 100), float(angle))


@dataclass(frozen=True)
class SensorCalibration:
    sensor: str
    frame_id: str
    extrinsic: np.ndarray  # sensor -> base_link, 4x4
    initial: np.ndarray
    residuals: Residuals
    residuals_initial: Residuals
    vs_published: Difference
    moments: list[float]

    def to_dict(self, manifest: Manifest | None = None) -> dict:
        sensor = (manifest or load_manifest()).sensor(self.sensor)
        return extrinsic_entry(
            sensor, self.extrinsic, self.frame_id, initial_matrix=self.initial.tolist(),
            residuals=asdict(self.residuals), residuals_initial=asdict(self.residuals_initial),
            vs_published=asdict(self.vs_published), moments=self.moments,
        )


@dataclass
class CalibrationResult:
    reference: str = "OS0-128"
    base_link: str = "OS0 frame rotated 45 degrees about z"
    initial: str = "published"
    sensors: list[SensorCalibration] = field(default_factory=list)

    def reference_extrinsic(self, manifest: Manifest) -> tuple[str, np.ndarray]:
        """(frame_id, matrix) of the reference lidar: its published extrinsic, which defines base_link."""
        e = manifest.extrinsic(self.reference)
        return e.frame_id, e.matrix()

    def to_dict(self, manifest: Manifest | None = None) -> dict:
        manifest = manifest or load_manifest()
        frame_id, matrix = self.reference_extrinsic(manifest)
        reference = extrinsic_entry(manifest.sensor(self.reference), matrix, frame_id)
        return extrinsics_document(
            [s.to_dict(manifest) for s in self.sensors], reference=self.reference, base_link=self.base_link,
            initial=self.initial, reference_extrinsic=reference,
        )

    def write(self, out_dir: Path, manifest: Manifest | None = None) -> tuple[Path, Path]:
        manifest = manifest or load_manifest()
        out_dir.mkdir(parents=True, exist_ok=True)
        json_path = write_extrinsics(out_dir / "calibration.json", self.to_dict(manifest))
        urdf_path = out_dir / "calibration.urdf"
        urdf_path.write_text(urdf_fragment(self, manifest), encoding="utf-8")
        return json_path, urdf_path


def urdf_fragment(result: CalibrationResult, manifest: Manifest | None = None) -> str:
    """Fixed joints base_link -> sensor frame (the URDF convention: child pose in the parent), the reference
    lidar first."""
    manifest = manifest or load_manifest()
    lines = ['<?xml version="1.0"?>', '<robot name="tiers_calibrated">', '  <link name="base_link"/>']
    joints = [result.reference_extrinsic(manifest), *((s.frame_id, s.extrinsic) for s in result.sensors)]
    for frame_id, extrinsic in joints:
        roll, pitch, yaw = Rotation.from_matrix(extrinsic[:3, :3]).as_euler("xyz")
        x, y, z = extrinsic[:3, 3]
        lines += [
            f'  <link name="{frame_id}"/>',
            f'  <joint name="base_link_to_{frame_id}" type="fixed">',
            '    <parent link="base_link"/>',
            f'    <child link="{frame_id}"/>',
            f'    <origin xyz="{x:.6f} {y:.6f} {z:.6f}" rpy="{roll:.7f} {pitch:.7f} {yaw:.7f}"/>',
            "  </joint>",
        ]
    return "\n".join([*lines, "</robot>", ""])
