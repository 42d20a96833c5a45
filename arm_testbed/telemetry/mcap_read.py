"""Reading a run's MCAP log back into columns, tolerating truncation and corruption.

The ``mcap`` library's indexed reader (summary, chunk and message indexes, chunk CRCs) is tried
first. Where the summary is missing (a crashed run's ``.part`` file, a cut file) or a record is
damaged, a non-seeking stream read recovers the prefix: every complete, CRC-valid chunk up to
the first damaged record. Messages are decoded with the protobuf schemas stored in the file
(``mcap_protobuf``'s decoder), independently of the writer's encoder.
"""

from __future__ import annotations

import json
import os
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Attachment, Channel, Chunk, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap_protobuf.decoder import DecoderFactory

from arm_testbed.errors import InputError
from arm_testbed.telemetry.mcap_log import (
    LOG_TOPIC,
    MODE_TOPIC,
    POSE_TOPIC,
    RUN_METADATA,
    SCENE_TOPIC,
    SIGNAL_TOPICS,
    SUMMARY_METADATA,
    TICK_TOPICS,
)

MAGIC = bytes((137, 77, 67, 65, 80, 48, 13, 10))


@dataclass
class LogData:
    """What could be read from a log. ``complete`` is False when anything is missing."""

    path: Path
    columns: dict[str, np.ndarray]
    events: list[dict]  # mode switches (and the stop, from the summary)
    logs: list[tuple[float, int, str]]  # /run/log: (t, level, text)
    record: dict | None  # the reproduction record (provenance.run_record)
    run_info: dict
    layout: dict
    geometry: dict
    summary: dict | None  # what the run printed (None: the run did not finish writing)
    stop: dict
    attachments: dict[str, bytes]
    messages: int  # messages read
    topic_counts: dict[str, int]
    time_span_ns: tuple[int, int] | None
    complete: bool
    problems: list[str] = field(default_factory=list)
    reader: str = "indexed"  # or "stream" (prefix recovery)
    scenes: int = 0
    log_times: dict[str, np.ndarray] = field(default_factory=dict)  # per tick topic

    @property
    def ticks(self) -> int:
        return len(self.columns.get("t", ()))

    @property
    def time_span_s(self) -> tuple[float, float] | None:
        if self.time_span_ns is None:
            return None
        return self.time_span_ns[0] / 1e9, self.time_span_ns[1] / 1e9

    def how_much(self) -> str:
        span = self.time_span_s
        when = f"t = {span[0]:.3f} .. {span[1]:.3f} s" if span else "no messages"
        return f"{self.messages} messages, {self.ticks} control ticks, {when}"


class _Raw:
    def __init__(self) -> None:
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.messages: list[tuple[int, int, bytes]] = []  # (channel id, log time, data)
        self.metadata: dict[str, dict[str, str]] = {}
        self.attachments: dict[str, bytes] = {}
        self.footer = False
        self.expected_messages: int | None = None


def read_log(path: str | Path) -> LogData:
    """Read a log. InputError (exit 2) when the file is missing or is not MCAP at all."""
    path = Path(path)
    if not path.exists():
        raise InputError(str(path), None, "file not found")
    if not path.is_file():
        raise InputError(str(path), None, "not a file")
    with open(path, "rb") as fh:
        head = fh.read(len(MAGIC))
    if head != MAGIC:
        raise InputError(str(path), None, "not an MCAP file (no MCAP magic at the start)")
    problems: list[str] = []
    reader = "indexed"
    try:
        raw = _read_indexed(path)
    except Exception as exc:  # noqa: BLE001 - any damage: fall back to the prefix
        problems.append(f"no usable summary and index ({_describe(exc)})")
        reader = "stream"
        raw, err = _read_stream(path)
        if err:
            problems.append(err)
    try:
        return _assemble(path, raw, problems, reader)
    except InputError:
        raise
    except Exception as exc:  # noqa: BLE001 - damage the prefix reader could not step over
        raise InputError(str(path), None, f"damaged beyond reading: {_describe(exc)}"
                         + (f" (after: {'; '.join(problems)})" if problems else "")) from None


def check_complete(path: str | Path) -> bool:
    """Whether a (possibly huge) log is whole: both file CRCs over every byte, read in 8 MB
    blocks, and the run's summary metadata in the summary section; O(1) memory, unlike
    :func:`read_log`, which holds every tick's columns."""
    from mcap.reader import make_reader

    from arm_testbed.telemetry.mcap_log import SUMMARY_METADATA

    try:
        with open(path, "rb") as fh:
            _check_file_crcs(fh)
            summary = make_reader(fh).get_summary()
    except Exception:  # noqa: BLE001 - any damage or read error means "not complete"
        return False
    return summary is not None and any(
        m.name == SUMMARY_METADATA for m in summary.metadata_indexes)


