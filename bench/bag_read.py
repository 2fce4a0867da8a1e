"""Bag reading speed: decode throughput (points/s) of OS0-128 clouds and livox CustomMsg frames, and
random-access latency, each against a reference run in the same script.

References:
  * OS0-128: rosbags deserialize_ros1 + the classic per-point PointCloud2 reading that ROS Python tools
    use (struct unpack of every point, as sensor_msgs.point_cloud2.read_points does), and rosbags
    deserialisation alone (a lower bound: no field extraction at all).
  * CustomMsg: rosbags deserialize_ros1 (one Python object per point) + conversion to numpy.
  * Random access: rosbags messages() from the start of the bag up to the wanted time.

    .venv/bin/python bench/bag_read.py [--frames 20] [--repeats 5] [--keep DIR]
"""

from __future__ import annotations

import argparse
import statistics
import struct
import tempfile
import time
from collections import deque
from pathlib import Path

import numpy as np
from lidarbench.pipeline.bags.decode import normalise, pointcloud2_raw
from lidarbench.pipeline.bags.layouts import LIVOX_POINT_DTYPE, OUSTER_DTYPE, pointfields
from lidarbench.pipeline.bags.reader import open_bag
from lidarbench.pipeline.bags.typestore import build_typestore
from lidarbench.pipeline.bags.writer import BagWriter
from rosbags.rosbag1 import Reader

AVIA_POINTS = 24_000  # 240k points/s at 10 Hz


def make_bag(path: Path, frames: int) -> None:
    rng = np.random.default_rng(0)
    os0 = np.zeros(2048 * 128, OUSTER_DTYPE)
    os0["x"], os0["y"], os0["z"] = rng.normal(size=(3, os0.size))
    os0["t"] = np.tile(np.arange(2048) * 48_828, 128)
    os0["ring"] = np.repeat(np.arange(128), 2048)
    avia = np.zeros(AVIA_POINTS, LIVOX_POINT_DTYPE)
    avia["x"], avia["y"], avia["z"] = rng.normal(size=(3, avia.size))
    avia["offset_time"] = np.linspace(0, 99_000_000, avia.size)
    avia["line"] = np.arange(avia.size) % 6
    with BagWriter(path) as w:
        for k in range(frames):
            t = 1000.0 + 0.1 * k
            w.pointcloud2("OS0", t, os0, "os0_sensor", height=128)
            w.livox("Avia", t, avia, "avia_frame")
            for j in range(20):
                w.imu("OS0", t + 0.005 * j, [0, 0, 0], [0, 0, 9.8])


def drain(items) -> None:
    deque(items, maxlen=0)


def median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def raw_messages(path: Path, topic: str) -> list[tuple[str, bytes]]:
    with Reader(path) as r:
        conns = [c for c in r.connections if c.topic == topic]
        return [(c.msgtype, bytes(d)) for c, _, d in r.messages(conns)]


def ref_read_points(msg) -> np.ndarray:
    """Per-point unpacking of x, y, z, intensity, t, ring like sensor_msgs.point_cloud2.read_points."""
    offs = {f.name: f.offset for f in msg.fields}
    data = bytes(msg.data)
    step = msg.point_step
    unpack = struct.Struct("<fffxxxxfIxxB").unpack_from
    assert (offs["x"], offs["intensity"], offs["t"], offs["ring"]) == (0, 16, 20, 26)
    rows = [unpack(data, i * step) for i in range(msg.width * msg.height)]
    return np.array(rows, dtype=np.float64)


def row(label: str, seconds: float, points: int | None = None) -> None:
    rate = f"  {points / seconds / 1e6:8.2f} Mpoints/s" if points else ""
    print(f"  {label:<40}{seconds * 1e3:8.2f} ms/frame{rate}")


