"""One rule for "is this path a bag", light enough for `lidarbench ape` (no bag reader imported)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from lidarbench.pipeline.bags.kinds import ROS1_MAGIC, is_bag


def test_suffixes_folders_and_ros1_magic(tmp_path: Path) -> None:
    tum = tmp_path / "est.txt"
    tum.write_text("0 0 0 0 0 0 0 1\n")
    renamed = tmp_path / "recording.orig"
    renamed.write_bytes(ROS1_MAGIC + b"rest")
    assert not is_bag(tum)
    assert is_bag(renamed)
    assert is_bag(tmp_path)
    assert all(is_bag(tmp_path / f"x{s}") for s in (".bag", ".db3", ".mcap"))
    assert not is_bag(tmp_path / "missing.tum")


def test_deciding_imports_no_bag_reader() -> None:
    code = ("import sys, lidarbench.pipeline.bags.kinds; "
            "print(any(m.startswith(('rosbags', 'numpy')) for m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"
