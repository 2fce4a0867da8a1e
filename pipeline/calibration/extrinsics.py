"""Extrinsics: the one reader and writer of sensor -> base_link transforms.

Every set is keyed by the manifest's sensor KEY (OS0, OS1, Velo, Avia, Hori); a file may name a sensor by key
or by name (OS0-128) and the name is resolved here, once. Sources:

* the manifest's "published" and "nominal" sets;
* a file with a "sensors" member, either a list of entries ({"sensor": ..., ...}: a calibration.json written
  by `lidarbench calibrate`) or an object keyed by sensor (a digital twin's *.extrinsics.json). An entry holds
  "matrix" (4x4) or "translation" + "quaternion_xyzw".

A calibration is relative to its reference lidar: base_link is the OS0 frame turned 45 degrees, so the OS0's
extrinsic is the published one by definition. `complete()` fills every sensor a partial set lacks from
another set (the published one) and records which, so that a viewer drawing a calibrated set never draws a
sensor that the calibration did not estimate with an identity transform, and can say which ones it filled.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from lidarbench.pipeline.errors import CalibrationError
from lidarbench.pipeline.manifest import Manifest, Sensor

MANIFEST_KINDS = ("published", "nominal")
REFERENCE_KEY = "OS0"  # the calibration reference: base_link is defined from it
CONVENTION = "sensor -> base_link: p_base = R p_sensor + t"
_GEOMETRY = ("sensor", "matrix", "translation", "quaternion_xyzw")


class ExtrinsicsError(CalibrationError, ValueError):
    """An extrinsics file that cannot be read, or a set without the sensor asked for. The message names the
    file and the problem. (A ValueError too, for callers that predate the error hierarchy.)"""


@dataclass(frozen=True, eq=False)
class ExtrinsicSet(Mapping[str, np.ndarray]):
    """Sensor key -> 4x4 sensor->base_link. `source` is "published", "nominal" or the file read; `filled` the
    keys taken from another set by `complete()`; `reference` the reference lidar's key of a calibration;
    `details` each entry's other fields as the file has them (a calibration's residuals, vs_published, ...);
    `meta` the file's top-level fields besides the entries."""

    matrices: dict[str, np.ndarray]
    source: str
    filled: tuple[str, ...] = ()
    reference: str | None = None
    meta: dict[str, Any] = field(default_factory=dict)
    details: dict[str, dict[str, Any]] = field(default_factory=dict)

    def __getitem__(self, key: str) -> np.ndarray:
        return self.matrices[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self.matrices)

    def __len__(self) -> int:
        return len(self.matrices)

    def matrix(self, manifest: Manifest, sensor: str) -> np.ndarray:
        """The extrinsic of a sensor named by key or name; ExtrinsicsError naming the source when absent."""
        s = manifest.sensor(sensor)
        if s.key not in self.matrices:
            have = ", ".join(self.matrices) or "none"
            raise ExtrinsicsError(f"{self.source} has no extrinsic for {s.name} ({s.key}); it has: {have}")
        return self.matrices[s.key]

    def complete(self, fallback: ExtrinsicSet, keys: list[str] | None = None) -> ExtrinsicSet:
        """This set plus every sensor of `keys` (default: the fallback's) it lacks, taken from `fallback`."""
        wanted = keys if keys is not None else list(fallback)
        missing = tuple(k for k in wanted if k not in self.matrices and k in fallback)
        if not missing:
            return self
        merged = {**self.matrices, **{k: fallback[k] for k in missing}}
        return ExtrinsicSet(merged, self.source, self.filled + missing, self.reference, self.meta, self.details)

    def note(self) -> str | None:
        """What the UI should say about filled sensors (None when nothing was filled)."""
        if not self.filled:
            return None
        return f"{Path(self.source).name}: {', '.join(self.filled)} not in the file, published extrinsic used"


def manifest_set(manifest: Manifest, kind: str = "published") -> ExtrinsicSet:
    """The manifest's published or nominal extrinsics."""
    if kind not in MANIFEST_KINDS:
        raise ExtrinsicsError(f"unknown extrinsics set {kind!r}; expected one of {', '.join(MANIFEST_KINDS)}")
    return ExtrinsicSet({manifest.sensor(e.sensor).key: e.matrix() for e in manifest.extrinsics[kind]}, kind)  # type: ignore[index]


def load_extrinsics(source: str | Path, manifest: Manifest) -> ExtrinsicSet:
    """"published", "nominal", or the path of an extrinsics file (see the module doc)."""
    if str(source) in MANIFEST_KINDS:
        return manifest_set(manifest, str(source))
    return read_extrinsics(Path(source), manifest)


