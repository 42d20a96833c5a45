"""Reading a run's MCAP log back into columns, tolerating truncation and corruption.

The summary section is read first (telemetry/mcap_summary.py: per chunk only its offset and
times), after both file CRCs are checked; chunks are then read by offset, their CRCs checked,
and decoded (telemetry/mcap_assemble.py: a compiled decoder for the writer's message layouts,
protobuf with the schemas stored in the file for anything else). Where the summary is missing
(a crashed run's ``.part`` file, a cut file) or a record is damaged, a non-seeking stream read
recovers the prefix: every complete, CRC-valid chunk up to the first damaged record.
"""

from __future__ import annotations

import os
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Chunk, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from arm_testbed.errors import InputError
from arm_testbed.telemetry.mcap_summary import read_indexed, read_summary
from arm_testbed.telemetry.mcap_topics import RUN_METADATA, SUMMARY_METADATA, TICK_TOPICS
from arm_testbed.telemetry.mcap_topics import meta_json as _json

__all__ = ["LogData", "LogStream", "check_complete", "read_log"]  # and Block (__getattr__)


def __getattr__(name: str):
    """``Block`` from telemetry/mcap_assemble.py, imported when asked for: the decoder (and
    numba with it) is imported only by what decodes chunks."""
    if name == "Block":
        from arm_testbed.telemetry.mcap_assemble import Block

        return Block
    raise AttributeError(name)

MAGIC = bytes((137, 77, 67, 65, 80, 48, 13, 10))


class _ReadExtent:
    """How much of a log was read (``messages``, ``ticks``, ``time_span_ns`` of the class that
    uses it), in seconds and in the words the one-line errors use."""

    messages: int
    time_span_ns: tuple[int, int] | None

    @property
    def time_span_s(self) -> tuple[float, float] | None:
        if self.time_span_ns is None:
            return None
        return self.time_span_ns[0] / 1e9, self.time_span_ns[1] / 1e9

    def how_much(self) -> str:
        span = self.time_span_s
        when = f"t = {span[0]:.3f} .. {span[1]:.3f} s" if span else "no messages"
        return f"{self.messages} messages, {self.ticks} control ticks, {when}"


@dataclass
class LogData(_ReadExtent):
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
    log_stride: int = 1  # control ticks per logged tick (telemetry/log_rate.py)
    log_rate_hz: float | None = None  # the rate the ticks were logged at (Hz)

    @property
    def ticks(self) -> int:
        return len(self.columns.get("t", ()))



#: Messages a stream (prefix-recovery) read decodes together.
STREAM_BATCH = 1 << 14