def _check_file_crcs(fh) -> None:
    """Check the data-section CRC (DataEnd) and the summary CRC (Footer) over the whole file, so
    that damage anywhere (message indexes included, which the indexed reader never reads) is
    found; chunk CRCs are checked as chunks are read."""
    size = fh.seek(0, os.SEEK_END)
    footer_size = 1 + 8 + 8 + 8 + 4
    if size < len(MAGIC) * 2 + footer_size:
        raise ValueError("too short for a complete MCAP file")
    fh.seek(size - len(MAGIC) - footer_size)
    footer = fh.read(footer_size)
    opcode, _, summary_start, summary_offset_start, summary_crc = struct.unpack("<BQQQI", footer)
    if opcode != Opcode.FOOTER:
        raise ValueError("no footer record at the end of the file")
    footer_pos = size - len(MAGIC) - footer_size
    data_end = (summary_start or footer_pos) - 13
    fh.seek(data_end)
    head = fh.read(13)
    if len(head) != 13 or head[0] != Opcode.DATA_END:
        raise ValueError("no DataEnd record before the summary")
    (data_crc,) = struct.unpack_from("<I", head, 9)
    if data_crc and _crc(fh, 0, data_end) != data_crc:
        raise ValueError("data section CRC mismatch: the file is damaged")
    if summary_crc and summary_start:
        if _crc(fh, summary_start, footer_pos + 1 + 8 + 8 + 8) != summary_crc:
            raise ValueError("summary CRC mismatch: the file is damaged")
    fh.seek(0)


def _crc(fh, start: int, stop: int) -> int:
    fh.seek(start)
    crc, left = 0, stop - start
    while left > 0:
        block = fh.read(min(left, 1 << 23))
        if not block:
            break
        crc = zlib.crc32(block, crc)
        left -= len(block)
    return crc


def _read_indexed(path: Path) -> _Raw:
    raw = _Raw()
    with open(path, "rb") as fh:
        _check_file_crcs(fh)
        r = SeekingReader(fh, validate_crcs=True)
        summary = r.get_summary()
        if summary is None:
            raise ValueError("the file has no summary section")
        raw.schemas = dict(summary.schemas)
        raw.channels = dict(summary.channels)
        if summary.statistics is not None:
            raw.expected_messages = summary.statistics.message_count
        for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            fh.seek(ci.chunk_start_offset + 1 + 8)
            chunk = Chunk.read(ReadDataStream(fh))
            raw.messages.extend(_chunk_messages(chunk))
        for m in r.iter_metadata():
            raw.metadata[m.name] = dict(m.metadata)
        for a in r.iter_attachments():
            raw.attachments[a.name] = bytes(a.data)
        raw.footer = True
    raw.messages.sort(key=lambda m: m[1])  # stable: file order within a time
    return raw


def _chunk_messages(chunk: Chunk) -> list[tuple[int, int, bytes]]:
    """The messages of one chunk (CRC checked), parsed with struct rather than record objects."""
    if chunk.compression == "lz4":
        import lz4.frame

        data = lz4.frame.decompress(chunk.data)
    elif chunk.compression == "zstd":
        import zstandard

        data = zstandard.decompress(chunk.data, max_output_size=chunk.uncompressed_size)
    elif chunk.compression == "":
        data = bytes(chunk.data)
    else:
        raise ValueError(f"unsupported chunk compression {chunk.compression!r}")
    if len(data) != chunk.uncompressed_size:
        raise ValueError("chunk decompresses to the wrong size")
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise ValueError("chunk CRC mismatch")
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


def _read_stream(path: Path) -> tuple[_Raw, str | None]:
    raw = _Raw()
    err = None
    with open(path, "rb") as fh:
        try:
            for rec in StreamReader(fh, skip_magic=False, validate_crcs=True).records:
                if isinstance(rec, Schema):
                    raw.schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    raw.channels[rec.id] = rec
                elif isinstance(rec, Message):
                    if rec.channel_id not in raw.channels:
                        raise ValueError(f"message on unknown channel {rec.channel_id}")
                    raw.messages.append((rec.channel_id, rec.log_time, rec.data))
                elif isinstance(rec, Metadata):
                    raw.metadata[rec.name] = dict(rec.metadata)
                elif isinstance(rec, Attachment):
                    raw.attachments[rec.name] = bytes(rec.data)
                elif isinstance(rec, Footer):
                    raw.footer = True
        except EndOfFile:
            err = f"the file ends inside a record at byte {path.stat().st_size} (truncated)"
        except Exception as exc:  # noqa: BLE001 - the damaged point ends the readable prefix
            err = (f"damaged record near byte {fh.tell()} of {path.stat().st_size} "
                   f"({_describe(exc)}); nothing after it is read")
    if not raw.footer and err is None:
        err = "the file ends without a footer (run did not finish writing it)"
    return raw, err


def _describe(exc: Exception) -> str:
    text = " ".join(str(exc).split())
    if len(text) > 160:
        text = text[:157] + "..."
    name = type(exc).__name__
    return f"{name}: {text}" if text else name


def _decoders(raw: _Raw) -> dict[int, object]:
    factory = DecoderFactory()
    out = {}
    for cid, ch in raw.channels.items():
        schema = raw.schemas.get(ch.schema_id)
        try:
            out[cid] = (factory.decoder_for(ch.message_encoding, schema) if schema is not None
                        else None)
        except Exception:  # noqa: BLE001 - a damaged schema: that channel cannot be decoded
            out[cid] = None
    return out


