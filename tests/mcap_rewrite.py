"""An MCAP copied record by record through mcap's Writer (LZ4 chunks, as logs were written before
zstd), with messages or metadata records changed on the way: the tests' way to make an altered,
an older or a moved log from a real one."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from arm_testbed.telemetry.mcap_log import MESSAGE_CLASSES


def rewrite(src: Path, dst: Path, alter=None, alter_meta=None) -> None:
    """Copy ``src`` to ``dst``, letting ``alter(topic, k, data)`` change message k of a topic and
    ``alter_meta(name, metadata)`` a metadata record (returning None leaves the record out)."""
    schemas, channels, seen = {}, {}, {}
    with open(src, "rb") as fh, open(dst, "wb") as out:
        w = Writer(out, compression=CompressionType.LZ4)
        w.start()
        for rec in StreamReader(fh).records:
            if isinstance(rec, Schema):
                schemas[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
            elif isinstance(rec, Channel):
                channels[rec.id] = (w.register_channel(rec.topic, rec.message_encoding,
                                                       schemas[rec.schema_id]), rec.topic)
            elif isinstance(rec, Message):
                cid, topic = channels[rec.channel_id]
                k = seen.get(topic, 0)
                seen[topic] = k + 1
                data = alter(topic, k, rec.data) if alter else rec.data
                w.add_message(cid, rec.log_time, data, rec.publish_time, rec.sequence)
            elif isinstance(rec, Metadata):
                meta = alter_meta(rec.name, dict(rec.metadata)) if alter_meta else rec.metadata
                if meta is not None:
                    w.add_metadata(rec.name, meta)
            elif isinstance(rec, Attachment):
                w.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)
        w.finish()


def command_one_ulp_up(at: int):
    """An ``alter`` for :func:`rewrite`: message ``at`` of /controller/command with its u one ulp
    larger (a valid log that its recorded inputs no longer produce)."""
    cls = MESSAGE_CLASSES["Command"]

    def alter(topic, k, data):
        if topic == "/controller/command" and k == at:
            m = cls.FromString(data)
            m.u = float(np.nextafter(m.u, np.inf))
            return m.SerializeToString()
        return data

    return alter
