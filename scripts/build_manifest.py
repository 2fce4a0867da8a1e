"""Regenerates data_manifest.json from the dataset's published tables (data/tiers/*.csv, URDF).

Run: .venv/bin/python scripts/build_manifest.py   (the result is committed; a test checks it is current)
"""

from __future__ import annotations

import csv
import hashlib
import json
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from lidarbench.pipeline.geometry import invert, ypr_matrix  # noqa: E402

TIERS = ROOT / "data" / "tiers"
KEYS = {"OS0-128": "OS0", "OS1-64": "OS1", "VLP-16": "Velo", "Horizon": "Hori", "Avia": "Avia",
        "L515": "L515", "T265": "T265"}
URDF_LINKS = {"OS0-128": "os0_sensor", "OS1-64": "os1_sensor", "VLP-16": "velodyne", "Avia": "avia_frame",
              "Horizon": "horizon_frame"}
# The two forest OptiTrack CSVs were published under each other's names: the stamps and poses of
# forest01_optitrack.csv are those of GT_opti_forest02.csv and vice versa, so files are assigned by content.
SWAPPED = {"forest01_optitrack.csv": "Forest02", "forest02_optitrack.csv": "Forest01"}
ROLE_BY_SUFFIX = [
    ("/points", "points"), ("/livox/lidar", "points"), ("/velodyne_points", "points"), ("/imu", "imu"),
    ("/range_image", "range_image"), ("/reflec_image", "reflectivity_image"), ("/nearir_image", "nearir_image"),
    ("/signal_image", "signal_image"), ("/color/image_raw", "color_image"), ("/depth/image_rect_raw", "depth_image"),
    ("/fisheye1/image_raw", "fisheye1_image"), ("/fisheye2/image_raw", "fisheye2_image"),
    ("/accel/sample", "accel"), ("/gyro/sample", "gyro"), ("/odom/sample", "odometry"), ("/pose", "pose"),
    ("/global_position/global", "fix"), ("/global_position/raw/fix", "raw_fix"),
    ("/global_position/local", "local_odometry"), ("/mavros/imu/data", "imu"), ("/local_position/odom", "odometry"),
]


def read_csv(name: str) -> list[dict[str, str]]:
    with open(TIERS / name, encoding="utf-8") as f:
        return list(csv.DictReader(line for line in f if not line.startswith("#")))


def num(value: str) -> float | int | None:
    if value in ("", "NA"):
        return None
    f = float(value)
    return int(f) if f.is_integer() else f


def sensors() -> list[dict]:
    out = []
    for r in read_csv("sensors.csv"):
        out.append({
            "key": KEYS[r["sensor"]], "name": r["sensor"], "type": r["type"], "channels": num(r["channels"]),
            "fov_h_deg": num(r["fov_h_deg"]), "fov_v_deg": num(r["fov_v_deg"]),
            "angular_res_v_deg": num(r["angular_res_v_deg"]), "angular_res_h_deg": num(r["angular_res_h_deg"]),
            "range_m": num(r["range_m"]), "rate_hz": num(r["rate_hz"]), "points_per_s": num(r["points_per_s"]),
            "imu": None if r["imu"] in ("", "none") else r["imu"],
            "is_lidar": r["type"] in ("spinning", "solid-state"),
        })
    return out


def role(topic: str) -> str:
    for suffix, name in ROLE_BY_SUFFIX:
        if topic.endswith(suffix):
            return name
    raise ValueError(f"no role for topic {topic}")


def topics() -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {"previous": [], "enhanced": []}
    for r in read_csv("topics.csv"):
        out[r["release"]].append({"sensor": r["sensor"], "topic": r["topic"], "type": r["type"],
                                  "role": role(r["topic"])})
    return out


def extrinsic(sensor: str, frame: str, sensor_to_base: np.ndarray, source: str) -> dict:
    q = Rotation.from_matrix(sensor_to_base[:3, :3]).as_quat()
    return {"sensor": sensor, "frame_id": frame, "translation": [round(float(v), 9) for v in sensor_to_base[:3, 3]],
            "quaternion_xyzw": [round(float(v), 12) for v in q], "source": source}


def published() -> list[dict]:
    out = []
    for r in read_csv("extrinsics.csv"):
        # Read as the sensor's pose in base_link (sensor -> base_link). The file's header calls it parent ->
        # child, but only this reading agrees with the URDF mounting (within ~6 cm and a few degrees), and
        # with base_link = OS0 turned so that x points forward like the Avia (OS0's x at +45 deg in base_link).
        sensor_to_base = ypr_matrix(*(float(r[k]) for k in ("x", "y", "z", "yaw", "pitch", "roll")))
        out.append(extrinsic(r["sensor"], r["parent_frame"], sensor_to_base,
                             "extrinsics.csv (dataset calibration tool, GICP against OS0)"))
    return out


