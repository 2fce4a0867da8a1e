"""Uniform access to ROS1 and ROS2 bags through rosbags: connections, a per-connection time index,
one message by index without reading from the start, and time-ordered iteration."""

from __future__ import annotations

import mmap
import sqlite3
import struct
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from lidarbench.pipeline.bags.kinds import ROS1_MAGIC
from lidarbench.pipeline.bags.typestore import Format
from lidarbench.pipeline.diagnostics import InputError
from lidarbench.pipeline.errors import BagError


def _bag_error(path: Path, problem: str, hint: str = "", line: int | None = None) -> InputError:
    return InputError.single(problem + (f"; {hint}" if hint else ""), path, line)


MCAP_MAGIC = b"\x89MCAP0\r\n"


def mcap_profile(path: Path) -> str | None:
    """The profile an MCAP file's header record names ("ros1", "ros2", ...), None if unreadable."""
    with path.open("rb") as f:
        head = f.read(64)
    # magic, then the Header record: opcode 0x01, u64 length, profile as u32 length + UTF-8.
    if not head.startswith(MCAP_MAGIC) or len(head) < 22 or head[8] != 0x01:
        return None
    n = struct.unpack_from("<I", head, 17)[0]
    return head[21:21 + n].decode("utf-8", "replace") if 21 + n <= len(head) else None


def _check_ros2_inputs(path: Path) -> None:
    """Problems rosbags reports only vaguely ("Storage plugin '' not supported", "Profile is not
    ros2"), named with the file, line and what to do."""
    if path.is_dir():
        meta = path / "metadata.yaml"
        for number, line in enumerate(meta.read_text(encoding="utf-8", errors="replace").splitlines(), 1):
            key, _, value = line.strip().partition(":")
            if key == "storage_identifier" and value.strip().strip("'\"") == "":
                kinds = sorted({p.suffix for p in path.iterdir() if p.suffix in (".db3", ".mcap")})
                guess = {".db3": "sqlite3", ".mcap": "mcap"}.get(kinds[0]) if len(kinds) == 1 else None
                hint = f"its files are {kinds[0]}: set `storage_identifier: {guess}`" if guess else \
                    "set it to sqlite3 (.db3 files) or mcap (.mcap files)"
                raise _bag_error(meta, "empty storage_identifier: rosbag2 cannot tell the storage format", hint,
                                 number)
    files = sorted(path.glob("*.mcap")) if path.is_dir() else [path] if path.suffix == ".mcap" else []
    for f in files:
        profile = mcap_profile(f)
        if profile == "ros1":
            raise _bag_error(f, "an MCAP file with the ros1 profile (ROS1-serialised messages); only ROS2 (cdr) "
                             "MCAP and ROS1 .bag files are read", "record or convert it as a ROS1 .bag instead")


