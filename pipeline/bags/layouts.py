"""Point layouts of the TIERS drivers as numpy structured dtypes, byte-compatible with what the drivers
publish, and their sensor_msgs/PointField descriptions.

Offsets and item sizes are explicit because the drivers' C structs carry padding (PCL's 16-byte
`PCL_ADD_POINT4D`, alignment of the trailing members) that a packed dtype would lose."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from lidarbench.pipeline.errors import BagError

# sensor_msgs/PointField datatype constants.
INT8, UINT8, INT16, UINT16, INT32, UINT32, FLOAT32, FLOAT64 = range(1, 9)

POINTFIELD_TO_NUMPY: dict[int, np.dtype] = {
    INT8: np.dtype("i1"),
    UINT8: np.dtype("u1"),
    INT16: np.dtype("<i2"),
    UINT16: np.dtype("<u2"),
    INT32: np.dtype("<i4"),
    UINT32: np.dtype("<u4"),
    FLOAT32: np.dtype("<f4"),
    FLOAT64: np.dtype("<f8"),
}
_NUMPY_TO_POINTFIELD = {dt.newbyteorder("<").str: code for code, dt in POINTFIELD_TO_NUMPY.items()}


def _dtype(fields: list[tuple[str, str, int]], itemsize: int) -> np.dtype:
    names, formats, offsets = zip(*fields, strict=True)
    return np.dtype({"names": list(names), "formats": list(formats), "offsets": list(offsets), "itemsize": itemsize})


# ouster_example ROS1 driver (ouster_ros::Point): PCL_ADD_POINT4D pads xyz to 16 bytes; ring is uint8 in
# the ROS1 driver the TIERS platform ran (the later ouster-ros rewrite widened it to uint16).
OUSTER_DTYPE = _dtype(
    [
        ("x", "<f4", 0),
        ("y", "<f4", 4),
        ("z", "<f4", 8),
        ("intensity", "<f4", 16),
        ("t", "<u4", 20),  # ns since the start of the scan
        ("reflectivity", "<u2", 24),
        ("ring", "u1", 26),
        ("ambient", "<u2", 28),
        ("range", "<u4", 32),  # mm
    ],
    48,
)

# velodyne_pointcloud PointcloudXYZIRT container: fields packed back to back, point_step 22.
VELODYNE_DTYPE = _dtype(
    [
        ("x", "<f4", 0),
        ("y", "<f4", 4),
        ("z", "<f4", 8),
        ("intensity", "<f4", 12),
        ("ring", "<u2", 16),
        ("time", "<f4", 18),  # s relative to the message stamp
    ],
    22,
)

# Older velodyne_pointcloud (PCL struct PointXYZIR, EIGEN_ALIGN16): no per-point time, point_step 32.
VELODYNE_LEGACY_DTYPE = _dtype(
    [
        ("x", "<f4", 0),
        ("y", "<f4", 4),
        ("z", "<f4", 8),
        ("intensity", "<f4", 16),
        ("ring", "<u2", 20),
    ],
    32,
)

# realsense2_camera pointcloud filter: setPointCloud2FieldsByString("xyz") pads xyz to 16 bytes, then a
# FLOAT32 "rgb" (bytes b, g, r, 0) is appended at offset 16, point_step 20.
L515_DTYPE = _dtype(
    [
        ("x", "<f4", 0),
        ("y", "<f4", 4),
        ("z", "<f4", 8),
        ("rgb", "<f4", 16),
    ],
    20,
)

# livox_ros_driver/CustomPoint exactly as serialised in ROS1 (packed, 19 bytes per point).
LIVOX_POINT_DTYPE = _dtype(
    [
        ("offset_time", "<u4", 0),  # ns relative to CustomMsg.timebase
        ("x", "<f4", 4),
        ("y", "<f4", 8),
        ("z", "<f4", 12),
        ("reflectivity", "u1", 16),
        ("tag", "u1", 17),
        ("line", "u1", 18),
    ],
    19,
)

# The normalised per-frame cloud every reader returns (see ARCHITECTURE.md "Clouds"); padded to 24 bytes
# so every member is aligned, which makes filling and using it several times faster than a packed layout.
NORMALISED_DTYPE = _dtype(
    [
        ("x", "<f4", 0),
        ("y", "<f4", 4),
        ("z", "<f4", 8),
        ("intensity", "<f4", 12),
        ("time", "<f4", 16),  # s relative to the message stamp
        ("ring", "<u2", 20),  # ring / laser line; 0 where the sensor has none
    ],
    24,
)


@dataclass(frozen=True)
class Field:
    """One sensor_msgs/PointField."""

    name: str
    offset: int
    datatype: int
    count: int = 1


def pointfields(dtype: np.dtype) -> list[Field]:
    """The PointField list describing a structured dtype (as the driver would publish it)."""
    out = []
    for name in dtype.names or ():
        sub, offset = dtype.fields[name][:2]
        base, count = (sub.base, int(np.prod(sub.shape))) if sub.shape else (sub, 1)
        try:
            code = _NUMPY_TO_POINTFIELD[base.newbyteorder("<").str]
        except KeyError:
            raise ValueError(f"field {name!r} has dtype {base} with no PointField equivalent") from None
        out.append(Field(name, int(offset), code, count))
    return out


def dtype_from_pointfields(fields: list[Field], point_step: int, is_bigendian: bool = False) -> np.dtype:
    """The structured dtype of a PointCloud2 described by `fields` (unknown datatypes raise DecodeError)."""
    names, formats, offsets = [], [], []
    for f in fields:
        try:
            base = POINTFIELD_TO_NUMPY[f.datatype]
        except KeyError:
            raise BagError(f"PointField {f.name!r} has unknown datatype {f.datatype}") from None
        if is_bigendian:
            base = base.newbyteorder(">")
        if f.name in names or not f.name:
            continue  # duplicated or unnamed padding fields carry nothing we can address
        if f.offset + base.itemsize * max(f.count, 1) > point_step:
            raise BagError(f"PointField {f.name!r} at offset {f.offset} overruns point_step {point_step}")
        names.append(f.name)
        formats.append(base if f.count <= 1 else (base, (f.count,)))
        offsets.append(f.offset)
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": point_step})


SENSOR_LAYOUTS: dict[str, np.dtype] = {
    "OS0-128": OUSTER_DTYPE,
    "OS1-64": OUSTER_DTYPE,
    "VLP-16": VELODYNE_DTYPE,
    "L515": L515_DTYPE,
    "Avia": LIVOX_POINT_DTYPE,
    "Horizon": LIVOX_POINT_DTYPE,
}


def layout_for(sensor: str) -> np.dtype:
    """The driver layout of a manifest sensor (name as in Table I, e.g. 'OS0-128')."""
    try:
        return SENSOR_LAYOUTS[sensor]
    except KeyError:
        raise KeyError(f"no point layout for sensor {sensor!r}; known: {', '.join(SENSOR_LAYOUTS)}") from None
