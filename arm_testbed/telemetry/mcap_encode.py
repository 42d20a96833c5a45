"""A block of ticks as MCAP message records, encoded in compiled code.

Per tick and per tick topic, one MCAP Message record (opcode, record length, channel id, sequence,
log time, publish time: the simulated time) whose payload is the topic's protobuf message. Every
field of those messages has a fixed wire layout except the pose's timestamp (two varints), so a
topic's payload is a short *program* of operations, built once per log from the topic's fields
(:func:`compile_topic`, :func:`compile_pose`) and run over the rows of the block
(:func:`encode_block`):

====================  ================================================================
``OP_CONST``          bytes from the pool (field keys, packed lengths, strings)
``OP_F64``            one double from a column of the value matrix (little-endian)
``OP_U32``            one fixed32 from a column (the 1-based mode)
``OP_F64S``           ``width`` doubles from consecutive columns (a packed repeated double)
``OP_TIMESTAMP``      google.protobuf.Timestamp of the record's log time, as a submessage
====================  ================================================================

The value matrix holds the block's columns side by side (``ValueLayout``). Every field is
written, zeros included (protobuf readers accept that; it keeps each message's length fixed).
"""

from __future__ import annotations

import numpy as np
from numba import njit

OP_CONST, OP_F64, OP_U32, OP_F64S, OP_TIMESTAMP = range(5)
#: Bytes of an MCAP Message record before its payload: opcode, length, channel, sequence, times.
RECORD_HEAD = 1 + 8 + 2 + 4 + 8 + 8
OPCODE_MESSAGE = 0x05


def varint(v: int) -> bytes:
    """A protobuf base-128 varint."""
    out = bytearray()
    while True:
        b = v & 0x7F
        v >>= 7
        if v:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def key(number: int, wire: int) -> bytes:
    """A protobuf field key (field number, wire type: 0 varint, 1 i64, 2 length, 5 i32)."""
    return varint((number << 3) | wire)


class ValueLayout:
    """Where each column of a block sits in the value matrix: ``offset[name] = (first, width)``."""

    def __init__(self, shapes: dict[str, tuple[int, ...]]) -> None:
        self.offset: dict[str, tuple[int, int]] = {}
        first = 0
        for name, shape in shapes.items():
            width = int(np.prod(shape, dtype=np.int64)) if shape else 1
            self.offset[name] = (first, width)
            first += width
        self.width = first

    def matrix(self, cols: dict[str, np.ndarray], a: int, b: int) -> np.ndarray:
        """Rows [a, b) of every column, as float64, side by side."""
        out = np.empty((b - a, self.width))
        for name, (first, width) in self.offset.items():
            if width:
                out[:, first:first + width] = np.asarray(cols[name][a:b],
                                                         dtype=np.float64).reshape(b - a, width)
        return out


class Program:
    """The operations of one topic's payload, with their constant bytes."""

    def __init__(self) -> None:
        self.ops: list[tuple[int, int, int]] = []
        self.pool = bytearray()
        self.max_bytes = 0  # the payload's largest size

    def const(self, data: bytes) -> None:
        self.ops.append((OP_CONST, len(self.pool), len(data)))
        self.pool += data
        self.max_bytes += len(data)

    def value(self, op: int, column: int, width: int = 1) -> None:
        self.ops.append((op, column, width))
        self.max_bytes += {OP_F64: 8, OP_U32: 4, OP_F64S: 8 * width}[op]

    def timestamp(self, number: int) -> None:
        self.ops.append((OP_TIMESTAMP, number, 0))
        self.max_bytes += len(key(number, 2)) + 1 + 2 * (1 + 10)


def compile_topic(fields, layout: ValueLayout) -> Program:
    """A signal topic's message: ``fields`` are (field, column, kind) with kind "double",
    "fixed32" or "doubles" (packed repeated double); field numbers count from 1."""
    p = Program()
    for number, (_, column, kind) in enumerate(fields, start=1):
        first, width = layout.offset[column]
        if kind == "double":
            p.const(key(number, 1))
            p.value(OP_F64, first)
        elif kind == "fixed32":
            p.const(key(number, 5))
            p.value(OP_U32, first)
        else:
            p.const(key(number, 2) + varint(8 * width))
            if width:
                p.value(OP_F64S, first, width)
    return p


def compile_pose(layout: ValueLayout, parent: str, child: str) -> Program:
    """foxglove.FrameTransform (timestamp, parent_frame_id, child_frame_id, translation,
    rotation) with every field set: MuJoCo's payload position and the link's quaternion, reordered
    from MuJoCo's w x y z to foxglove's x y z w."""
    p = Program()
    pos, _ = layout.offset["payload_pos"]
    quat, _ = layout.offset["link_quat"]
    p.timestamp(1)
    for number, text in ((2, parent), (3, child)):
        b = text.encode()
        p.const(key(number, 2) + varint(len(b)) + b)
    p.const(key(4, 2) + varint(3 * 9))  # Vector3 x, y, z
    for i in range(3):
        p.const(key(i + 1, 1))
        p.value(OP_F64, pos + i)
    p.const(key(5, 2) + varint(4 * 9))  # Quaternion x, y, z, w
    for i, j in enumerate((1, 2, 3, 0)):
        p.const(key(i + 1, 1))
        p.value(OP_F64, quat + j)
    return p