def bench_os0(path: Path, repeats: int, frames: int) -> None:
    store = build_typestore("ros1")
    msgs = raw_messages(path, "/os0_cloud_node/points")
    n_points = 2048 * 128

    def rosbags_fields() -> None:
        """rosbags' own read path (Reader.messages + deserialize_ros1) + the same numpy field decoding."""
        with Reader(path) as r:
            conns = [c for c in r.connections if c.topic == "/os0_cloud_node/points"]
            for c, _, d in r.messages(conns):
                msg = store.deserialize_ros1(d, c.msgtype)
                normalise(pointcloud2_raw(msg), 0)

    with open_bag(path) as bag:
        # Frames are dropped as they come, as in the rosbags loop below.
        ours = median_time(lambda: drain(bag.frame("OS0", i) for i in range(frames)), repeats) / frames
        ordered = median_time(lambda: drain(bag.frames(["OS0"])), repeats) / frames
    via_rosbags = median_time(rosbags_fields, repeats) / frames
    deser = median_time(lambda: [store.deserialize_ros1(d, t) for t, d in msgs], repeats) / frames
    one = msgs[0]
    per_point = median_time(lambda: ref_read_points(store.deserialize_ros1(one[1], one[0])), max(1, repeats // 2))
    print("OS0-128 frames (2048x128 = 262144 points, 12.6 MB each), read + decode + normalise:")
    row("lidarbench frame(i) (random access)", ours, n_points)
    row("lidarbench frames() (in order)", ordered, n_points)
    row("rosbags messages()+deserialize+numpy", via_rosbags, n_points)
    row("rosbags deserialize_ros1 only (bound)", deser)
    row("rosbags + per-point read_points (ref)", per_point, n_points)
    print(f"  speed-up vs rosbags read + numpy        {via_rosbags / ours:8.1f} x")
    print(f"  speed-up vs per-point reference         {per_point / ours:8.1f} x")


def bench_livox(path: Path, repeats: int, frames: int) -> None:
    store = build_typestore("ros1")
    msgs = raw_messages(path, "/avia/livox/lidar")

    def reference() -> None:
        for t, d in msgs:
            m = store.deserialize_ros1(d, t)
            pts = m.points
            np.array([(p.offset_time, p.x, p.y, p.z, p.reflectivity, p.line) for p in pts], dtype=np.float64)

    with open_bag(path) as bag:
        ours = median_time(lambda: drain(bag.frame("Avia", i) for i in range(frames)), repeats) / frames
    ref = median_time(reference, max(1, repeats // 2)) / frames
    print(f"livox CustomMsg frames ({AVIA_POINTS} points each):")
    row("lidarbench frame() (bytes -> numpy)", ours, AVIA_POINTS)
    row("rosbags deserialize + to numpy (ref)", ref, AVIA_POINTS)
    print(f"  speed-up vs reference                   {ref / ours:8.1f} x")


def bench_imu(path: Path, repeats: int) -> None:
    store = build_typestore("ros1")
    with open_bag(path) as bag:
        n = bag.count("OS0", "imu")
        ours = median_time(lambda: bag.imu_series("OS0"), repeats) / n
        frames = median_time(lambda: list(bag.frames(["OS0"], roles=("imu",))), repeats) / n
    msgs = raw_messages(path, "/os0_cloud_node/imu")

    def reference() -> None:
        rows = []
        for t, d in msgs:
            m = store.deserialize_ros1(d, t)
            a, g = m.linear_acceleration, m.angular_velocity
            rows.append((a.x, a.y, a.z, g.x, g.y, g.z))
        np.array(rows)

    ref = median_time(reference, repeats) / n
    print(f"IMU ({n} sensor_msgs/Imu messages):")
    print(f"  lidarbench imu_series (arrays)          {ours * 1e6:8.2f} us/message")
    print(f"  lidarbench frames() (ImuFrame objects)  {frames * 1e6:8.2f} us/message")
    print(f"  rosbags deserialize_ros1 (ref, no read) {ref * 1e6:8.2f} us/message")
    print(f"  speed-up of imu_series vs reference     {ref / ours:8.1f} x")


def bench_random_access(path: Path, repeats: int, frames: int) -> None:
    rng = np.random.default_rng(1)
    targets = rng.uniform(1000.0, 1000.0 + 0.1 * (frames - 1), 10)
    t_open = median_time(lambda: open_bag(path).close(), repeats)
    with open_bag(path) as bag:
        lat = []
        for t in targets:
            t0 = time.perf_counter()
            bag.frame_at("OS0", float(t))
            lat.append(time.perf_counter() - t0)

    def naive(t: float) -> None:
        with Reader(path) as r:
            conns = [c for c in r.connections if c.topic == "/os0_cloud_node/points"]
            best = None
            for _, ts, data in r.messages(conns):
                if best is not None and ts * 1e-9 > t:
                    break
                best = data

    ref = []
    for t in targets[:4]:
        t0 = time.perf_counter()
        naive(float(t))
        ref.append(time.perf_counter() - t0)
    print(f"random access to the OS0 frame nearest t ({path.stat().st_size / 1e6:.0f} MB bag, {frames} frames):")
    print(f"  open_bag (index, topic map)             {t_open * 1e3:8.2f} ms")
    print(f"  lidarbench frame_at, median of 10       {statistics.median(lat) * 1e3:8.2f} ms")
    print(f"  read from start until t (ref), median   {statistics.median(ref) * 1e3:8.2f} ms")
    print(f"  speed-up vs reference                   {statistics.median(ref) / statistics.median(lat):8.1f} x")


def bench_write(directory: Path, repeats: int, frames: int) -> None:
    """BagWriter against rosbags' Writer + serialize_ros1 of the same PointCloud2 messages."""
    from rosbags.rosbag1 import Writer

    cloud = np.zeros(2048 * 128, OUSTER_DTYPE)
    cloud["x"] = np.arange(cloud.size)
    store = build_typestore("ros1")
    t = store.types
    counter = iter(range(10**6))

    def ours() -> None:
        path = directory / f"w{next(counter)}.bag"
        with BagWriter(path) as w:
            for k in range(frames):
                w.pointcloud2("OS0", 1.0 + 0.1 * k, cloud, "os0_sensor", height=128)
        path.unlink()

    def reference() -> None:
        path = directory / f"w{next(counter)}.bag"
        fields = [
            t["sensor_msgs/msg/PointField"](name=f.name, offset=f.offset, datatype=f.datatype, count=f.count)
            for f in pointfields(OUSTER_DTYPE)
        ]
        with Writer(path) as w:
            conn = w.add_connection("/os0_cloud_node/points", "sensor_msgs/msg/PointCloud2", typestore=store)
            for k in range(frames):
                ns = 1_000_000_000 + k * 100_000_000
                header = t["std_msgs/msg/Header"](
                    seq=k,
                    stamp=t["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9),
                    frame_id="os0_sensor",
                )
                msg = t["sensor_msgs/msg/PointCloud2"](
                    header=header,
                    height=128,
                    width=2048,
                    fields=fields,
                    is_bigendian=False,
                    point_step=48,
                    row_step=48 * 2048,
                    data=cloud.view(np.uint8),
                    is_dense=False,
                )
                w.write(conn, ns, store.serialize_ros1(msg, "sensor_msgs/msg/PointCloud2"))
        path.unlink()

    mb = frames * cloud.nbytes / 1e6
    mine, ref = median_time(ours, repeats), median_time(reference, repeats)
    print(f"writing {frames} OS0-128 clouds ({mb:.0f} MB):")
    print(f"  BagWriter.pointcloud2                   {mb / mine:8.0f} MB/s  {mine / frames * 1e3:8.2f} ms/frame")
    print(f"  rosbags Writer + serialize_ros1 (ref)   {mb / ref:8.0f} MB/s  {ref / frames * 1e3:8.2f} ms/frame")
    print(f"  speed-up vs reference                   {ref / mine:8.1f} x")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--keep", type=Path, help="write the bag here instead of a temporary directory")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = (args.keep or Path(tmp)) / "bench_bag_read.bag"
        if not path.exists():
            t0 = time.perf_counter()
            make_bag(path, args.frames)
            size = path.stat().st_size
            dt = time.perf_counter() - t0
            print(f"wrote {path.name}: {size / 1e6:.0f} MB in {dt:.2f} s ({size / dt / 1e6:.0f} MB/s)")
        bench_os0(path, args.repeats, args.frames)
        bench_livox(path, args.repeats, args.frames)
        bench_imu(path, args.repeats)
        bench_random_access(path, args.repeats, args.frames)
        bench_write(path.parent, args.repeats, args.frames)


if __name__ == "__main__":
    main()
