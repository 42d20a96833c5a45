"""A chunk's tick messages back into columns in one compiled call: the inverse of
telemetry/mcap_encode.py's programs.

For each tick channel of a log the program is rebuilt from what the log itself stores: the
channel's protobuf schema (its fields, numbers, types) and the column shapes of the run's layout
metadata, with the same :func:`~arm_testbed.telemetry.mcap_encode.compile_topic` /
:func:`~arm_testbed.telemetry.mcap_encode.compile_pose` the writer uses; so a column or topic added
to the writer's programs is read without a change here. :func:`decode_chunk` runs the programs
backwards over a chunk's records: every constant byte (field keys, packed lengths, frame names)
must be the program's and every message exactly the program's length, otherwise the chunk is
reported undecodable and the caller decodes it with protobuf (logs written by older code, a
layout this module does not know). Where the bytes match, a value's bits are the bits protobuf
reads: the columns equal the protobuf path's, bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from google.protobuf import descriptor_pb2
from numba import njit

from arm_testbed.telemetry.mcap_encode import (
    OP_CONST,
    OP_F64,
    OP_F64S,
    OP_U32,
    OPCODE_MESSAGE,
    BlockEncoder,
    ValueLayout,
    compile_pose,
    compile_topic,
)

_F = descriptor_pb2.FieldDescriptorProto
POSE_SCHEMA = "foxglove.FrameTransform"
#: How a failed decode is reported (``ChunkColumns.status``).
OK, BAD_RECORD, BAD_MESSAGE = 0, 1, 2


@dataclass
class TopicOut:
    """One decoded topic: its columns as (name, kind, first, width, shape) in the value
    matrix; kind "double", "fixed32" or "doubles"."""

    topic: str
    columns: list[tuple[str, str, int, int, tuple[int, ...]]]


class TickDecoder:
    """The programs of a log's tick channels, as the arrays :func:`decode_chunk` reads.

    ``wanted[topic]`` lists the (field, column, kind) triples a topic's columns come from (those
    the protobuf path reads), ``None`` for a topic whose columns are named by its fields (a
    plug-in's signals: ``prefix + field``). ``pose`` is (topic, parent frame, child frame)."""

    def __init__(self, channels: dict, schemas: dict, shapes: dict[str, tuple],
                 wanted: dict[str, tuple | None], pose: tuple[str, str, str],
                 signal_prefix: str, decodable: set[int] | None = None) -> None:
        self.topics: list[TopicOut] = []
        programs, cids = [], []
        specs = []  # (cid, topic, fields or None for the pose, output columns)
        for cid, ch in sorted(channels.items()):
            if ch.topic not in wanted and ch.topic != pose[0]:
                continue
            if decodable is not None and cid not in decodable:
                continue  # protobuf cannot decode it either: the caller counts it undecodable
            schema = schemas.get(ch.schema_id)
            if schema is None or ch.message_encoding != "protobuf" or schema.encoding != "protobuf":
                continue
            if ch.topic == pose[0]:
                if schema.name != POSE_SCHEMA:
                    continue
                specs.append((cid, ch.topic, None, None))
                continue
            fields = _schema_fields(schema)
            if fields is None:
                continue
            want = wanted[ch.topic]
            by_field = {f: k for f, k in fields}
            if want is None:  # columns named by the fields
                cols = [(f, signal_prefix + f, k) for f, k in fields]
                if any(k != "double" for _, _, k in cols):
                    continue
            else:
                want = [w for w in want if w[0] in by_field]  # an older log may lack a field
                if any(by_field[f] != k for f, _, k in want):
                    continue  # a field of another type: protobuf decodes it
                col_of = {f: c for f, c, _ in want}
                cols = [(f, col_of.get(f, f"\0{ch.topic}/{f}"), k) for f, k in fields]
            if any(k == "doubles" and c not in shapes for _, c, k in cols):
                continue  # a vector column of unknown width
            out = [c for _, c, _ in cols] if want is None else [c for _, c, _ in want]
            specs.append((cid, ch.topic, cols, out))
        topics = [t for _, t, _, _ in specs]
        if len(set(topics)) != len(topics):
            specs = []  # two channels on one topic: their order is the protobuf path's to keep
        layout_shapes: dict[str, tuple] = {}
        for _, _, cols, _ in specs:
            if cols is None:
                layout_shapes["payload_pos"], layout_shapes["link_quat"] = (3,), (4,)
            else:
                for _, c, k in cols:
                    layout_shapes[c] = tuple(shapes[c]) if k == "doubles" else ()
        self.layout = ValueLayout(layout_shapes)
        kinds: dict[str, str] = {"payload_pos": "doubles", "link_quat": "doubles"}
        for cid, topic, cols, out in specs:
            if cols is None:
                programs.append(compile_pose(self.layout, pose[1], pose[2]))
                out = ["payload_pos", "link_quat"]
            else:
                programs.append(compile_topic(cols, self.layout))
                kinds.update({c: k for _, c, k in cols})
            cids.append(cid)
            self.topics.append(TopicOut(topic, [
                (c, kinds[c], *self.layout.offset[c], layout_shapes[c]) for c in out]))
        enc = BlockEncoder(programs, cids)
        self.ops, self.start, self.pool = enc.ops, enc.start, enc.pool
        self.program_of = np.full(1 << 16, -1, dtype=np.int64)
        for i, cid in enumerate(cids):
            self.program_of[cid] = i
        self.channel_ids = cids

    def decode(self, data: bytes) -> ChunkColumns:
        """The chunk's tick messages as columns (see :class:`ChunkColumns`)."""
        buf = np.frombuffer(data, dtype=np.uint8)
        status, values, counts, times, other, span = decode_chunk(
            buf, self.program_of, self.ops, self.start, self.pool, self.layout.width)
        return ChunkColumns(self, int(status), values, counts, times, other, span)


class ChunkColumns:
    """What :func:`decode_chunk` gave for one chunk: ``status`` (OK or why not); per tick
    topic, the columns and log times of its messages (:meth:`topic`); ``other``, the
    (offset, length, channel, log time) of every other message, in file order; ``span``, the
    chunk's (message count, first, last log time)."""

    def __init__(self, dec: TickDecoder, status, values, counts, times, other, span) -> None:
        self.status, self._dec = status, dec
        self._values, self.counts, self._times = values, counts, times
        self.other, self.span = other, span

    def topic(self, i: int) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """Topic ``i``'s columns and log times (ns), in log-time order (stable)."""
        n = int(self.counts[i])
        bits = self._values[:n]
        times = self._times[:n, i]
        order = None
        if n > 1 and np.any(times[1:] < times[:-1]):
            order = np.argsort(times, kind="stable")
            times = times[order]
        cols: dict[str, np.ndarray] = {}
        for name, kind, first, width, shape in self._dec.topics[i].columns:
            b = bits[:, first:first + width]
            if order is not None:
                b = b[order]
            if kind == "fixed32":
                cols[name] = b[:, 0].astype(np.int64)
            elif kind == "double":
                cols[name] = b[:, 0].copy().view(np.float64)
            else:
                # (the pose program's inverse already puts the quaternion in MuJoCo's w x y z)
                cols[name] = np.ascontiguousarray(b).view(np.float64).reshape(n, *shape)
        return cols, np.ascontiguousarray(times)


def _schema_fields(schema) -> list[tuple[str, str]] | None:
    """(field, kind) of a schema's message in field-number order, numbered 1, 2, …; None where
    a field is not a double, a fixed32 or a packed repeated double (or numbers skip)."""
    try:
        fds = descriptor_pb2.FileDescriptorSet.FromString(bytes(schema.data))
    except Exception:  # noqa: BLE001 - a damaged schema: not decodable here
        return None
    for f in fds.file:
        for m in f.message_type:
            name = f"{f.package}.{m.name}" if f.package else m.name
            if name != schema.name:
                continue
            out = []
            for number, fd in enumerate(sorted(m.field, key=lambda x: x.number), start=1):
                if fd.number != number or fd.HasField("oneof_index"):
                    return None
                if fd.type == _F.TYPE_DOUBLE and fd.label == _F.LABEL_REPEATED:
                    if fd.options.HasField("packed") and not fd.options.packed:
                        return None
                    out.append((fd.name, "doubles"))
                elif fd.label == _F.LABEL_REPEATED:
                    return None
                elif fd.type == _F.TYPE_DOUBLE:
                    out.append((fd.name, "double"))
                elif fd.type == _F.TYPE_FIXED32:
                    out.append((fd.name, "fixed32"))
                else:
                    return None
            return out
    return None


@njit(cache=True, nogil=True, inline="always")
def _u(data, pos, nbytes):
    v = np.uint64(0)
    for i in range(nbytes):
        v |= np.uint64(data[pos + i]) << np.uint64(8 * i)
    return v


@njit(cache=True, nogil=True, inline="always")
def _read_varint(data, pos, end):
    """(value, next position); next position −1 where the varint is cut or too long."""
    v = np.uint64(0)
    shift = 0
    while pos < end and shift < 64:
        b = data[pos]
        v |= np.uint64(b & 0x7F) << np.uint64(shift)
        pos += 1
        if b < 0x80:
            return v, pos
        shift += 7
    return v, -1


@njit(cache=True, nogil=True)
def _run_program(data, pos, end, ops, lo, hi, pool, values, row, t):
    """Run ops[lo:hi] backwards over the payload data[pos:end] into values[row]; True where the
    payload is exactly the program's."""
    for o in range(lo, hi):
        op, a, w = ops[o, 0], ops[o, 1], ops[o, 2]
        if op == OP_CONST:
            if pos + w > end:
                return False
            for i in range(w):
                if data[pos + i] != pool[a + i]:
                    return False
            pos += w
        elif op == OP_F64 or op == OP_F64S:
            m = w if op == OP_F64S else 1
            if pos + 8 * m > end:
                return False
            for q in range(m):
                values[row, a + q] = _u(data, pos, 8)
                pos += 8
        elif op == OP_U32:
            if pos + 4 > end:
                return False
            values[row, a] = _u(data, pos, 4)
            pos += 4
        else:  # OP_TIMESTAMP: key, length, seconds and nanoseconds of the log time
            k, pos = _read_varint(data, pos, end)
            if pos < 0 or k != np.uint64((a << 3) | 2):
                return False
            n, pos = _read_varint(data, pos, end)
            if pos < 0:
                return False
            stop = pos + np.int64(n)
            if stop > end or pos >= stop or data[pos] != 0x08:
                return False
            sec, pos = _read_varint(data, pos + 1, stop)
            if pos < 0 or pos >= stop or data[pos] != 0x10:
                return False
            nsec, pos = _read_varint(data, pos + 1, stop)
            if pos != stop or sec * np.uint64(1_000_000_000) + nsec != t:
                return False
    return pos == end


@njit(cache=True, nogil=True)
def decode_chunk(data, program_of, ops, start, pool, width):
    """Decode every message of a chunk's records whose channel has a program; list the rest.

    Returns (status, values (rows, width) as the values' bits, counts per program, log times
    (rows, programs), other messages (k, 4): offset, length, channel, log time, span: message
    count, first and last log time)."""
    P = start.shape[0] - 1
    end = data.shape[0]
    counts = np.zeros(P, dtype=np.int64)
    n_other = 0
    pos = 0
    while pos < end:  # pass 1: the records' shape and counts
        if pos + 9 > end:
            return BAD_RECORD, np.zeros((0, width), np.uint64), counts, \
                np.zeros((0, P), np.uint64), np.zeros((0, 4), np.int64), np.zeros(3, np.uint64)
        length = np.int64(_u(data, pos + 1, 8))
        body = pos + 9
        if length < 0 or body + length > end:
            return BAD_RECORD, np.zeros((0, width), np.uint64), counts, \
                np.zeros((0, P), np.uint64), np.zeros((0, 4), np.int64), np.zeros(3, np.uint64)
        if data[pos] == OPCODE_MESSAGE:
            if length < 22:
                return BAD_RECORD, np.zeros((0, width), np.uint64), counts, \
                    np.zeros((0, P), np.uint64), np.zeros((0, 4), np.int64), np.zeros(3, np.uint64)
            p = program_of[np.int64(_u(data, body, 2))]
            if p >= 0:
                counts[p] += 1
            else:
                n_other += 1
        pos = body + length
    rows = 0
    for p in range(P):
        rows = max(rows, counts[p])
    values = np.zeros((rows, width), dtype=np.uint64)
    times = np.zeros((rows, P), dtype=np.uint64)
    other = np.zeros((n_other, 4), dtype=np.int64)
    span = np.zeros(3, dtype=np.uint64)
    row = np.zeros(P, dtype=np.int64)
    j = 0
    pos = 0
    while pos < end:  # pass 2: the values
        length = np.int64(_u(data, pos + 1, 8))
        body = pos + 9
        if data[pos] == OPCODE_MESSAGE:
            cid = np.int64(_u(data, body, 2))
            t = _u(data, body + 6, 8)
            if span[0] == 0 or t < span[1]:
                span[1] = t
            if span[0] == 0 or t > span[2]:
                span[2] = t
            span[0] += 1
            p = program_of[cid]
            if p >= 0:
                r = row[p]
                if not _run_program(data, body + 22, body + length, ops, start[p], start[p + 1],
                                    pool, values, r, t):
                    return BAD_MESSAGE, values, counts, times, other, span
                times[r, p] = t
                row[p] = r + 1
            else:
                other[j, 0] = body + 22
                other[j, 1] = length - 22
                other[j, 2] = cid
                other[j, 3] = np.int64(t)
                j += 1
        pos = body + length
    return OK, values, counts, times, other, span