class LogStream(_ReadExtent):
    """A log read block by block in bounded memory: the header (record, run info, layout,
    geometry, the run's summary, attachments) when it is opened, then :meth:`blocks`, one
    :class:`Block` per chunk of the file; memory is one chunk's worth, whatever the log's length.

    The ``mcap`` library's indexed reader (summary, chunk indexes, both file CRCs streamed over
    the whole file first) is tried; where the summary is missing or anything is damaged, a
    non-seeking stream read recovers the prefix up to the first damaged record. After
    :meth:`blocks` is exhausted: ``messages``, ``ticks``, ``topic_counts``, ``time_span_ns``,
    ``complete`` and ``problems`` describe what was read. InputError (exit 2) when the file is
    missing or is not MCAP at all."""

    def __init__(self, path: str | Path) -> None:
        path = Path(path)
        if not path.exists():
            raise InputError(str(path), None, "file not found")
        if not path.is_file():
            raise InputError(str(path), None, "not a file")
        with open(path, "rb") as fh:
            head = fh.read(len(MAGIC))
        if head != MAGIC:
            raise InputError(str(path), None, "not an MCAP file (no MCAP magic at the start)")
        self.path = path
        self.problems: list[str] = []
        self.reader = "indexed"
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.attachments: dict[str, bytes] = {}
        self.expected_messages: int | None = None
        self.statistics = None  # the summary's Statistics record (indexed read only)
        self.data_crc_checked = False  # the data section's CRC was present and matched
        self._chunk_offsets = np.zeros(0, dtype=np.int64)
        try:
            self._open_indexed()
        except Exception as exc:  # noqa: BLE001 - any damage: fall back to the prefix
            self.problems.append(f"no usable summary and index ({_describe(exc)})")
            self._open_stream()
        meta = self.metadata.get(RUN_METADATA, {})
        self.record: dict | None = _json(meta, "record", None)
        self.run_info: dict = _json(meta, "run", {})
        self.layout: dict = _json(meta, "layout", {})
        self.geometry: dict = _json(meta, "geometry", {})
        # the platform the log was written on (logs before it existed: {})
        self.platform: dict = _json(meta, "platform", None) or dict(
            (self.record or {}).get("platform") or {})
        summ = self.metadata.get(SUMMARY_METADATA)
        self.summary: dict | None = _json(summ, "summary", None) if summ is not None else None
        self.stop: dict = _json(summ, "stop", {}) if summ is not None else {}
        self.shapes = {k: tuple(v) for k, v in self.layout.get("columns", {}).items()}
        # the rate the ticks were logged at (telemetry/log_rate.py; logs before it: full rate)
        from arm_testbed.telemetry import log_rate

        dt = (self.record or {}).get("control_dt_s")
        try:
            dt = float(dt) if dt else float(meta.get("control_dt_s", "nan"))
        except ValueError:
            dt = float("nan")
        dt = dt if dt == dt and dt > 0 else None
        self.log_stride, self.log_rate_hz = log_rate.read(
            self.metadata.get(log_rate.LOG_RATE_METADATA), dt)
        self.messages = 0
        self.ticks = 0
        self.topic_counts: dict[str, int] = {ch.topic: 0 for ch in self.channels.values()}
        self.time_span_ns: tuple[int, int] | None = None
        self.scenes = 0
        self.switches = 0  # mode switches read
        self.compiled_chunks = 0  # chunks whose tick messages the compiled decoder read
        self._done = False

    # -- opening ---------------------------------------------------------------------------------
    def _open_indexed(self) -> None:
        """The summary section, read keeping per chunk only its offset and times
        (telemetry/mcap_summary.py), then the metadata and attachments through their indexes."""
        with open(self.path, "rb") as fh:
            data_crc = _check_file_crcs(fh)
            summary = read_summary(fh)
            if summary is None:
                raise ValueError("the file has no summary section")
            metadata = {m.name: dict(m.metadata)
                        for m in read_indexed(fh, summary.metadata_offsets, Metadata)}
            attachments = {a.name: bytes(a.data)
                           for a in read_indexed(fh, summary.attachment_offsets, Attachment)}
        self.schemas = dict(summary.schemas)
        self.channels = dict(summary.channels)
        if summary.statistics is not None:
            self.expected_messages = summary.statistics.message_count
        self.statistics = summary.statistics
        self.data_crc_checked = data_crc
        self._chunk_offsets = summary.chunk_offset
        self.metadata, self.attachments = metadata, attachments

    def _open_stream(self) -> None:
        """Prefix recovery, first pass: the records outside chunks (metadata, attachments)
        with the chunks skipped undecoded, so that the header is known before the first block."""
        self.reader = "stream"
        self.schemas, self.channels, self.metadata, self.attachments = {}, {}, {}, {}
        self.expected_messages = None
        with open(self.path, "rb") as fh:
            try:
                for rec in StreamReader(fh, skip_magic=False, emit_chunks=True,
                                        validate_crcs=False).records:
                    if isinstance(rec, Metadata):
                        self.metadata[rec.name] = dict(rec.metadata)
                    elif isinstance(rec, Attachment):
                        self.attachments[rec.name] = bytes(rec.data)
            except Exception:  # noqa: BLE001 - the second pass finds and reports the damage
                pass

    # -- reading ---------------------------------------------------------------------------------
    def blocks(self):
        """The log's blocks in order (a generator; once). Damage that even the stream read
        cannot step over is an InputError naming the file."""
        if self._done:
            return
        self._done = True
        from arm_testbed.telemetry.mcap_assemble import Assembler

        asm = Assembler(self)
        try:
            if self.reader == "indexed":
                try:
                    for data in self._indexed_chunks():
                        yield from asm.feed_chunk(data)
                except Exception as exc:  # noqa: BLE001 - a chunk unreadable after all
                    self.problems.append(f"no usable summary and index ({_describe(exc)})")
                    self.reader = "stream"
                    yield from self._stream_blocks(asm, skip=asm.raw_messages)
            else:
                yield from self._stream_blocks(asm, skip=0)
            asm.finish()
        except InputError:
            raise
        except Exception as exc:  # noqa: BLE001 - damage the prefix reader could not step over
            raise InputError(str(self.path), None, f"damaged beyond reading: {_describe(exc)}"
                             + (f" (after: {'; '.join(self.problems)})" if self.problems
                                else "")) from None

    def _indexed_chunks(self):
        """Each chunk's records, decompressed and CRC checked, in file order."""
        with open(self.path, "rb") as fh:
            for off in self._chunk_offsets.tolist():
                fh.seek(off + 1 + 8)
                yield _chunk_records(Chunk.read(ReadDataStream(fh)))

    def _stream_blocks(self, asm, skip: int):
        """Prefix recovery, second pass: every complete, CRC-valid record up to the first
        damaged one, in batches of STREAM_BATCH messages; the first ``skip`` messages (already
        read from the index) are passed over."""
        err = None
        footer = False
        batch: list[tuple[int, int, bytes]] = []
        seen = 0
        with open(self.path, "rb") as fh:
            try:
                for rec in StreamReader(fh, skip_magic=False, validate_crcs=True).records:
                    if isinstance(rec, Schema):
                        asm.add_schema(rec)
                    elif isinstance(rec, Channel):
                        asm.add_channel(rec)
                    elif isinstance(rec, Message):
                        if rec.channel_id not in self.channels:
                            raise ValueError(f"message on unknown channel {rec.channel_id}")
                        seen += 1
                        if seen <= skip:
                            continue
                        batch.append((rec.channel_id, rec.log_time, rec.data))
                        if len(batch) >= STREAM_BATCH:
                            yield from asm.feed(batch)
                            batch = []
                    elif isinstance(rec, Metadata):
                        self.metadata.setdefault(rec.name, dict(rec.metadata))
                    elif isinstance(rec, Footer):
                        footer = True
            except EndOfFile:
                err = f"the file ends inside a record at byte {self.path.stat().st_size} (truncated)"
            except Exception as exc:  # noqa: BLE001 - the damaged point ends the readable prefix
                err = (f"damaged record near byte {fh.tell()} of {self.path.stat().st_size} "
                       f"({_describe(exc)}); nothing after it is read")
        if batch:
            yield from asm.feed(batch)
        if not footer and err is None:
            err = "the file ends without a footer (run did not finish writing it)"
        if err:
            self.problems.append(err)

    # -- after reading ---------------------------------------------------------------------------
    @property
    def complete(self) -> bool:
        return not self.problems


    def stop_event(self) -> dict | None:
        """The run's stop (from its summary) as an event, or None."""
        if not self.stop.get("reason"):
            return None
        return {"t": float(self.stop["t"]), "kind": "stop", "reason": self.stop["reason"],
                "detail": self.stop.get("detail", "")}

    def has_tick_topics(self) -> bool:
        return any(ch.topic in TICK_TOPICS for ch in self.channels.values())


