"""Calibration results: per-sensor extrinsic, residuals, difference to the published values;
written as JSON (read back by the viewer and by scoring) and as a URDF fragment."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from lidarbench.pipeline.calibration.residuals import Residuals
from lidarbench.pipeline.errors import CalibrationError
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
    weak: list[str] = field(default_factory=list)  # directions the moments did not constrain (held at the guess)
    weak_directions: list[dict] = field(default_factory=list)  # the same as kind, vector, sigma, sigma_best

    def to_dict(self) -> dict:
        q = Rotation.from_matrix(self.extrinsic[:3, :3]).as_quat()
        return {
            "sensor": self.sensor, "frame_id": self.frame_id,
            "translation": self.extrinsic[:3, 3].tolist(), "quaternion_xyzw": q.tolist(),
            "matrix": self.extrinsic.tolist(), "initial_matrix": self.initial.tolist(),
            "residuals": asdict(self.residuals), "residuals_initial": asdict(self.residuals_initial),
            "vs_published": asdict(self.vs_published), "moments": self.moments, "unconstrained": self.weak,
            "unconstrained_directions": self.weak_directions,
        }


@dataclass
class CalibrationResult:
    reference: str = "OS0-128"
    base_link: str = "OS0 frame rotated 45 degrees about z"
    initial: str = "published"
    sensors: list[SensorCalibration] = field(default_factory=list)

    def to_dict(self) -> dict:
        return {"reference": self.reference, "base_link": self.base_link, "initial": self.initial,
                "sensors": [s.to_dict() for s in self.sensors]}

    def write(self, out_dir: Path) -> tuple[Path, Path]:
        out_dir.mkdir(parents=True, exist_ok=True)
        json_path, urdf_path = out_dir / "calibration.json", out_dir / "calibration.urdf"
        json_path.write_text(json.dumps(self.to_dict(), indent=2) + "\n", encoding="utf-8")
        urdf_path.write_text(urdf_fragment(self), encoding="utf-8")
        return json_path, urdf_path


def urdf_fragment(result: CalibrationResult) -> str:
    """Fixed joints base_link -> sensor frame (the URDF convention: child pose in the parent)."""
    lines = ['<?xml version="1.0"?>', '<robot name="tiers_calibrated">', '  <link name="base_link"/>']
    for s in result.sensors:
        roll, pitch, yaw = Rotation.from_matrix(s.extrinsic[:3, :3]).as_euler("xyz")
        x, y, z = s.extrinsic[:3, 3]
        lines += [
            f'  <link name="{s.frame_id}"/>',
            f'  <joint name="base_link_to_{s.frame_id}" type="fixed">',
            '    <parent link="base_link"/>',
            f'    <child link="{s.frame_id}"/>',
            f'    <origin xyz="{x:.6f} {y:.6f} {z:.6f}" rpy="{roll:.7f} {pitch:.7f} {yaw:.7f}"/>',
            "  </joint>",
        ]
    return "\n".join([*lines, "</robot>", ""])


def read_calibration(path: Path) -> dict[str, np.ndarray]:
    """Sensor name -> extrinsic (sensor -> base_link) from a calibration.json, for viewer and scoring."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
        return {s["sensor"]: np.array(s["matrix"], dtype=float) for s in data["sensors"]}
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise CalibrationError(f"{path}: not a lidarbench calibration file ({exc})") from exc
