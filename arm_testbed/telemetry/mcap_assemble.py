"""A log's messages into blocks of rows: the tick topics' columns are buffered until every tick
topic has the row (so a block never depends on how the file was chunked), the other topics
become mode-switch events and /run/log lines.

A chunk's tick messages are decoded in one compiled call where their layout is the writer's
(telemetry/mcap_decode.py); any other chunk, and a stream (prefix-recovery) read, is decoded
message by message with the protobuf schemas stored in the file (``mcap_protobuf``'s decoder).
Both give the same columns, bit for bit.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np
from mcap.opcode import Opcode
from mcap.records import Channel, Schema
from mcap_protobuf.decoder import DecoderFactory

from arm_testbed.telemetry import plugin_signals
from arm_testbed.telemetry.mcap_decode import OK, TickDecoder
from arm_testbed.telemetry.mcap_scene import PAYLOAD_FRAME, WORLD_FRAME
from arm_testbed.telemetry.mcap_topics import (  # the log's layout: what the writer wrote
    LOAD_TOPIC,
    LOG_TOPIC,
    MODE_TOPIC,
    POSE_TOPIC,
    REF_TOPIC,
    RUN_METADATA,
    SCENE_TOPIC,
    SIGNAL_TOPICS,
    SUMMARY_METADATA,
    TICK_TOPICS,
    meta_json,
)
from arm_testbed.telemetry.plugin_signals import SIGNALS_TOPIC


@dataclass
class Block:
    """One block of a log, as :class:`~arm_testbed.telemetry.mcap_read.LogStream` reads it:
    rows ``k0 .. k0 + ticks − 1`` of the tick columns, the mode switches and /run/log lines that
    came with them, and the log time (ns) of each row on each tick topic."""

    k0: int
    columns: dict[str, np.ndarray]
    events: list[dict]
    logs: list[tuple[float, int, str]]
    times: dict[str, np.ndarray]

    @property
    def ticks(self) -> int:
        return len(self.columns.get("t", ()))


class Assembler:
    """Decodes a log's chunks (:meth:`feed_chunk`) or batches of raw messages (:meth:`feed`)
    into :class:`Block` objects, and totals what it read on the log (``messages``,
    ``topic_counts``, ``time_span_ns``, ``ticks``, ``scenes``, ``switches``)."""

    def __init__(self, log) -> None:
        self.log = log
        self.factory = DecoderFactory()
        self.pending: dict[str, list[tuple[dict[str, np.ndarray], np.ndarray]]] = {
            t: [] for t in TICK_TOPICS}
        self.n_pending: dict[str, int] = dict.fromkeys(TICK_TOPICS, 0)
        self.counts: dict[str, int] = dict.fromkeys(TICK_TOPICS, 0)
        self.decoders: dict[int, object] = {}
        for cid in log.channels:
            self._decoder(cid)
        self.undecodable = 0
        self.raw_messages = 0
        self.k = 0
        self.times_differ = False
        self._fast: TickDecoder | None | bool = False  # False: not built yet

    def add_schema(self, rec: Schema) -> None:
        self.log.schemas[rec.id] = rec

    def add_channel(self, rec: Channel) -> None:
        self.log.channels[rec.id] = rec
        self.log.topic_counts.setdefault(rec.topic, 0)
        self._decoder(rec.id)
        self._fast = False

    def _decoder(self, cid: int):
        ch = self.log.channels[cid]
        schema = self.log.schemas.get(ch.schema_id)
        try:
            dec = (self.factory.decoder_for(ch.message_encoding, schema) if schema is not None
                   else None)
        except Exception:  # noqa: BLE001 - a damaged schema: that channel cannot be decoded
            dec = None
        self.decoders[cid] = dec
        # the optional tick topics: a plug-in's signals, the load torque (a run that poses one)
        if ch.topic in (SIGNALS_TOPIC, LOAD_TOPIC[0], REF_TOPIC[0]) and dec is not None \
                and ch.topic not in self.pending:
            self.pending[ch.topic] = []
            self.n_pending[ch.topic] = 0
            self.counts[ch.topic] = 0
        return dec

    def _tick_decoder(self) -> TickDecoder | None:
        if self._fast is False:
            wanted: dict[str, tuple | None] = {t: f for t, _, f in SIGNAL_TOPICS}
            wanted[SIGNALS_TOPIC] = None
            wanted[LOAD_TOPIC[0]] = LOAD_TOPIC[2]
            wanted[REF_TOPIC[0]] = REF_TOPIC[2]
            try:
                dec = TickDecoder(self.log.channels, self.log.schemas, self.log.shapes, wanted,
                                  (POSE_TOPIC, WORLD_FRAME, PAYLOAD_FRAME), plugin_signals.PREFIX,
                                  {c for c, d in self.decoders.items() if d is not None})
            except Exception:  # noqa: BLE001 - a layout it cannot build: protobuf decodes all
                dec = None
            self._fast = dec if dec is not None and dec.topics else None
        return self._fast

    def _live(self) -> bool:
        """Whether every tick topic has a decodable channel (else no row is ever whole)."""
        have = {self.log.channels[c].topic for c, d in self.decoders.items() if d is not None}
        return all(t in have for t in TICK_TOPICS)

    # -- decoding --------------------------------------------------------------------------------
    def feed_chunk(self, data: bytes):
        """Decode one chunk's records (decompressed, CRC checked); yield its block (if any)."""
        dec = self._tick_decoder()
        res = dec.decode(data) if dec is not None else None
        if res is None or res.status != OK:
            yield from self.feed(chunk_messages(data))
            return
        self.log.compiled_chunks += 1
        counts = self.log.topic_counts
        for i, out in enumerate(dec.topics):
            cols, times = res.topic(i)
            counts[out.topic] = counts.get(out.topic, 0) + len(times)
            self._add_rows(out.topic, cols, times)
        raw = [(int(cid), int(t), data[a:a + n]) for a, n, cid, t in res.other.tolist()]
        raw.sort(key=lambda m: m[1])  # stable: file order within a time
        events, lines = self._decode_messages(raw)
        n, lo, hi = (int(v) for v in res.span)
        yield from self._batch_done(n, (lo, hi) if n else None, events, lines)

    def feed(self, raw: list[tuple[int, int, bytes]]):
        """Decode a batch of (channel, log time, payload) messages (one chunk, or a stream
        read's batch) with protobuf; yield the block of the rows it completes (if any)."""
        raw = sorted(raw, key=lambda m: m[1])  # stable: file order within a time
        events, lines = self._decode_messages(raw)
        span = (raw[0][1], raw[-1][1]) if raw else None
        yield from self._batch_done(len(raw), span, events, lines)

    def _decode_messages(self, raw) -> tuple[list[dict], list[tuple[float, int, str]]]:
        log = self.log
        events: list[dict] = []
        lines: list[tuple[float, int, str]] = []
        counts = log.topic_counts
        channels = log.channels
        ticks: dict[str, tuple[list, list[int]]] = {}
        for cid, t_ns, data in raw:
            topic = channels[cid].topic
            counts[topic] = counts.get(topic, 0) + 1
            dec = self.decoders.get(cid)
            if dec is None:
                self.undecodable += 1
                continue
            try:
                msg = dec(data)
            except Exception:  # noqa: BLE001
                self.undecodable += 1
                continue
            if topic in self.pending:
                msgs, times = ticks.setdefault(topic, ([], []))
                msgs.append(msg)
                times.append(t_ns)
            elif topic == MODE_TOPIC:
                if msg.from_mode != 0:
                    events.append({"t": float(msg.t), "kind": "mode_switch",
                                   "from": int(msg.from_mode), "to": int(msg.to_mode)})
            elif topic == LOG_TOPIC:
                lines.append((float(msg.timestamp.ToNanoseconds()) / 1e9, int(msg.level),
                              msg.message))
            elif topic == SCENE_TOPIC:
                log.scenes += 1
        for topic, (msgs, times) in ticks.items():
            self._add_rows(topic, topic_columns(topic, msgs, log.shapes),
                           np.asarray(times, dtype=np.uint64))
        return events, lines

    def _add_rows(self, topic: str, cols: dict[str, np.ndarray], times: np.ndarray) -> None:
        if len(times):
            self.pending[topic].append((cols, times))
            self.n_pending[topic] += len(times)
            self.counts[topic] += len(times)

    def _batch_done(self, n: int, span, events, lines):
        log = self.log
        self.raw_messages += n
        if span is not None:
            old = log.time_span_ns
            log.time_span_ns = span if old is None else (min(old[0], span[0]),
                                                         max(old[1], span[1]))
        log.messages += n
        log.switches += len(events)
        block = self._rows()
        if block is not None or events or lines:
            if block is None:
                block = Block(self.k, {}, [], [], {})
            block.events, block.logs = events, lines
            yield block

    # -- rows ------------------------------------------------------------------------------------
    def _take(self, topic: str, n: int) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """The first n pending rows of a topic (fewer where it has fewer), removed."""
        segs = self.pending[topic]
        got, parts = 0, []
        while segs and got < n:
            cols, times = segs[0]
            k = min(n - got, len(times))
            if k == len(times):
                segs.pop(0)
                parts.append((cols, times))
            else:
                parts.append(({c: a[:k] for c, a in cols.items()}, times[:k]))
                segs[0] = ({c: a[k:] for c, a in cols.items()}, times[k:])
            got += k
        self.n_pending[topic] -= got
        if len(parts) == 1:
            return parts[0]
        if not parts:
            return {}, np.zeros(0, dtype=np.uint64)
        cols = {c: np.concatenate([p[0][c] for p in parts]) for c in parts[0][0]}
        return cols, np.concatenate([p[1] for p in parts])

    def _rows(self) -> Block | None:
        if not self._live():  # a tick topic that never comes: no whole row (count only)
            for t in self.pending:
                self.pending[t].clear()
                self.n_pending[t] = 0
            return None
        n = min(self.n_pending[t] for t in TICK_TOPICS)
        if n == 0:
            return None
        cols: dict[str, np.ndarray] = {}
        times: dict[str, np.ndarray] = {}
        for topic in self.pending:  # the tick topics in order, then a plug-in's signals
            c, tm = self._take(topic, n)
            cols.update(c)
            if topic in self.n_pending and topic in TICK_TOPICS:
                times[topic] = tm
        ref = times[TICK_TOPICS[0]]
        if not self.times_differ and any(not np.array_equal(times[t], ref) for t in TICK_TOPICS[1:]):
            self.times_differ = True
            self.first_times_differ = next(t for t in TICK_TOPICS[1:]
                                           if not np.array_equal(times[t], ref))
        if "d_load" not in cols:  # a run whose scenario posed no load logs no load topic
            cols["d_load"] = np.zeros(n)
        if "x_ref" not in cols and "x" in cols:  # nor a regulation run a reference topic
            cols["x_ref"] = np.zeros_like(cols["x"])
        block = Block(self.k, cols, [], [], times)
        self.k += n
        self.log.ticks = self.k
        return block

    def finish(self) -> None:
        """The problems only the whole read shows (counts, message totals)."""
        log = self.log
        probs: list[str] = []
        if log.record is None:
            probs.append(f"no reproduction record (metadata {RUN_METADATA!r})")
        if SUMMARY_METADATA not in log.metadata:
            probs.append(f"no run summary (metadata {SUMMARY_METADATA!r}): the run did not end "
                         "normally")
        if log.expected_messages is not None and log.expected_messages != log.messages:
            probs.append(f"read {log.messages} messages, the summary says {log.expected_messages}")
        if self.undecodable:
            probs.append(f"{self.undecodable} messages could not be decoded")
        counts = [self.counts[t] for t in TICK_TOPICS]
        if len(set(counts)) > 1:
            probs.append("tick topics have different message counts: "
                         + ", ".join(f"{t} {c}" for t, c in zip(TICK_TOPICS, counts, strict=True)))
        if self.times_differ:
            probs.append(f"{self.first_times_differ} log times differ from {TICK_TOPICS[0]}")
        if log.summary is None and SUMMARY_METADATA in log.metadata:  # found by the stream read
            meta = log.metadata[SUMMARY_METADATA]
            log.summary = meta_json(meta, "summary", None)
            log.stop = meta_json(meta, "stop", {})
        log.problems.extend(probs)


