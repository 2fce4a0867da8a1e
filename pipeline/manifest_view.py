"""The manifest's lookup rules without its schema: a light, unvalidated view of data_manifest.json.

`lidarbench ape --extrinsic OS0` needs one 4x4 matrix from the manifest; validating the whole file
with pydantic costs more than scoring two trajectories (~0.15 s of imports). The rules that both
paths need live here once — where the manifest is, how a sensor is named, how an extrinsic becomes a
matrix — and `pipeline.manifest` (the validated models, `load_manifest`) uses them too. The shipped
manifest is validated by the test suite and by every `load_manifest`.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from importlib.resources import files
from pathlib import Path
from typing import Any

import numpy as np
from lidarbench.pipeline.errors import UnknownNameError

# The manifest and the dataset files it names (paths relative to this root) are package data of `lidarbench`:
# in a checkout lidarbench/data_manifest.json and lidarbench/data are symlinks to the top-level copies.
PACKAGE_ROOT = Path(str(files("lidarbench")))
DEFAULT_MANIFEST = PACKAGE_ROOT / "data_manifest.json"
EXTRINSIC_KINDS = ("published", "nominal")


def manifest_path(path: str | Path | None = None) -> Path:
    """The manifest to read: `path`, else $LIDARBENCH_MANIFEST, else the package's."""
    return Path(path or os.environ.get("LIDARBENCH_MANIFEST") or DEFAULT_MANIFEST)


def read_raw(path: str | Path | None = None) -> dict[str, Any]:
    with open(manifest_path(path), encoding="utf-8") as f:
        return json.load(f)


def match_sensor(sensors: Sequence[tuple[str, str]], name_or_key: str) -> int:
    """Index of the sensor whose key or name (case-insensitive) is `name_or_key`, among (key, name)
    pairs; KeyError naming the known keys otherwise."""
    needle = name_or_key.lower()
    for i, (key, name) in enumerate(sensors):
        if needle in (name.lower(), key.lower()):
            return i
    raise UnknownNameError(f"unknown sensor {name_or_key!r}; known: {', '.join(k for k, _ in sensors)}")


def pose_matrix(translation: Sequence[float], quaternion_xyzw: Sequence[float]) -> np.ndarray:
    """4x4 [R t; 0 1] of a translation and an x, y, z, w quaternion (normalised first)."""
    from lidarbench.pipeline.evaluation.se3 import quaternions_to_matrices

    m = np.eye(4)
    m[:3, :3] = quaternions_to_matrices(np.asarray(quaternion_xyzw, dtype=np.float64)[None])[0]
    m[:3, 3] = translation
    return m


def _sensor_pairs(raw: dict[str, Any]) -> list[tuple[str, str]]:
    return [(s["key"], s["name"]) for s in raw["sensors"]]


def extrinsic_entry(raw: dict[str, Any], sensor: str, kind: str = "published") -> dict[str, Any]:
    """The raw extrinsic record of `sensor` (key or name) in the `kind` set."""
    if kind not in EXTRINSIC_KINDS:
        raise UnknownNameError(f"unknown extrinsic set {kind!r}; known: {', '.join(EXTRINSIC_KINDS)}")
    pairs = _sensor_pairs(raw)
    name = pairs[match_sensor(pairs, sensor)][1]
    for e in raw["extrinsics"][kind]:
        if e["sensor"] == name:
            return e
    raise UnknownNameError(f"no {kind} extrinsic for sensor {name}")


def extrinsic_matrix(sensor: str, kind: str = "published", path: str | Path | None = None) -> np.ndarray:
    """Sensor-to-base_link 4x4 matrix of `sensor` from the manifest, without schema validation."""
    e = extrinsic_entry(read_raw(path), sensor, kind)
    return pose_matrix(e["translation"], e["quaternion_xyzw"])


def published_rotations(path: str | Path | None = None) -> dict[str, np.ndarray]:
    """Sensor key -> 3x3 sensor-to-base_link rotation of every published extrinsic."""
    raw = read_raw(path)
    key_of = {name: key for key, name in _sensor_pairs(raw)}
    return {
        key_of.get(e["sensor"], e["sensor"]): pose_matrix(e["translation"], e["quaternion_xyzw"])[:3, :3]
        for e in raw["extrinsics"]["published"]
    }
