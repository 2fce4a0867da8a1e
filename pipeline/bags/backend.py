"""Uniform access to ROS1 and ROS2 bags through rosbags: connections, a per-connection time index,
one message by index without reading from the start, and time-ordered iteration."""

from __future__ import annotations

import sqlite3
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.bags.typestore import Format
from pipeline.diagnostics import InputError


def _bag_error(path: Path, problem: str, hint: str = "") -> InputError:
    return InputError.single(problem + (f"; {hint}" if hint else ""), path)


class Backend:
    """One open bag. `connections` are rosbags Connection objects; times are int64 ns."""

    fmt: Format
    path: Path
    connections: list[Any]
    compression: str

    def __init__(self, path: Path) -> None:
        self.path = path
        self._times: dict[int, np.ndarray] = {}
        self.reader = self._open()
        self.connections = list(self.reader.connections)

    # -- opening -------------------------------------------------------------------------------------
    def _open(self) -> Any:
        path = self.path
        if not path.exists():
            raise _bag_error(path, "no such file or directory")
        is_ros1 = path.is_file() and path.suffix == ".bag"
        if path.is_file() and not is_ros1:
            with path.open("rb") as f:
                is_ros1 = f.read(13) == b"#ROSBAG V2.0\n"
        if is_ros1:
            return self._open_ros1()
        return self._open_ros2()

    def _open_ros1(self) -> Any:
        from rosbags.rosbag1 import Reader
        from rosbags.rosbag1.reader import decompressors

        self.fmt = "ros1"
        try:
            reader = Reader(self.path)
            reader.open()
        except Exception as err:  # rosbags raises ReaderError, struct.error, AssertionError on damage
            raise _bag_error(
                self.path,
                f"cannot read ROS1 bag: {_describe(err)}",
                "the file is truncated, damaged or unindexed; try `rosbag reindex FILE` on a copy",
            ) from None
        names = {id(fn): name for name, fn in decompressors.items()}
        kinds = {names.get(id(c.decompressor), "unknown") for c in reader.chunks.values()}
        self.compression = ",".join(sorted(kinds)) if kinds else "none"
        return reader

    def _open_ros2(self) -> Any:
        from rosbags.rosbag2 import Reader

        self.fmt = "ros2"
        path = self.path
        if path.is_file() and path.suffix not in (".db3", ".mcap"):
            raise _bag_error(path, "not a ROS1 .bag (bad magic) nor a ROS2 .db3/.mcap storage file")
        if path.is_file() and (path.parent / "metadata.yaml").exists():
            path = path.parent
        if path.is_dir() and not (path / "metadata.yaml").exists():
            raise _bag_error(path, "directory has no metadata.yaml", "`ros2 bag reindex DIR` rebuilds it")
        try:
            reader = Reader(path)
            reader.open()
        except Exception as err:
            raise _bag_error(self.path, f"cannot read ROS2 bag: {_describe(err)}") from None
        self.path = path
        self.compression = reader.compression_format or "none"
        return reader

    def close(self) -> None:
        self.reader.close()

    # -- time index ----------------------------------------------------------------------------------
    @property
    def start_ns(self) -> int:
        return int(self.reader.start_time) if self.connections else 0

    @property
    def end_ns(self) -> int:
        # rosbags reports the end as one past the last message (ROS1 chunk infos, ROS2 metadata).
        if self.fmt == "ros1":
            return max((idx[-1].time for idx in self.reader.indexes.values() if idx), default=0)
        end = int(self.reader.end_time)
        return end - 1 if end else end

    def times(self, conn: Any) -> np.ndarray:
        """Sorted int64 ns record times of every message of `conn` (built once, from the bag's index)."""
        cached = self._times.get(conn.id)
        if cached is None:
            cached = self._build_times(conn)
            self._times[conn.id] = cached
        return cached

    def _build_times(self, conn: Any) -> np.ndarray:
        if self.fmt == "ros1":
            index = self.reader.indexes[conn.id]
            return np.fromiter((e.time for e in index), dtype=np.int64, count=len(index))
        files = sorted(self.path.glob("*.db3")) if self.path.is_dir() else [self.path]
        files = [f for f in files if f.suffix == ".db3"]
        if files:
            return self._sqlite_times(files, conn.topic)
        # MCAP: no per-message index is exposed by rosbags, so scan this connection once.
        return np.fromiter((t for _, t, _ in self.reader.messages([conn])), dtype=np.int64)

    @staticmethod
    def _sqlite_times(files: list[Path], topic: str) -> np.ndarray:
        parts = []
        for f in files:
            with sqlite3.connect(f"file:{f}?mode=ro", uri=True) as db:
                rows = db.execute(
                    "SELECT m.timestamp FROM messages m JOIN topics t ON m.topic_id = t.id "
                    "WHERE t.name = ? ORDER BY m.timestamp",
                    (topic,),
                ).fetchall()
            parts.append(np.array([r[0] for r in rows], dtype=np.int64))
        return np.sort(np.concatenate(parts)) if parts else np.zeros(0, np.int64)

    # -- reading -------------------------------------------------------------------------------------
    def raw(self, conn: Any, index: int) -> tuple[int, bytes]:
        """(record time ns, serialised bytes) of message `index` of `conn`; reads only its chunk/rows."""
        times = self.times(conn)
        t = int(times[index])
        # Several messages may share a record time: skip to the right one among them.
        skip = index - int(np.searchsorted(times, t, side="left"))
        for k, (_, ts, data) in enumerate(self._messages([conn], t, t + 1)):
            if k == skip:
                return ts, data
        raise _bag_error(self.path, f"message {index} of {conn.topic} is listed in the index but missing")

    def messages(self, conns: list[Any], start: int | None, stop: int | None) -> Iterator[tuple[Any, int, bytes]]:
        """(connection, time ns, bytes) in record-time order."""
        return self._messages(conns, start, stop)

    def _messages(self, conns: list[Any], start: int | None, stop: int | None) -> Iterator[tuple[Any, int, bytes]]:
        try:
            yield from self.reader.messages(connections=conns, start=start, stop=stop)
        except InputError:
            raise
        except Exception as err:
            raise _bag_error(
                self.path, f"cannot read message data: {_describe(err)}", "the bag is truncated or damaged"
            ) from None


def _describe(err: BaseException) -> str:
    text = str(err) or type(err).__name__
    return text if len(text) < 300 else text[:300] + "..."
