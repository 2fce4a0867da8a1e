"""rosbags typestores for TIERS bags: the standard ROS types plus livox_ros_driver's CustomMsg.

A bag's own embedded message definitions win over the bundled .msg files, so a bag recorded with a
different livox driver revision is decoded as it was recorded."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Literal

from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

Format = Literal["ros1", "ros2"]

MSG_DIR = Path(__file__).with_name("msgs")
LIVOX_MSG = "livox_ros_driver/msg/CustomMsg"
LIVOX_POINT = "livox_ros_driver/msg/CustomPoint"


def bundled_types() -> dict:
    """Type definitions parsed from the bundled .msg files (livox_ros_driver)."""
    types: dict = {}
    for path in sorted(MSG_DIR.glob("*/*.msg")):
        name = f"{path.parent.name}/msg/{path.stem}"
        types.update(get_types_from_msg(path.read_text(encoding="utf-8"), name))
    return types


def base_typestore(fmt: Format) -> Typestore:
    return get_typestore(Stores.ROS1_NOETIC if fmt == "ros1" else Stores.ROS2_HUMBLE)


def build_typestore(
    fmt: Format,
    embedded: Iterable[tuple[str, str, str]] = (),
    *,
    bundled: bool = True,
) -> Typestore:
    """A typestore for `fmt` with the bag's embedded definitions registered.

    `embedded` yields (msgtype, definition text, 'msg' | 'idl') as found in the bag's connections; only
    types the base store lacks are taken from it. With `bundled`, livox types still missing afterwards come
    from the bundled .msg files."""
    store = base_typestore(fmt)
    for msgtype, text, kind in embedded:
        if msgtype in store.fielddefs or not text.strip():
            continue
        parsed = get_types_from_idl(text) if kind == "idl" else get_types_from_msg(text, msgtype)
        store.register({k: v for k, v in parsed.items() if k not in store.fielddefs})
    if bundled:
        store.register({k: v for k, v in bundled_types().items() if k not in store.fielddefs})
    return store