def read_extrinsics(path: str | Path, manifest: Manifest) -> ExtrinsicSet:
    """An extrinsics file as a set keyed by sensor key; ExtrinsicsError naming file and problem."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ExtrinsicsError(f"{path}: cannot read the extrinsics file ({exc.strerror or exc})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ExtrinsicsError(f"{path}:{exc.lineno}:{exc.colno}: invalid JSON: {exc.msg}") from None
    entries = data.get("sensors") if isinstance(data, dict) else None
    if isinstance(entries, dict):
        items = [(str(k), v) for k, v in entries.items()]
    elif isinstance(entries, list):
        items = [(None, v) for v in entries]
    else:
        raise ExtrinsicsError(f"{path}: not an extrinsics file: expected an object with a 'sensors' list or "
                              "object (a calibration.json or a digital twin's *.extrinsics.json)")
    out: dict[str, np.ndarray] = {}
    details: dict[str, dict[str, Any]] = {}
    for n, (label, entry) in enumerate(items):
        where = f"{path}: sensors[{label if label is not None else n}]"
        if not isinstance(entry, dict):
            raise ExtrinsicsError(f"{where}: expected an object, got {type(entry).__name__}")
        sensor = _sensor(manifest, entry.get("sensor", label), where)
        out[sensor.key] = _matrix(entry, f"{where} ({sensor.key})")
        details[sensor.key] = {k: v for k, v in entry.items() if k not in _GEOMETRY}
    reference = data.get("reference")
    ref_key = _sensor(manifest, reference, f"{path}: reference").key if isinstance(reference, str) else None
    ref_entry = data.get("reference_extrinsic")
    if isinstance(ref_entry, dict):  # a calibration's reference lidar (defines base_link)
        sensor = _sensor(manifest, ref_entry.get("sensor"), f"{path}: reference_extrinsic")
        out.setdefault(sensor.key, _matrix(ref_entry, f"{path}: reference_extrinsic ({sensor.key})"))
    meta = {k: v for k, v in data.items() if k not in ("sensors", "reference_extrinsic")}
    return ExtrinsicSet(out, str(path), reference=ref_key, meta=meta, details=details)


def read_sequence_extrinsics(path: str | Path, manifest: Manifest) -> ExtrinsicSet:
    """A calibration or twin file completed from the published set (the sensors filled are in `.filled`): what a
    viewer draws with, so that a sensor the file lacks (e.g. the calibration reference OS0) keeps its place."""
    return read_extrinsics(path, manifest).complete(manifest_set(manifest))


def extrinsic_entry(sensor: Sensor, matrix: np.ndarray, frame_id: str, **extra: Any) -> dict[str, Any]:
    """The one spelling of an extrinsics entry (what `read_extrinsics` reads back)."""
    from scipy.spatial.transform import Rotation

    m = np.asarray(matrix, dtype=np.float64)
    return {"sensor": sensor.name, "frame_id": frame_id, "parent": "base_link", "translation": m[:3, 3].tolist(),
            "quaternion_xyzw": Rotation.from_matrix(m[:3, :3]).as_quat().tolist(), "matrix": m.tolist(), **extra}


def extrinsics_document(entries: list[dict[str, Any]], keyed: dict[str, str] | None = None,
                        **meta: Any) -> dict[str, Any]:
    """A file's content: `meta` fields, the convention, and the entries as a list, or keyed by sensor key when
    `keyed` maps each entry's sensor name to its key (the twin's layout, read as doc["sensors"]["OS0"])."""
    sensors: Any = [*entries] if keyed is None else {keyed[e["sensor"]]: e for e in entries}
    return {**meta, "convention": CONVENTION, "sensors": sensors}


def write_extrinsics(path: str | Path, document: dict[str, Any]) -> Path:
    """Write an `extrinsics_document` (UTF-8 JSON, 2-space indent)."""
    path = Path(path)
    path.write_text(json.dumps(document, indent=2) + "\n", encoding="utf-8")
    return path


def _sensor(manifest: Manifest, name: object, where: str) -> Sensor:
    if not isinstance(name, str):
        raise ExtrinsicsError(f"{where}: no 'sensor' name")
    try:
        return manifest.sensor(name)
    except KeyError as exc:
        raise ExtrinsicsError(f"{where}: {exc.args[0]}") from None


def _matrix(entry: dict[str, Any], where: str) -> np.ndarray:
    from lidarbench.pipeline.geometry import pose_matrix

    try:
        if "matrix" in entry:
            m = np.asarray(entry["matrix"], dtype=np.float64)
        elif "translation" in entry and "quaternion_xyzw" in entry:
            t, q = np.asarray(entry["translation"], float), np.asarray(entry["quaternion_xyzw"], float)
            if t.shape != (3,) or q.shape != (4,) or not np.isclose(np.linalg.norm(q), 1.0, atol=1e-3):
                raise ExtrinsicsError(f"{where}: translation must be 3 numbers and quaternion_xyzw a unit quaternion")
            m = pose_matrix(t, q)
        else:
            raise ExtrinsicsError(f"{where}: needs 'matrix' or 'translation' and 'quaternion_xyzw'")
    except (TypeError, ValueError) as exc:
        if isinstance(exc, ExtrinsicsError):
            raise
        raise ExtrinsicsError(f"{where}: not numbers ({exc})") from None
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        raise ExtrinsicsError(f"{where}: the matrix is not a finite 4x4 matrix")
    if not np.allclose(m[:3, :3] @ m[:3, :3].T, np.eye(3), atol=1e-6) or not np.allclose(m[3], [0, 0, 0, 1]):
        raise ExtrinsicsError(f"{where}: the matrix is not a rigid transform")
    return m


def bag_extrinsics(bag_path: str | Path, manifest: Manifest, path: str | Path | None = None) -> ExtrinsicSet:
    """The extrinsics a bag's clouds are processed with (build-map, localisation): the file `path` when given,
    else the digital twin's *.extrinsics.json beside a twin bag, else the published set; completed from the
    published set for sensors the file lacks."""
    from lidarbench.pipeline.twin.config import files_beside

    published = manifest_set(manifest)
    if path is None:
        beside = files_beside(Path(bag_path))["extrinsics"]
        path = beside if beside.exists() else None
    return published if path is None else read_extrinsics(path, manifest).complete(published)
