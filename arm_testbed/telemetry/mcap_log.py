"""The run's MCAP log (``logs/<run>.mcap``): one message per control tick on each signal topic.

Topics (log and publish times are nanoseconds of *simulated* time, t_k = k T_c):

======================== ============================ ============================================
topic                    schema (protobuf)            content, per control tick unless noted
======================== ============================ ============================================
``/arm/state``           ``arm_testbed.ArmState``     t (s), mode (1-based), x, z
``/arm/pose``            ``foxglove.FrameTransform``  world → payload: MuJoCo's payload position
                                                      and the link's orientation
``/controller/inputs``   ``arm_testbed.ControllerInputs`` what the law saw: the believed mode σ
                                                      (1-based) and the measured state y
``/controller/observer`` ``arm_testbed.Observer``     ω̂, d̂0, observer state v
``/controller/network``  ``arm_testbed.Network``      θ̂ᵀξ(x), ‖θ̂‖, θ̂
``/controller/command``  ``arm_testbed.Command``      u, sat(u), d3 = sat(u) − u_sent, u_sent (u delayed)
``/disturbance``         ``arm_testbed.Disturbance``  ω, d0, d1, d2, F(t), f(x)
``/disturbance/load``    ``arm_testbed.DisturbanceLo  the load torque d_load at the joint (only in
                         ad``                         runs whose scenario poses one)
``/reference``            ``arm_testbed.Reference``    x_ref = (r, ṙ) of ``[reference]`` (only in
                                                      runs whose scenario poses one)
``/arm/mode``            ``arm_testbed.ModeSwitch``   the initial mode at t = 0, then each switch
``/arm/scene``           ``foxglove.SceneUpdate``     link and payload (its size shows the mode),
                                                      the pivot's axle; at t = 0 and at each switch
``/run/log``             ``foxglove.Log``             start, mode switches, stop, end
``/controller/signals``  ``arm_testbed.ControllerSig  a plug-in's ``signals()``, one double field
                         nals``                       per key (only in plug-in runs that have them)
======================== ============================ ============================================

Every value is a protobuf ``double`` (or ``fixed32`` for the mode), so the log is lossless: the
replayed columns are bit-identical to the run's. The reproduction record is the metadata record
``arm_testbed.run`` plus attachments (scenario, controller, mode table, MJCF, the record as
JSON); ``arm_testbed.summary`` (metrics, stop reason) is written when the run ends.

Speed: messages are encoded a whole block of ticks at a time in compiled code
(telemetry/mcap_encode.py: protobuf's wire format for fixed-width fields is a fixed byte
layout), and a block becomes one chunk that is handed to the ``mcap`` library's writer, which
does the compression (zstd at level ``mcap_compression.ZSTD_LEVEL``; a small chunk that it does not shrink,
such as the closing log lines, is stored uncompressed), the indexes and the summary. Logs
written before zstd have LZ4 chunks; the reader takes both (``compression="lz4"`` still writes
them). Where that writer's internals are
not what this module expects, it falls back to ``Writer.add_message`` per message (same bytes,
slower).
"""

from __future__ import annotations

import json
import os
import struct
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.opcode import Opcode
from mcap.records import MessageIndex
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, IndexType, Writer
from mcap_protobuf.schema import build_file_descriptor_set

from arm_testbed.telemetry.mcap_compression import (
    COMPRESSION,
    COMPRESSION_TYPES,
    uncompressed_if_no_gain,
    zstd_at_level,
)
from arm_testbed.telemetry.mcap_encode import (
    BlockEncoder,
    ValueLayout,
    compile_pose,
    compile_topic,
)
from arm_testbed.telemetry.mcap_scene import PAYLOAD_FRAME, WORLD_FRAME, scene_update
from arm_testbed.telemetry.mcap_topics import (  # noqa: F401  (this module's names)
    COLUMN_FIELDS,
    LOAD_TOPIC,
    LOG_TOPIC,
    MODE_TOPIC,
    OPTIONAL_TOPICS,
    POSE_TOPIC,
    REF_TOPIC,
    RUN_METADATA,
    SCENE_TOPIC,
    SIGNAL_TOPICS,
    SUMMARY_METADATA,
    TICK_TOPICS,
)
from arm_testbed.version import __version__

PACKAGE = "arm_testbed"
PROTO_FILE = "arm_testbed/telemetry.proto"
PROFILE = ""  # no MCAP profile: plain protobuf channels
LIBRARY = f"arm-testbed/{__version__}; {LIBRARY_IDENTIFIER}"

