"""Clear errors for two rosbag2 inputs rosbags only reports vaguely, and topic hints that match
whole words (a velocity controller's odometry is no VLP-16)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from lidarbench.pipeline.bags.backend import mcap_profile
from lidarbench.pipeline.bags.infer import _hint
from lidarbench.pipeline.bags.reader import open_bag
from lidarbench.pipeline.bags.writer import BagWriter
from lidarbench.pipeline.diagnostics import InputError


def _imu_bag(path: Path, storage: str) -> Path:
    with BagWriter(path, fmt="ros2", storage=storage) as bag:
        for i in range(3):
            bag.imu("OS0", 100 + i * 0.01, (0, 0, 0), (0, 0, 9.8))
    return path


def test_empty_storage_identifier_is_named_with_its_line_and_fix(tmp_path):
    bag = _imu_bag(tmp_path / "bag", "sqlite3")
    meta = bag / "metadata.yaml"
    meta.write_text(re.sub(r"storage_identifier: \S+", "storage_identifier: ''", meta.read_text()))
    line = next(i for i, t in enumerate(meta.read_text().splitlines(), 1) if "storage_identifier" in t)
    with pytest.raises(InputError) as err:
        open_bag(bag)
    assert f"metadata.yaml:{line}:" in str(err.value) and "set `storage_identifier: sqlite3`" in str(err.value)


def test_ros1_profile_mcap_is_named(tmp_path):
    bag = _imu_bag(tmp_path / "bag", "mcap")
    mcap = next(bag.glob("*.mcap"))
    assert mcap_profile(mcap) == "ros2"
    data = mcap.read_bytes()
    i = data.find(b"ros2")
    mcap.write_bytes(data[:i] + b"ros1" + data[i + 4:])  # the header's profile, as a ROS1 recorder writes it
    for target in (bag, mcap):
        with pytest.raises(InputError, match="ros1 profile"):
            open_bag(target)


def test_topic_hints_match_whole_words():
    assert _hint("/rover/velocity_controller/odom") is None
    assert _hint("/velo/points") == "VLP-16" and _hint("/vlp16/points") == "VLP-16"
    assert _hint("/os0_cloud_node/points") == "OS0-128" and _hint("/livox/avia") == "Avia"
