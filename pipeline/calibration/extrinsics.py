"""Extrinsic sets (sensor name -> 4x4 sensor->base_link) from the manifest or from files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from lidarbench.pipeline.errors import CalibrationError, LidarbenchError
from lidarbench.pipeline.manifest import Manifest


def manifest_extrinsics(manifest: Manifest, kind: str = "published") -> dict[str, np.ndarray]:
    return {e.sensor: e.matrix() for e in manifest.extrinsics[kind]}  # type: ignore[index]


def load_extrinsics(source: str | Path, manifest: Manifest) -> dict[str, np.ndarray]:
    """"published", "nominal", a lidarbench calibration.json, or a digital twin's *.extrinsics.json."""
    if str(source) in ("published", "nominal"):
        return manifest_extrinsics(manifest, str(source))
    path = Path(source)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        entries = data["sensors"]
        items = entries.values() if isinstance(entries, dict) else entries
        out = {manifest.sensor(e["sensor"]).name: np.array(e["matrix"], dtype=float) for e in items}
    except (OSError, ValueError, KeyError, TypeError, LidarbenchError) as exc:
        raise CalibrationError(f"{path}: not an extrinsics file with a 'sensors' list of matrices ({exc})") from exc
    for name, m in out.items():
        if m.shape != (4, 4) or not np.allclose(m[:3, :3] @ m[:3, :3].T, np.eye(3), atol=1e-6):
            raise CalibrationError(f"{path}: the matrix of {name} is not a rigid transform")
    return out