def read_log(path: str | Path) -> LogData:
    """Read a whole log into memory (columns of every tick: short logs, tests). Commands
    stream instead (:class:`LogStream`). InputError (exit 2) when the file is missing or is
    not MCAP at all."""
    log = LogStream(path)
    parts: list[dict[str, np.ndarray]] = []
    times: dict[str, list[np.ndarray]] = {t: [] for t in TICK_TOPICS}
    events: list[dict] = []
    logs: list[tuple[float, int, str]] = []
    for b in log.blocks():
        if b.ticks:
            parts.append(b.columns)
            for t in TICK_TOPICS:
                times[t].append(b.times[t])
        events += b.events
        logs += b.logs
    if (stop := log.stop_event()) is not None:
        events.append(stop)
    if parts:
        columns = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]
                   if all(k in p for p in parts)}
    else:
        from arm_testbed.telemetry.mcap_assemble import empty_columns

        columns = empty_columns(log.shapes)
    return LogData(
        path=log.path, columns=columns, events=events, logs=logs, record=log.record,
        run_info=log.run_info, layout=log.layout, geometry=log.geometry, summary=log.summary,
        stop=log.stop, attachments=log.attachments, messages=log.messages,
        topic_counts=log.topic_counts, time_span_ns=log.time_span_ns, complete=log.complete,
        problems=log.problems, reader=log.reader, scenes=log.scenes,
        log_times={t: (np.concatenate(v) if v else np.zeros(0, dtype=np.uint64))
                   for t, v in times.items()},
        log_stride=log.log_stride, log_rate_hz=log.log_rate_hz,
    )


def check_complete(path: str | Path) -> bool:
    """Whether a (possibly huge) log is whole: both file CRCs over every byte, read in 8 MB
    blocks, and the run's summary metadata in the summary section; O(1) memory, unlike
    :func:`read_log`, which holds every tick's columns."""
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as fh:
            _check_file_crcs(fh)
            summary = make_reader(fh).get_summary()
    except Exception:  # noqa: BLE001 - any damage or read error means "not complete"
        return False
    return summary is not None and any(
        m.name == SUMMARY_METADATA for m in summary.metadata_indexes)


def _check_file_crcs(fh) -> bool:
    """Check the data-section CRC (DataEnd) and the summary CRC (Footer) over the whole file, so
    that damage anywhere (message indexes included, which the indexed reader never reads) is
    found; chunk CRCs are checked as chunks are read. True when the data section has a CRC (a
    writer may leave it 0) and it matched."""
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
    return bool(data_crc)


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


def _chunk_records(chunk: Chunk) -> bytes:
    """A chunk's records: decompressed, length and CRC checked."""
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
    return data


def _describe(exc: Exception) -> str:
    text = " ".join(str(exc).split())
    if len(text) > 160:
        text = text[:157] + "..."
    name = type(exc).__name__
    return f"{name}: {text}" if text else name
