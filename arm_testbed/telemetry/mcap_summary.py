"""An MCAP file's summary section, read record by record, keeping per chunk only what a reader
needs: the chunk's offset and its first and last log time (ns), in numpy arrays (24 bytes a
chunk). The ``mcap`` library's ``Summary`` keeps every chunk index as an object with a dict of
message-index offsets (about 1.5 KB a chunk: 430–470 MB for the 24 h log's chunks).

The schemas, channels and statistics are the ``mcap`` library's records; metadata and
attachments are read through their indexes, as the library's seeking reader does.
"""

from __future__ import annotations

import io
import struct
from dataclasses import dataclass, field

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
)
from mcap.stream_reader import StreamReader

MAGIC_SIZE = 8
FOOTER_SIZE = 1 + 8 + 8 + 8 + 4
#: Bytes of the summary section read at a time.
READ_BYTES = 1 << 20


@dataclass
class Summary:
    """What a reader keeps of a summary section. ``chunk_offset``, ``chunk_start_ns`` and
    ``chunk_end_ns`` are sorted by offset."""

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    statistics: Statistics | None = None
    metadata_offsets: list[int] = field(default_factory=list)
    attachment_offsets: list[int] = field(default_factory=list)
    chunk_offset: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    chunk_start_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.uint64))
    chunk_end_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.uint64))


def read_summary(fh) -> Summary | None:
    """The summary section of the open file ``fh`` (None: the file has none). ValueError where
    the footer or a summary record is damaged."""
    size = fh.seek(0, io.SEEK_END)
    if size < 2 * MAGIC_SIZE + FOOTER_SIZE:
        raise ValueError("too short for a complete MCAP file")
    fh.seek(size - MAGIC_SIZE - FOOTER_SIZE)
    opcode, _, summary_start, _, _ = struct.unpack("<BQQQI", fh.read(FOOTER_SIZE))
    if opcode != Opcode.FOOTER:
        raise ValueError("no footer record at the end of the file")
    if summary_start == 0:
        return None
    end = size - MAGIC_SIZE - FOOTER_SIZE
    out = Summary()
    chunks = _ChunkColumns()
    fh.seek(summary_start)
    pos = summary_start
    buf, at = b"", 0
    while pos < end:
        if len(buf) - at < 9:
            buf, at = buf[at:] + fh.read(READ_BYTES), 0
        if len(buf) - at < 9:
            raise ValueError("the summary section ends inside a record")
        op, length = struct.unpack_from("<BQ", buf, at)
        if length > end - pos:
            raise ValueError(f"summary record at byte {pos} overruns the summary section")
        if len(buf) - at < 9 + length:
            buf, at = buf[at:] + fh.read(max(READ_BYTES, 9 + length)), 0
        body = buf[at + 9: at + 9 + length]
        at += 9 + length
        pos += 9 + length
        if op == Opcode.CHUNK_INDEX:
            chunks.add(*struct.unpack_from("<QQQ", body, 0))
        elif op in _RECORDS:
            rec = _RECORDS[op].read(ReadDataStream(io.BytesIO(body)))
            if op == Opcode.SCHEMA:
                out.schemas[rec.id] = rec
            elif op == Opcode.CHANNEL:
                out.channels[rec.id] = rec
            elif op == Opcode.STATISTICS:
                out.statistics = rec
            elif op == Opcode.METADATA_INDEX:
                out.metadata_offsets.append(rec.offset)
            else:
                out.attachment_offsets.append(rec.offset)
    out.chunk_offset, out.chunk_start_ns, out.chunk_end_ns = chunks.arrays()
    return out


def read_indexed(fh, offsets: list[int], kind: type) -> list:
    """The Metadata or Attachment records at ``offsets`` of the open file ``fh``."""
    out = []
    for off in offsets:
        fh.seek(off)
        rec = next(StreamReader(fh, skip_magic=True).records)
        if not isinstance(rec, kind):
            raise ValueError(f"expected a {kind.__name__} record at byte {off}, found "
                             f"{type(rec).__name__}")
        out.append(rec)
    return out


_RECORDS = {Opcode.SCHEMA: Schema, Opcode.CHANNEL: Channel, Opcode.STATISTICS: Statistics,
            Opcode.METADATA_INDEX: MetadataIndex, Opcode.ATTACHMENT_INDEX: AttachmentIndex}
__all__ = ["Attachment", "Metadata", "Summary", "read_indexed", "read_summary"]


class _ChunkColumns:
    """Chunk index entries gathered into growing numpy arrays (doubling), not objects."""

    def __init__(self) -> None:
        self.a = np.zeros((1024, 3), dtype=np.uint64)  # start time, end time, offset
        self.n = 0

    def add(self, start_ns: int, end_ns: int, offset: int) -> None:
        if self.n == len(self.a):
            self.a = np.concatenate([self.a, np.zeros_like(self.a)])
        self.a[self.n] = (start_ns, end_ns, offset)
        self.n += 1

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        a = self.a[: self.n]
        order = np.argsort(a[:, 2], kind="stable")
        a = a[order]
        return a[:, 2].astype(np.int64), a[:, 0].copy(), a[:, 1].copy()