def nominal() -> list[dict]:
    root = ET.parse(TIERS / "sensors_suite.urdf").getroot()
    in_avia = {"avia_frame": np.eye(4)}
    for joint in root.iter("joint"):
        origin = joint.find("origin")
        rpy = [float(v) for v in origin.get("rpy").split()]
        xyz = [float(v) for v in origin.get("xyz").split()]
        in_avia[joint.find("child").get("link")] = ypr_matrix(*xyz, rpy[2], rpy[1], rpy[0])
    base_in_avia = in_avia["os0_sensor"] @ ypr_matrix(0, 0, 0, -np.pi / 4, 0, 0)
    return [extrinsic(s, link, invert(base_in_avia) @ in_avia[link], "sensors_suite.urdf (hand-measured mounting)")
            for s, link in URDF_LINKS.items()]


def gt_file(name: str) -> dict:
    path = TIERS / "ground_truth" / name
    data = path.read_bytes()
    rows = [line for line in data.decode().splitlines() if line.strip()]
    fmt = "tiers_csv" if name.endswith("_optitrack.csv") else "fastlio_csv" if "fastlio" in name else "tum"
    notes = []
    sep = "," if fmt != "tum" else None
    stamps = np.array([float(r.split(sep)[0]) for r in rows])
    if stamps[0] > 1e17:
        notes.append("stamps are in nanoseconds")
    elif stamps[0] < 1e14 and fmt == "fastlio_csv":
        notes.append("stamps are 13-digit nanoseconds since sensor start, not epoch time")
    dup = int((np.diff(stamps) == 0).sum())
    if dup:
        notes.append(f"{dup} duplicate stamps (stamps rounded to 10 ms while poses come at 100 Hz)")
    quat_cols = slice(7, 11) if fmt != "tum" else slice(4, 8)
    q = np.array([[float(v) for v in r.split(sep)[quat_cols]] for r in rows])
    bad = int((np.abs(np.linalg.norm(q, axis=1) - 1) > 1e-3).sum())
    if bad:
        notes.append(f"{bad} of {len(rows)} quaternions are not unit: score position-only")
    if name in SWAPPED:
        notes.append(f"published under the other forest sequence's name; its poses are those of {SWAPPED[name]}")
    return {"path": f"data/tiers/ground_truth/{name}", "sha256": hashlib.sha256(data).hexdigest(), "format": fmt,
            "poses": len(rows), "notes": notes}


def gt_frame(kind: str, files: list[str]) -> str:
    if kind == "MOCAP":
        return "opti_markers"
    if kind == "GNSS-RTK":
        return "gnss_antenna"
    if kind == "SLAM" and all("os128" in f for f in files):
        return "os0_sensor"
    return "base_link" if kind != "none" else "none"


def sequences() -> list[dict]:
    by_content: dict[str, list[str]] = {}
    for name, seq in SWAPPED.items():
        by_content.setdefault(seq, []).append(name)
    out = []
    for r in read_csv("sequences.csv"):
        files = [f for f in r["ground_truth_file"].split(";") if f and f not in SWAPPED]
        files += by_content.get(r["sequence"], [])
        out.append({
            "name": r["sequence"], "release": r["release"], "date": r["date"], "size_gb": float(r["size_gb"]),
            "duration_s": float(r["duration_s"]), "environment": r["environment"], "description": r["description"],
            "ground_truth": {"kind": r["ground_truth_kind"], "files": [gt_file(f) for f in files],
                             "frame": gt_frame(r["ground_truth_kind"], files)},
            "bag_url": r["bag_url"], "bag_compressed": "compressed" in r["description"],
        })
    return out


def build() -> dict:
    return {
        "schema_version": 1,
        "dataset": "TIERS multi-modal lidar dataset",
        "license": "MIT (data/tiers/LICENSE)",
        "paper": "Multi-Modal Lidar Dataset for Benchmarking General-Purpose Localization and Mapping Algorithms",
        "sensors": sensors(),
        "topics": topics(),
        "extrinsics": {"published": published(), "nominal": nominal()},
        "sequences": sequences(),
    }


def render() -> str:
    return json.dumps(build(), indent=2) + "\n"


if __name__ == "__main__":
    (ROOT / "data_manifest.json").write_text(render(), encoding="utf-8")
    print(f"wrote {ROOT / 'data_manifest.json'}")
