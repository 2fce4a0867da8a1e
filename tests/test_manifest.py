"""The dataset manifest: schema, completeness against the published tables, and shipped files."""

from __future__ import annotations

import csv
import hashlib
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
from lidarbench.pipeline.manifest import Manifest, load_manifest
from pydantic import ValidationError
from repo import REPO_ROOT

TIERS = REPO_ROOT / "data" / "tiers"


def _rows(name: str) -> list[dict[str, str]]:
    with open(TIERS / name, encoding="utf-8") as f:
        return list(csv.DictReader(line for line in f if not line.startswith("#")))


@pytest.fixture(scope="module")
def manifest() -> Manifest:
    return load_manifest()


def test_manifest_is_generated_from_the_published_tables() -> None:
    spec = importlib.util.spec_from_file_location("build_manifest", REPO_ROOT / "scripts" / "build_manifest.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert (REPO_ROOT / "data_manifest.json").read_text(encoding="utf-8") == module.render()


def test_every_sequence_of_both_releases(manifest: Manifest) -> None:
    names = [r["sequence"] for r in _rows("sequences.csv")]
    assert [s.name for s in manifest.sequences] == names
    assert len(names) == 18 and "LidarsCali" in names
    assert {s.release for s in manifest.sequences} == {"previous", "enhanced"}
    road02 = manifest.sequence("road02")
    assert road02.bag_compressed and road02.ground_truth.kind == "SLAM"


def test_every_sensor_of_table_one(manifest: Manifest) -> None:
    assert [s.name for s in manifest.sensors] == [r["sensor"] for r in _rows("sensors.csv")]
    assert manifest.sensor("OS0").channels == 128
    assert manifest.sensor("Hori").name == "Horizon"
    assert [s.key for s in manifest.sensors if s.is_lidar] == ["Velo", "OS1", "OS0", "Hori", "Avia"]


def test_topic_maps_differ_between_releases(manifest: Manifest) -> None:
    for release in ("previous", "enhanced"):
        expected = {(r["sensor"], r["topic"], r["type"]) for r in _rows("topics.csv") if r["release"] == release}
        assert {(t.sensor, t.topic, t.type) for t in manifest.topics_for(release)} == expected
    prev = {t.topic for t in manifest.topics_for("previous") if t.sensor == "OS0-128" and t.role == "points"}
    new = {t.topic for t in manifest.topics_for("enhanced") if t.sensor == "OS0-128" and t.role == "points"}
    assert prev == {"/os_cloud_node/points"} and new == {"/os0_cloud_node/points"}


def test_ground_truth_files_exist_with_their_hash(manifest: Manifest) -> None:
    seen = set()
    for seq in manifest.sequences:
        for f in seq.ground_truth.files:
            data = manifest.resolve(f.path).read_bytes()
            assert hashlib.sha256(data).hexdigest() == f.sha256, f.path
            assert len([line for line in data.splitlines() if line.strip()]) == f.poses
            seen.add(Path(f.path).name)
    assert seen == {p.name for p in (TIERS / "ground_truth").iterdir()}
    assert (TIERS / "LICENSE").read_text().startswith("MIT")


def test_known_mess_is_recorded(manifest: Manifest) -> None:
    road03 = manifest.sequence("Road03").ground_truth.files[0]
    assert any("not unit" in n for n in road03.notes)
    forest01 = manifest.sequence("Forest01").ground_truth.files
    assert [Path(f.path).name for f in forest01] == ["GT_opti_forest01.csv", "forest02_optitrack.csv"]
    first_stamps = {int(manifest.resolve(f.path).read_text().split(None, 1)[0].split(",")[0]) for f in forest01}
    assert len(first_stamps) == 1, "both Forest01 files must hold the same recording"


@pytest.mark.parametrize("sensor", ["OS0", "OS1", "Velo", "Avia", "Hori"])
def test_published_and_nominal_extrinsics_agree(manifest: Manifest, sensor: str) -> None:
    published = manifest.extrinsic(sensor).matrix()
    nominal = manifest.extrinsic(sensor, "nominal").matrix()
    assert np.linalg.norm(published[:3, 3] - nominal[:3, 3]) < 0.15
    cos = (np.trace(published[:3, :3].T @ nominal[:3, :3]) - 1) / 2
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))) < 2.0


def test_base_link_is_os0_turned_45_degrees(manifest: Manifest) -> None:
    os0 = manifest.extrinsic("OS0").matrix()
    x_of_os0_in_base = os0[:3, 0]
    assert np.degrees(np.arctan2(x_of_os0_in_base[1], x_of_os0_in_base[0])) == pytest.approx(45.0, abs=1e-4)


def test_schema_rejects_broken_manifests() -> None:
    good = json.loads((REPO_ROOT / "data_manifest.json").read_text())
    bad_kind = json.loads(json.dumps(good))
    bad_kind["sequences"][0]["ground_truth"]["kind"] = "none"
    bad_sensor = json.loads(json.dumps(good))
    bad_sensor["topics"]["enhanced"][0]["sensor"] = "Mystery-9"
    bad_hash = json.loads(json.dumps(good))
    bad_hash["sequences"][0]["ground_truth"]["files"][0]["sha256"] = "xyz"
    for broken in (bad_kind, bad_sensor, bad_hash):
        with pytest.raises(ValidationError):
            Manifest.model_validate(broken)


def test_load_manifest_from_environment(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    copy = tmp_path / "m.json"
    copy.write_text((REPO_ROOT / "data_manifest.json").read_text())
    monkeypatch.setenv("LIDARBENCH_MANIFEST", str(copy))
    assert len(load_manifest().sequences) == 18