_MODE_SWITCH = ("ModeSwitch", (("t", "double"), ("from_mode", "fixed32"), ("to_mode", "fixed32")))


# -- schemas -------------------------------------------------------------------------------------
def _build_classes() -> dict[str, type]:
    F = descriptor_pb2.FieldDescriptorProto
    kinds = {"double": (F.TYPE_DOUBLE, F.LABEL_OPTIONAL), "fixed32": (F.TYPE_FIXED32, F.LABEL_OPTIONAL),
             "doubles": (F.TYPE_DOUBLE, F.LABEL_REPEATED)}
    fdp = descriptor_pb2.FileDescriptorProto(name=PROTO_FILE, package=PACKAGE, syntax="proto3")
    specs = [(name, [(f, k) for f, _, k in fields])
             for _, name, fields in (*SIGNAL_TOPICS, LOAD_TOPIC, REF_TOPIC)]
    specs.append((_MODE_SWITCH[0], list(_MODE_SWITCH[1])))
    for name, fields in specs:
        msg = fdp.message_type.add(name=name)
        for number, (fname, kind) in enumerate(fields, start=1):
            typ, label = kinds[kind]
            msg.field.add(name=fname, number=number, type=typ, label=label)
    pool = descriptor_pool.DescriptorPool()
    pool.Add(fdp)
    return {name: message_factory.GetMessageClass(pool.FindMessageTypeByName(f"{PACKAGE}.{name}"))
            for name, _ in specs}


MESSAGE_CLASSES = _build_classes()


def schema_data(cls) -> bytes:
    """The MCAP schema data of a protobuf class: its FileDescriptorSet with dependencies."""
    return build_file_descriptor_set(cls).SerializeToString()


def _message_record(channel: int, seq: int, ns: int, payload: bytes) -> bytes:
    return struct.pack("<BQHIQQ", Opcode.MESSAGE, 22 + len(payload), channel, seq, ns, ns) + payload


@dataclass
class _PackedMessageIndex(MessageIndex):
    """A MessageIndex whose (log time, offset) entries are already packed little-endian."""

    packed: bytes = b""

    def write(self, stream) -> None:
        stream.start_record(Opcode.MESSAGE_INDEX)
        stream.write2(self.channel_id)
        stream.write4(len(self.packed))
        stream.write(self.packed)
        stream.finish_record()


# -- the writer ----------------------------------------------------------------------------------
def log_time_ns(t) -> np.ndarray:
    """Simulated time (s) -> MCAP log time (ns)."""
    return np.rint(np.asarray(t, dtype=np.float64) * 1e9).astype(np.uint64)


