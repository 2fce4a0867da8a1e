"""rosbags' ROS1 writer, plus a path that writes a large message (a 12 MB OS0 cloud) into its chunk
straight from its parts, skipping the chunk buffer and the joined copy of the serialised message.

Everything else (connections, index records, chunk infos, the bag header) stays rosbags' own, so the
files are the ones rosbags would write, only with fewer copies on the way."""

from __future__ import annotations

import struct
from collections import defaultdict
from collections.abc import Sequence
from io import BytesIO
from typing import Any

from rosbags.rosbag1 import Writer
from rosbags.rosbag1.reader import RecordType
from rosbags.rosbag1.writer import MAXSIZE, Header, WriteChunk

_U32 = struct.Struct("<I").pack


class Rosbag1Writer(Writer):
    def write_parts(self, connection: Any, timestamp: int, parts: Sequence[bytes | memoryview]) -> None:
        """Write one message given as consecutive byte parts (e.g. serialised head, point data, tail)."""
        size = sum(len(p) for p in parts)
        if self.compression_format != "none" or size < self.chunk_threshold or self.bio is None:
            self.write(connection, timestamp, b"".join(parts))
            return
        if connection not in self.connections:
            self.write(connection, timestamp, b"".join(parts))  # let rosbags raise its own error
            return
        pending = self.chunks[-1]
        prefix = pending.data.getvalue()  # connection records and small messages not yet flushed
        record = BytesIO()
        header = Header()
        header.set_uint32("conn", connection.id)
        header.set_time("time", timestamp)
        header.write(record, RecordType.MSGDATA)
        record.write(_U32(size))
        head = record.getvalue()
        chunk_size = len(prefix) + len(head) + size

        pending.pos = self.bio.tell()
        chunk_header = Header()
        chunk_header.set_string("compression", "none")
        chunk_header.set_uint32("size", chunk_size)
        chunk_header.write(self.bio, RecordType.CHUNK)
        self.bio.write(_U32(chunk_size))
        self.bio.write(prefix)
        self.bio.write(head)
        for part in parts:
            self.bio.write(part)

        pending.connections[connection.id].append((timestamp, len(prefix)))
        pending.start = min(pending.start, timestamp)
        pending.end = max(pending.end, timestamp)
        self._write_index(pending)
        pending.data.close()
        self.chunks.append(WriteChunk(BytesIO(), -1, MAXSIZE, 0, defaultdict(list)))

    def _write_index(self, chunk: WriteChunk) -> None:
        """The IDXDATA records following a chunk (same records rosbags writes in write_chunk)."""
        assert self.bio
        for cid, items in chunk.connections.items():
            header = Header()
            header.set_uint32("ver", 1)
            header.set_uint32("conn", cid)
            header.set_uint32("count", len(items))
            header.write(self.bio, RecordType.IDXDATA)
            self.bio.write(_U32(len(items) * 12))
            for time, offset in items:
                self.bio.write(_U32(time // 1_000_000_000) + _U32(time % 1_000_000_000) + _U32(offset))