class BlockEncoder:
    """The programs of a log's tick topics, in channel order, as the arrays the compiled loop
    reads."""

    def __init__(self, programs: list[Program], channel_ids: list[int]) -> None:
        pool = bytearray()
        ops, start = [], [0]
        for p in programs:
            base = len(pool)
            pool += p.pool
            ops += [(op, a + base if op == OP_CONST else a, w) for op, a, w in p.ops]
            start.append(len(ops))
        self.ops = np.array(ops, dtype=np.int64).reshape(-1, 3)
        self.start = np.array(start, dtype=np.int64)
        self.pool = np.frombuffer(bytes(pool) or b"\0", dtype=np.uint8)
        self.channels = np.array(channel_ids, dtype=np.int64)
        self.row_bytes = sum(RECORD_HEAD + p.max_bytes for p in programs)

    def encode(self, values: np.ndarray, ns: np.ndarray, seq0: np.ndarray
               ) -> tuple[bytes, np.ndarray]:
        """The block's records, tick by tick and channel by channel within a tick, and each
        record's length (rows, channels)."""
        n = values.shape[0]
        out = np.empty(max(1, n * self.row_bytes), dtype=np.uint8)
        rec_len = np.zeros((n, len(self.channels)), dtype=np.int64)
        values = np.ascontiguousarray(values, dtype="<f8")
        raw = values.view(np.uint8).reshape(n, 8 * values.shape[1])
        used = encode_block(values, raw, np.ascontiguousarray(ns, dtype=np.uint64),
                            self.ops, self.start, self.pool, self.channels,
                            np.ascontiguousarray(seq0, dtype=np.int64), out, rec_len)
        return out[:used].tobytes(), rec_len


#: Indexes are unsigned in the compiled loop: numba then drops the negative-index wraparound
#: check of every byte store and vectorises the copies (4x faster than signed indexes here).
_U = np.uint64


@njit(cache=True, nogil=True, inline="always")
def _uint(out, pos, v, nbytes):
    """``nbytes`` little-endian bytes of the unsigned ``v`` at ``out[pos]`` (``pos`` unsigned)."""
    for i in range(nbytes):
        out[pos + _U(i)] = np.uint8((v >> _U(8 * i)) & _U(0xFF))
    return pos + _U(nbytes)


@njit(cache=True, nogil=True, inline="always")
def _varint(out, pos, v):
    while v >= _U(0x80):
        out[pos] = np.uint8((v & _U(0x7F)) | _U(0x80))
        v >>= _U(7)
        pos += _U(1)
    out[pos] = np.uint8(v)
    return pos + _U(1)


@njit(cache=True, nogil=True, inline="always")
def _varint_len(v):
    n = 1
    while v >= _U(0x80):
        v >>= _U(7)
        n += 1
    return n


@njit(cache=True, nogil=True)
def encode_block(values, raw, ns, ops, start, pool, channels, seq0, out, rec_len):
    """Write the records of every row of ``values`` into ``out``; returns the bytes used.

    ``raw`` is the same value matrix as bytes (rows, 8 * columns: float64 little-endian), so a
    double is copied as its 8 bytes."""
    n = values.shape[0]
    C = channels.shape[0]
    pos = _U(0)
    for k in range(n):
        t = _U(ns[k])
        row = raw[k]
        for c in range(C):
            head = pos
            out[pos] = OPCODE_MESSAGE
            pos += _U(9)  # the record's length is filled in below
            pos = _uint(out, pos, _U(channels[c]), 2)
            pos = _uint(out, pos, _U((seq0[c] + k) & 0xFFFFFFFF), 4)
            pos = _uint(out, pos, t, 8)
            pos = _uint(out, pos, t, 8)
            for o in range(start[c], start[c + 1]):
                op, a, w = ops[o, 0], _U(ops[o, 1]), _U(ops[o, 2])
                if op == OP_CONST:
                    for i in range(w):
                        out[pos + _U(i)] = pool[a + _U(i)]
                    pos += w
                elif op == OP_F64 or op == OP_F64S:
                    m = _U(8) * (w if op == OP_F64S else _U(1))
                    first = _U(8) * a
                    for i in range(m):
                        out[pos + _U(i)] = row[first + _U(i)]
                    pos += m
                elif op == OP_U32:
                    pos = _uint(out, pos, _U(np.uint32(values[k, a])), 4)
                else:  # OP_TIMESTAMP: key, length, then seconds and nanoseconds as varints
                    sec = t // _U(1_000_000_000)
                    nsec = t % _U(1_000_000_000)
                    pos = _varint(out, pos, (a << _U(3)) | _U(2))
                    pos = _varint(out, pos, _U(2 + _varint_len(sec) + _varint_len(nsec)))
                    out[pos] = 0x08
                    pos = _varint(out, pos + _U(1), sec)
                    out[pos] = 0x10
                    pos = _varint(out, pos + _U(1), nsec)
            _uint(out, head + _U(1), pos - head - _U(9), 8)
            rec_len[k, c] = np.int64(pos - head)
    return np.int64(pos)