class McapLog:
    """Streams a run into an MCAP file, one chunk per block of ticks (``write``).

    ``close()`` writes the summary metadata, the indexes and the footer; it is idempotent and
    safe to call from a ``finally``. Until then the file is a valid MCAP *prefix* (every chunk
    complete and flushed), which ``replay`` reads.
    """

    def __init__(self, path: Path, *, record: dict, run_info: dict, shapes: dict[str, tuple],
                 geometry: dict, bulk: bool = True, create_time_ns: int | None = None,
                 compression: str = COMPRESSION, log_stride: int = 1) -> None:
        self.path = Path(path)
        kind = COMPRESSION_TYPES[compression]
        if kind == CompressionType.ZSTD:
            zstd_at_level()
        self._file = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._closed = False
        self._w = Writer(self._file, chunk_size=1 << 40, compression=kind,
                         index_types=IndexType.ALL, enable_crcs=True, enable_data_crcs=True)
        self._w.start(profile=PROFILE, library=LIBRARY)
        self.geometry = geometry
        self._bulk = bulk and _writer_internals(self._w) is not None
        self._seq: dict[int, int] = {}
        self.messages = 0
        self.rows = 0
        self._channels: dict[str, int] = {}
        for topic, name, _ in SIGNAL_TOPICS:
            self._register(topic, MESSAGE_CLASSES[name])
        self._register(POSE_TOPIC, FrameTransform)
        self._register(MODE_TOPIC, MESSAGE_CLASSES[_MODE_SWITCH[0]])
        self._register(SCENE_TOPIC, SceneUpdate)
        self._register(LOG_TOPIC, Log)
        for spec, col in OPTIONAL_TOPICS:  # the load, the reference: only where posed
            if col in shapes:
                self._register(spec[0], MESSAGE_CLASSES[spec[1]])
        # a plug-in's signals(): a topic of its own, with a schema for its keys
        # (registered at the first block that has them: the file may be opened before the run)
        self._signal_cols: list[str] = []
        self._shapes = dict(shapes)
        self._encoder = None  # (BlockEncoder, ValueLayout, topics, channel ids), built when needed
        self._add_signal_channel(shapes)
        layout = {"columns": {k: list(v) for k, v in shapes.items()},
                  "fields": {k: list(v) for k, v in COLUMN_FIELDS.items()}}
        meta = {
            "format": str(record.get("format", "")),
            "record": json.dumps(record),
            "run": json.dumps(run_info),
            "layout": json.dumps(layout),
            "geometry": json.dumps(geometry),
            "time_unit": "log_time and publish_time: ns of simulated time (t_k = k T_c)",
        }
        for key in ("scenario_name", "seed", "duration_s", "physics_dt_s", "control_dt_s",
                    "torque_limit", "controller_path"):
            if key in record:
                meta[key] = str(record[key])
        meta["versions"] = json.dumps(record.get("versions", {}))
        # the platform the numbers were computed on (arm_testbed/platform_fingerprint.py)
        meta["platform"] = json.dumps(record.get("platform", {}))
        self._w.add_metadata(RUN_METADATA, meta)
        dt = record.get("control_dt_s")
        if dt:  # the rate of each channel (telemetry/log_rate.py)
            from arm_testbed.telemetry import log_rate

            ticks = [t for t in (*TICK_TOPICS, *(spec[0] for spec, _ in OPTIONAL_TOPICS))
                     if t in self._channels]
            self._w.add_metadata(log_rate.LOG_RATE_METADATA, log_rate.metadata(
                log_stride, 1.0 / float(dt), ticks, (MODE_TOPIC, SCENE_TOPIC, LOG_TOPIC)))
        now = time.time_ns() if create_time_ns is None else int(create_time_ns)
        self._create_time_ns = now
        for name, media, text in (
            ("scenario.toml", "application/toml", record.get("scenario_toml", "")),
            ("controller.toml", "application/toml", record.get("controller_toml", "")),
            ("mode_table.toml", "application/toml", record.get("mode_table_toml", "")),
            ("model.xml", "application/xml", record.get("mjcf", "")),
            ("run_record.json", "application/json", json.dumps(record, indent=1)),
        ):
            if text:
                self._w.add_attachment(create_time=now, log_time=0, name=name, media_type=media,
                                       data=text.encode())
        self._file.flush()

    def _add_signal_channel(self, columns) -> None:
        """A plug-in's signals(): the /controller/signals channel, one double field
        per ``signals/<key>`` column, registered once (before its first message)."""
        from arm_testbed.telemetry import plugin_signals as ps

        cols = ps.signal_columns(columns)
        if cols and not self._signal_cols:
            self._signal_cols = cols
            self._shapes.update({c: () for c in cols})
            self._register(ps.SIGNALS_TOPIC, ps.message_class(cols))
            self._signal_fields = ps.topic_fields(cols)

    def _register(self, topic: str, cls) -> None:
        sid = self._w.register_schema(name=cls.DESCRIPTOR.full_name, encoding="protobuf",
                                      data=schema_data(cls))
        self._channels[topic] = self._w.register_channel(topic=topic, message_encoding="protobuf",
                                                         schema_id=sid)

    def _block_encoder(self) -> tuple[BlockEncoder, ValueLayout, list[int]]:
        """The compiled encoder of the tick topics (telemetry/mcap_encode.py), in channel order:
        the signal topics, the pose, then a plug-in's signals; rebuilt when that topic appears."""
        from arm_testbed.telemetry.plugin_signals import SIGNALS_TOPIC

        optional = [spec for spec, _ in OPTIONAL_TOPICS if spec[0] in self._channels]
        topics = [*TICK_TOPICS, *(spec[0] for spec in optional),
                  *([SIGNALS_TOPIC] if self._signal_cols else [])]
        if self._encoder is None or self._encoder[2] != len(topics):
            fields = [f for _, _, f in SIGNAL_TOPICS]
            fields += [spec[2] for spec in optional]
            if self._signal_cols:
                fields.append(self._signal_fields)
            used = {col for fs in fields for _, col, _ in fs} | {"payload_pos", "link_quat"}
            layout = ValueLayout({k: v for k, v in self._shapes.items() if k in used})
            programs = [compile_topic(f, layout) for f in fields[:len(SIGNAL_TOPICS)]]
            programs.append(compile_pose(layout, WORLD_FRAME, PAYLOAD_FRAME))
            programs += [compile_topic(f, layout) for f in fields[len(SIGNAL_TOPICS):]]
            chans = [self._channels[t] for t in topics]
            self._encoder = (BlockEncoder(programs, chans), layout, len(topics), chans)
        return self._encoder[0], self._encoder[1], self._encoder[3]

    # -- events (rare messages) -------------------------------------------------------------------
    def mode_message(self, t: float, from_mode: int, to_mode: int) -> tuple[str, int, bytes]:
        m = MESSAGE_CLASSES[_MODE_SWITCH[0]](t=t, from_mode=from_mode, to_mode=to_mode)
        return MODE_TOPIC, int(log_time_ns(t)), m.SerializeToString()

    def scene_message(self, t: float, mode: int) -> tuple[str, int, bytes]:
        """/arm/scene at time t (s): the arm drawn in ``mode`` (telemetry/mcap_scene.py)."""
        ns = int(log_time_ns(t))
        return SCENE_TOPIC, ns, scene_update(self.geometry, ns, mode).SerializeToString()

    def log_message(self, t: float, text: str, level: int = Log.INFO) -> tuple[str, int, bytes]:
        ns = int(log_time_ns(t))
        m = Log(level=level, message=text, name="arm_testbed", file="", line=0)
        m.timestamp.FromNanoseconds(ns)
        return LOG_TOPIC, ns, m.SerializeToString()

    # -- blocks -------------------------------------------------------------------------------------
    def write(self, cols: dict[str, np.ndarray], a: int, b: int,
              events: list[tuple[str, int, bytes]] = ()) -> None:
        """Write ticks [a, b) of the columns and the given event messages as one chunk."""
        if self._closed:
            return
        n = max(b - a, 0)
        events = sorted(events, key=lambda e: e[1])
        if n == 0 and not events:
            return
        ns = log_time_ns(cols["t"][a:b]) if n else np.zeros(0, dtype=np.uint64)
        if not self._signal_cols and n:
            self._add_signal_channel(cols)
        encoder, layout, chans = self._block_encoder()
        if n:
            seq0 = np.array([self._seq.get(cid, 0) for cid in chans], dtype=np.int64)
            body, rec_len = encoder.encode(layout.matrix(cols, a, b), ns, seq0)
            for cid in chans:
                self._seq[cid] = self._seq.get(cid, 0) + n
        else:
            body, rec_len = b"", np.zeros((0, len(chans)), dtype=np.int64)
        # events go before the first tick at or after their log time
        ev_records = []
        for topic, t_ns, payload in events:
            cid = self._channels[topic]
            seq = self._seq.get(cid, 0)
            self._seq[cid] = seq + 1
            ev_records.append((int(np.searchsorted(ns, np.uint64(t_ns), side="left")), cid, t_ns,
                               _message_record(cid, seq, t_ns, payload)))
        self._emit(body, rec_len, ns, chans, ev_records)
        self.messages += n * len(chans) + len(ev_records)
        self.rows = max(self.rows, b)

    def _emit(self, body: bytes, rec_len: np.ndarray, ns: np.ndarray, chans: list[int],
              ev_records: list) -> None:
        n = len(ns)
        flat = rec_len.ravel()
        rec_start = np.concatenate(([0], np.cumsum(flat)))  # byte offsets in `body`
        tick_start = rec_start[:: len(chans)] if n else np.zeros(1, dtype=np.int64)
        inserted = np.zeros(n + 1, dtype=np.int64)
        for j, _, _, rec in ev_records:
            inserted[j] += len(rec)
        shift = np.cumsum(inserted)  # bytes of events before tick k (inclusive of slot k)
        pieces: list[bytes] = []
        ev_entries: dict[int, list[tuple[int, int]]] = {}
        pos, done = 0, 0
        for j, cid, t_ns, rec in ev_records:
            cut = int(tick_start[j]) if j < n else len(body)
            if cut > pos:
                pieces.append(body[pos:cut])
                done += cut - pos
                pos = cut
            ev_entries.setdefault(cid, []).append((t_ns, done))
            pieces.append(rec)
            done += len(rec)
        pieces.append(body[pos:])
        data = b"".join(pieces)
        offsets = (rec_start[:-1].reshape(n, len(chans)) + shift[:n, None]) if n else None
        # first appearance order of the channels, as mcap's ChunkBuilder would record it
        first: list[tuple[int, int]] = [(int(offsets[0, c]), cid) for c, cid in enumerate(chans)] if n else []
        first += [(entries[0][1], cid) for cid, entries in ev_entries.items()]
        order = [cid for _, cid in sorted(first)]
        times = [int(ns.min()) if n else None, int(ns.max()) if n else None]
        for _, _, t_ns, _ in ev_records:
            times[0] = t_ns if times[0] is None else min(times[0], t_ns)
            times[1] = t_ns if times[1] is None else max(times[1], t_ns)
        if self._bulk:
            self._emit_bulk(data, order, chans, offsets, ns, ev_entries, times)
        else:
            self._emit_slow(data)
        with uncompressed_if_no_gain(self._w, data):
            self._w.flush()

    def _emit_bulk(self, data, order, chans, offsets, ns, ev_entries, times) -> None:
        cb, stats = _writer_internals(self._w)
        assert cb.num_messages == 0
        base = cb.count
        cb.record_writer.write(data)
        count = 0
        for cid in order:
            if cid in ev_entries:
                entries = np.array(ev_entries[cid], dtype="<u8").reshape(-1, 2)
            else:
                c = chans.index(cid)
                entries = np.empty((len(ns), 2), dtype="<u8")
                entries[:, 0] = ns
                entries[:, 1] = offsets[:, c]
            entries[:, 1] += np.uint64(base)
            cb.message_indices[cid] = _PackedMessageIndex(cid, [], entries.tobytes())
            stats.channel_message_counts[cid] += len(entries)
            count += len(entries)
        cb.num_messages = count
        cb.message_start_time, cb.message_end_time = times
        if stats.message_count == 0:
            stats.message_start_time = times[0]
        else:
            stats.message_start_time = min(stats.message_start_time, times[0])
        stats.message_end_time = max(stats.message_end_time, times[1])
        stats.message_count += count

    def _emit_slow(self, data: bytes) -> None:
        pos = 0
        while pos < len(data):
            _, length, cid, seq, log_time, pub = struct.unpack_from("<BQHIQQ", data, pos)
            payload = data[pos + 31: pos + 9 + length]
            self._w.add_message(channel_id=cid, log_time=log_time, data=payload,
                                publish_time=pub, sequence=seq)
            pos += 9 + length

    def close(self, summary: dict | None = None, stop: dict | None = None,
              attachments: list[tuple[str, str, bytes]] = ()) -> None:
        """Finish the file (the ``attachments`` (name, media type, bytes), the summary metadata,
        indexes, footer). Idempotent. Without a summary (an aborted run) the file is complete as
        MCAP but ``replay`` reports it incomplete."""
        if self._closed:
            return
        self._closed = True
        try:
            for name, media, data in attachments:
                self._w.add_attachment(create_time=self._create_time_ns, log_time=0, name=name,
                                       media_type=media, data=data)
            if summary is not None:
                self._w.add_metadata(SUMMARY_METADATA, {
                    "summary": json.dumps(summary),
                    "stop": json.dumps(stop or {}),
                    "status": str(summary.get("status", "")),
                    "ticks": str(self.rows),
                    "messages": str(self.messages),
                })
            self._w.finish()
        finally:
            self._file.close()

    def flushed_size(self) -> int:
        """Bytes of the file that are a valid MCAP prefix now (header, attachments, every
        chunk written so far), pushed to the OS."""
        self._file.flush()
        return self._file.tell()

    def abandon(self, size: int) -> None:
        """After a failed write (full disk, file-size limit): stop writing and cut the file back
        to ``size`` bytes (a ``flushed_size()``), so what stays is a valid prefix for ``replay``
        with no torn chunk at its end. Never raises."""
        if self._closed:
            return
        self._closed = True
        try:
            self._file.close()  # its flush fails again; the descriptor is closed anyway
        except OSError:
            pass
        try:
            if os.path.getsize(self.path) > size:
                os.truncate(self.path, size)
        except OSError:
            pass


def _writer_internals(w: Writer):
    """mcap's Writer keeps the chunk in progress and the statistics in private attributes."""
    cb = getattr(w, "_Writer__chunk_builder", None)
    stats = getattr(w, "_Writer__statistics", None)
    if cb is None or stats is None:
        return None
    if not all(hasattr(cb, a) for a in ("record_writer", "message_indices", "num_messages", "count",
                                        "message_start_time", "message_end_time")):
        return None
    if not all(hasattr(stats, a) for a in ("message_count", "channel_message_counts",
                                           "message_start_time", "message_end_time")):
        return None
    return cb, stats
