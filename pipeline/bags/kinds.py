"""Whether a path is a bag, decided without importing a bag reader (the CLI's ape/rpe must stay light)."""

from __future__ import annotations

from pathlib import Path

BAG_SUFFIXES = (".bag", ".db3", ".mcap")
ROS1_MAGIC = b"#ROSBAG V2.0\n"


def is_bag(path: str | Path) -> bool:
    """True for a ROS1 .bag, a ROS2 .db3/.mcap file, a folder, or a ROS1 bag under another name (its first
    line). Any folder: a trajectory is never one, and the bag reader then says what a ROS2 bag folder lacks
    (metadata.yaml) instead of a bare "Is a directory"."""
    p = Path(path)
    if p.is_dir() or p.suffix in BAG_SUFFIXES:
        return True
    try:
        with p.open("rb") as f:
            return f.read(len(ROS1_MAGIC)) == ROS1_MAGIC
    except OSError:
        return False
