"""The dataset manifest (data_manifest.json): sequences, sensors, topics, extrinsics, ground truth.

`load_manifest()` is the one way to read it; the pydantic models below are its schema."""

from __future__ import annotations

from functools import cached_property
from pathlib import Path
from typing import Literal

import numpy as np
from lidarbench.pipeline.errors import ManifestError, UnknownNameError
from lidarbench.pipeline.manifest_view import DEFAULT_MANIFEST, PACKAGE_ROOT, manifest_path, match_sensor, pose_matrix
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

__all__ = ["DEFAULT_MANIFEST", "PACKAGE_ROOT", "Manifest", "load_manifest"]

Release = Literal["previous", "enhanced"]
Environment = Literal["indoor", "forest", "road"]
GroundTruthKind = Literal["MOCAP", "SLAM", "SLAM+ICP", "GNSS-RTK", "none"]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class GroundTruthFile(_Model):
    path: str = Field(description="path relative to the package root (the repository root in a checkout)")
    sha256: str = Field(pattern=r"^[0-9a-f]{64}$")
    format: Literal["tum", "tiers_csv", "fastlio_csv"]
    poses: int = Field(gt=0)
    notes: list[str] = Field(default_factory=list)


class GroundTruth(_Model):
    kind: GroundTruthKind
    files: list[GroundTruthFile] = Field(default_factory=list)
    frame: str = Field(description="frame the ground-truth poses describe")

    @model_validator(mode="after")
    def _files_match_kind(self) -> GroundTruth:
        if (self.kind == "none") != (not self.files):
            raise ValueError(f"ground-truth kind {self.kind!r} does not match {len(self.files)} file(s)")
        return self


class Sequence(_Model):
    name: str
    release: Release
    date: str = Field(pattern=r"^\d{4}-\d{2}-\d{2}$")
    size_gb: float = Field(gt=0)
    duration_s: float = Field(gt=0)
    environment: Environment
    description: str
    ground_truth: GroundTruth
    bag_url: str
    bag_compressed: bool = False


class Sensor(_Model):
    key: str = Field(description="short name used in tables, e.g. OS0")
    name: str = Field(description="name as in Table I, e.g. OS0-128")
    type: str
    channels: int | None = None
    fov_h_deg: float | None = None
    fov_v_deg: float | None = None
    angular_res_v_deg: float | None = None
    angular_res_h_deg: float | None = None
    range_m: float | None = None
    rate_hz: float
    points_per_s: int | None = None
    imu: str | None = None
    is_lidar: bool


class Topic(_Model):
    sensor: str
    topic: str
    type: str
    role: str = Field(description="points, imu, range_image, color_image, pose, fix, odometry, ...")


class Extrinsic(_Model):
    """A rigid transform from a sensor frame to base_link: p_base = R @ p_sensor + t."""

    sensor: str
    frame_id: str
    translation: tuple[float, float, float]
    quaternion_xyzw: tuple[float, float, float, float]
    source: str

    def matrix(self) -> np.ndarray:
        return pose_matrix(self.translation, self.quaternion_xyzw)


class Manifest(_Model):
    schema_version: Literal[1]
    dataset: str
    license: str
    paper: str
    sensors: list[Sensor]
    topics: dict[Release, list[Topic]]
    extrinsics: dict[Literal["published", "nominal"], list[Extrinsic]]
    sequences: list[Sequence]

    @model_validator(mode="after")
    def _references_resolve(self) -> Manifest:
        names = {s.name for s in self.sensors}
        for release, topics in self.topics.items():
            for t in topics:
                if t.sensor not in names and t.sensor not in {"MOCAP", "GNSS"}:
                    raise ValueError(f"topic {t.topic} of release {release} names unknown sensor {t.sensor}")
        for kind, extrinsics in self.extrinsics.items():
            for e in extrinsics:
                if e.sensor not in names:
                    raise ValueError(f"{kind} extrinsic names unknown sensor {e.sensor}")
        return self

    @cached_property
    def _sequences(self) -> dict[str, Sequence]:
        return {s.name.lower(): s for s in self.sequences}

    def sequence(self, name: str) -> Sequence:
        try:
            return self._sequences[name.lower()]
        except KeyError:
            known = ", ".join(s.name for s in self.sequences)
            raise UnknownNameError(f"unknown sequence {name!r}; known: {known}") from None

    def sensor(self, name_or_key: str) -> Sensor:
        return self.sensors[match_sensor([(s.key, s.name) for s in self.sensors], name_or_key)]

    def extrinsic(self, sensor: str, kind: Literal["published", "nominal"] = "published") -> Extrinsic:
        name = self.sensor(sensor).name
        for e in self.extrinsics[kind]:
            if e.sensor == name:
                return e
        raise UnknownNameError(f"no {kind} extrinsic for sensor {name}")

    def topics_for(self, release: Release) -> list[Topic]:
        return list(self.topics[release])

    def resolve(self, relative: str) -> Path:
        return PACKAGE_ROOT / relative


def load_manifest(path: str | Path | None = None) -> Manifest:
    """Read and validate the manifest (default: the repository's, or $LIDARBENCH_MANIFEST)."""
    path = manifest_path(path)
    with open(path, encoding="utf-8") as f:
        text = f.read()
    try:
        return Manifest.model_validate_json(text)
    except ValidationError as exc:
        raise ManifestError(f"{path}: not a valid lidarbench manifest: {exc}") from None