def chunk_messages(data: bytes) -> list[tuple[int, int, bytes]]:
    """The (channel, log time, payload) of a chunk's message records, parsed with struct."""
    out = []
    pos, end = 0, len(data)
    unpack = struct.unpack_from
    while pos < end:
        opcode, length = unpack("<BQ", data, pos)
        body = pos + 9
        if body + length > end:
            raise ValueError("record overruns its chunk")
        if opcode == Opcode.MESSAGE:
            cid, _, log_time = unpack("<HIQ", data, body)
            out.append((cid, log_time, data[body + 22: body + length]))
        pos = body + length
    return out


def topic_columns(topic: str, msgs: list, shapes: dict[str, tuple]) -> dict[str, np.ndarray]:
    """A tick topic's columns from its decoded protobuf messages."""
    if topic == SIGNALS_TOPIC:
        return plugin_signals.read_columns(msgs, shapes, len(msgs))
    if topic == POSE_TOPIC:
        return {
            "payload_pos": np.array([(p.translation.x, p.translation.y, p.translation.z)
                                     for p in msgs], dtype=np.float64).reshape(len(msgs), 3),
            "link_quat": np.array([(p.rotation.w, p.rotation.x, p.rotation.y, p.rotation.z)
                                   for p in msgs], dtype=np.float64).reshape(len(msgs), 4)}
    cols: dict[str, np.ndarray] = {}
    fields = next(f for t, _, f in (*SIGNAL_TOPICS, LOAD_TOPIC, REF_TOPIC) if t == topic)
    if msgs:  # a log written before a field existed has no column for it
        have = msgs[0].DESCRIPTOR.fields_by_name
        fields = tuple(f for f in fields if f[0] in have)
    for fname, col, kind in fields:
        if kind == "double":
            cols[col] = np.array([getattr(m, fname) for m in msgs], dtype=np.float64)
        elif kind == "fixed32":
            cols[col] = np.array([getattr(m, fname) for m in msgs], dtype=np.int64)
        else:
            width = int(np.prod(shapes[col])) if col in shapes else (
                len(getattr(msgs[0], fname)) if msgs else 0)
            a = np.array([list(getattr(m, fname)) for m in msgs], dtype=np.float64)
            cols[col] = a.reshape(len(msgs), *(shapes.get(col) or (width,)))
    return cols


def empty_columns(shapes: dict[str, tuple]) -> dict[str, np.ndarray]:
    """Every tick column with no rows (a log without ticks)."""
    cols: dict[str, np.ndarray] = {}
    for topic in TICK_TOPICS:
        cols.update(topic_columns(topic, [], shapes))
    cols["d_load"] = np.zeros(0)
    cols["x_ref"] = np.zeros_like(cols["x"]) if "x" in cols else np.zeros((0, 2))
    return cols