class Backend:
    """One open bag. `connections` are rosbags Connection objects; times are int64 ns."""

    fmt: Format
    path: Path
    connections: list[Any]
    compression: str

    def __init__(self, path: Path) -> None:
        self.path = path
        self._times: dict[int, np.ndarray] = {}
        self._map: mmap.mmap | None = None
        self.reader = self._open()
        self.connections = list(self.reader.connections)
        if self.fmt == "ros1":
            # Uncompressed messages are served straight from a read-only map of the file: no copy of a
            # 12 MB cloud through a read buffer, and frames can keep zero-copy views of their bytes.
            with self.path.open("rb") as f:
                self._map = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)

    # -- opening -------------------------------------------------------------------------------------
    def _open(self) -> Any:
        path = self.path
        if not path.exists():
            raise _bag_error(path, "no such file or directory")
        is_ros1 = path.is_file() and path.suffix == ".bag"
        if path.is_file() and not is_ros1:
            with path.open("rb") as f:
                is_ros1 = f.read(len(ROS1_MAGIC)) == ROS1_MAGIC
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
        _check_ros2_inputs(path)
        try:
            reader = Reader(path)
            reader.open()
        except Exception as err:
            raise _bag_error(self.path, f"cannot read ROS2 bag: {_describe(err)}") from None
        self.path = path
        self.compression = reader.compression_format or "none"
        return reader

    def close(self) -> None:
        # The map is not closed explicitly: decoded frames may still hold zero-copy arrays on it (numpy
        # keeps the mmap object as their base), and closing would leave them dangling. Dropping our
        # reference unmaps it as soon as the last such array is gone.
        self._map = None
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
        times = self._mcap_times(conn.topic)
        if times is not None:
            return times
        # No usable message index: scan this connection once.
        return np.fromiter((t for _, t, _ in self.reader.messages([conn])), dtype=np.int64)

    def _mcap_times(self, topic: str) -> np.ndarray | None:
        """Log times of `topic` from the MCAP message-index records that follow each chunk (no chunk is
        decompressed). None when the file has no chunk index."""
        from rosbags.rosbag2.storage_mcap import McapReader

        storage = self.reader.storage
        storages = [storage] if isinstance(storage, McapReader) else list(getattr(storage, "storages", []))
        parts = []
        for st in storages:
            if not isinstance(st, McapReader) or not st.chunks or st.bio is None:
                return None
            channels = [c.id for c in st.connections if c.topic == topic]
            for chunk in st.chunks:
                for cid in channels:
                    offset = chunk.message_index_offsets.get(cid)
                    if offset is not None:
                        parts.append(_mcap_index_times(st.bio, offset))
        return np.sort(np.concatenate(parts)) if parts else np.zeros(0, np.int64)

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
    def raw(self, conn: Any, index: int) -> tuple[int, bytes | memoryview]:
        """(record time ns, serialised bytes) of message `index` of `conn`; reads only its chunk/rows."""
        if self.fmt == "ros1":
            direct = self._ros1_direct(conn, index)
            if direct is not None:
                return direct
        times = self.times(conn)
        t = int(times[index])
        # Several messages may share a record time: skip to the right one among them.
        skip = index - int(np.searchsorted(times, t, side="left"))
        for k, (_, ts, data) in enumerate(self._messages([conn], t, t + 1)):
            if k == skip:
                return ts, data
        raise _bag_error(self.path, f"message {index} of {conn.topic} is listed in the index but missing")

    def _ros1_direct(self, conn: Any, index: int) -> tuple[int, memoryview] | None:
        """One message record of an uncompressed chunk as a view of the mapped file. None when the chunk
        is compressed or the record is not where the index says, so the caller falls back to rosbags."""
        return self._ros1_entry(self.reader.indexes[conn.id][index])

    def _ros1_entry(self, entry: Any) -> tuple[int, memoryview] | None:
        from rosbags.rosbag1.reader import decompressors

        chunk = self.reader.chunks[entry.chunk_pos]
        mm = self._map
        if mm is None or chunk.decompressor is not decompressors["none"]:
            return None
        pos, end = chunk.datapos + entry.offset, min(chunk.datapos + chunk.datasize, len(mm))
        while pos + 8 <= end:
            (hlen,) = struct.unpack_from("<I", mm, pos)
            if pos + 8 + hlen > end:
                return None
            op = _header_op(mm[pos + 4 : pos + 4 + hlen])
            (dlen,) = struct.unpack_from("<I", mm, pos + 4 + hlen)
            data_pos = pos + 8 + hlen
            if op == 0x07:  # a connection record precedes the message: skip it
                pos = data_pos + dlen
                continue
            if op != 0x02 or data_pos + dlen > end:
                return None
            return entry.time, memoryview(mm)[data_pos : data_pos + dlen]
        return None

    def messages(
        self, conns: list[Any], start: int | None, stop: int | None
    ) -> Iterator[tuple[Any, int, bytes | memoryview]]:
        """(connection, time ns, bytes) in record-time order (file order among equal times)."""
        if self.fmt == "ros1" and self._all_uncompressed():
            return self._ros1_messages(conns, start, stop)
        return self._messages(conns, start, stop)

    def _all_uncompressed(self) -> bool:
        from rosbags.rosbag1.reader import decompressors

        return all(c.decompressor is decompressors["none"] for c in self.reader.chunks.values())

    def _ros1_messages(
        self, conns: list[Any], start: int | None, stop: int | None
    ) -> Iterator[tuple[Any, int, memoryview]]:
        entries = [(e, c) for c in conns for e in self.reader.indexes[c.id]]
        lo = -(2**63) if start is None else start
        hi = 2**63 - 1 if stop is None else stop
        entries = [ec for ec in entries if lo <= ec[0].time < hi]
        entries.sort(key=lambda ec: (ec[0].time, ec[0].chunk_pos, ec[0].offset))
        for entry, conn in entries:
            got = self._ros1_entry(entry)
            if got is None:
                raise _bag_error(
                    self.path, f"message of {conn.topic} at {entry.time} ns is not where the bag index says"
                )
            yield conn, got[0], got[1]

    def _messages(self, conns: list[Any], start: int | None, stop: int | None) -> Iterator[tuple[Any, int, bytes]]:
        try:
            yield from self.reader.messages(connections=conns, start=start, stop=stop)
        except InputError:
            raise
        except Exception as err:
            raise _bag_error(
                self.path, f"cannot read message data: {_describe(err)}", "the bag is truncated or damaged"
            ) from None


def _mcap_index_times(bio: Any, offset: int) -> np.ndarray:
    """Times of one MCAP MessageIndex record (op 0x07: channel u16, then (log_time u64, offset u64)[])."""
    bio.seek(offset)
    head = bio.read(1 + 8 + 2 + 4)
    if len(head) < 15 or head[0] != 0x07:
        raise BagError(f"no MCAP message index at byte {offset}")
    (size,) = struct.unpack_from("<I", head, 11)
    entries = np.frombuffer(bio.read(size), dtype=np.dtype([("t", "<u8"), ("o", "<u8")]))
    return entries["t"].astype(np.int64)


def _header_op(header: bytes) -> int | None:
    pos = 0
    while pos + 4 <= len(header):
        (size,) = struct.unpack_from("<I", header, pos)
        field = header[pos + 4 : pos + 4 + size]
        if field.startswith(b"op="):
            return field[3]
        pos += 4 + size
    return None


def _describe(err: BaseException) -> str:
    text = str(err) or type(err).__name__
    return text if len(text) < 300 else text[:300] + "..."