def _json(meta: dict[str, str], key: str, default):
    try:
        return json.loads(meta[key])
    except (KeyError, ValueError, TypeError):
        return default


def _assemble(path: Path, raw: _Raw, problems: list[str], reader: str) -> LogData:
    run_meta = raw.metadata.get(RUN_METADATA, {})
    record = _json(run_meta, "record", None)
    run_info = _json(run_meta, "run", {})
    layout = _json(run_meta, "layout", {})
    geometry = _json(run_meta, "geometry", {})
    summ_meta = raw.metadata.get(SUMMARY_METADATA)
    summary = _json(summ_meta, "summary", None) if summ_meta is not None else None
    stop = _json(summ_meta, "stop", {}) if summ_meta is not None else {}
    if record is None:
        problems.append(f"no reproduction record (metadata {RUN_METADATA!r})")
    if summ_meta is None:
        problems.append(f"no run summary (metadata {SUMMARY_METADATA!r}): the run did not end normally")
    if raw.expected_messages is not None and raw.expected_messages != len(raw.messages):
        problems.append(f"read {len(raw.messages)} messages, the summary says {raw.expected_messages}")

    decoders = _decoders(raw)
    by_topic: dict[str, list] = {}
    times: dict[str, list[int]] = {}
    undecodable = 0
    for cid, t_ns, data in raw.messages:
        topic = raw.channels[cid].topic
        dec = decoders.get(cid)
        if dec is None:
            undecodable += 1
            continue
        try:
            msg = dec(data)
        except Exception:  # noqa: BLE001
            undecodable += 1
            continue
        by_topic.setdefault(topic, []).append(msg)
        times.setdefault(topic, []).append(t_ns)
    if undecodable:
        problems.append(f"{undecodable} messages could not be decoded")

    shapes = {k: tuple(v) for k, v in layout.get("columns", {}).items()}
    counts = [len(by_topic.get(t, ())) for t in TICK_TOPICS]
    n = min(counts) if counts else 0
    if len(set(counts)) > 1:
        problems.append("tick topics have different message counts: "
                        + ", ".join(f"{t} {c}" for t, c in zip(TICK_TOPICS, counts, strict=True)))
    columns = _columns(by_topic, n, shapes)
    from arm_testbed.telemetry import plugin_signals  # a plug-in's signals() (issue 14)

    columns.update(plugin_signals.read_columns(by_topic.get(plugin_signals.SIGNALS_TOPIC, []),
                                               shapes, n))
    log_times = {t: np.asarray(times.get(t, [])[:n], dtype=np.uint64) for t in TICK_TOPICS}
    ref = log_times[TICK_TOPICS[0]]
    for t in TICK_TOPICS[1:]:
        if not np.array_equal(log_times[t], ref):
            problems.append(f"{t} log times differ from {TICK_TOPICS[0]}")
            break

    events = [{"t": float(m.t), "kind": "mode_switch", "from": int(m.from_mode), "to": int(m.to_mode)}
              for m in by_topic.get(MODE_TOPIC, []) if m.from_mode != 0]
    if stop.get("reason"):
        events.append({"t": float(stop["t"]), "kind": "stop", "reason": stop["reason"],
                       "detail": stop.get("detail", "")})
    logs = [(float(m.timestamp.ToNanoseconds()) / 1e9, int(m.level), m.message)
            for m in by_topic.get(LOG_TOPIC, [])]
    all_t = [m[1] for m in raw.messages]
    span = (min(all_t), max(all_t)) if all_t else None
    topic_counts = {raw.channels[c].topic: 0 for c in raw.channels}
    for cid, _, _ in raw.messages:
        topic_counts[raw.channels[cid].topic] += 1
    return LogData(
        path=path, columns=columns, events=events, logs=logs, record=record, run_info=run_info,
        layout=layout, geometry=geometry, summary=summary, stop=stop, attachments=raw.attachments,
        messages=len(raw.messages), topic_counts=topic_counts, time_span_ns=span,
        complete=not problems, problems=problems, reader=reader,
        scenes=len(by_topic.get(SCENE_TOPIC, [])), log_times=log_times,
    )


def _columns(by_topic: dict[str, list], n: int, shapes: dict[str, tuple]) -> dict[str, np.ndarray]:
    cols: dict[str, np.ndarray] = {}
    for topic, _, fields in SIGNAL_TOPICS:
        msgs = by_topic.get(topic, [])[:n]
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
    poses = by_topic.get(POSE_TOPIC, [])[:n]
    cols["payload_pos"] = np.array([(p.translation.x, p.translation.y, p.translation.z) for p in poses],
                                   dtype=np.float64).reshape(len(poses), 3)
    cols["link_quat"] = np.array([(p.rotation.w, p.rotation.x, p.rotation.y, p.rotation.z) for p in poses],
                                 dtype=np.float64).reshape(len(poses), 4)
    return cols
