"""A plug-in controller's ``signals()`` in the logs: the MCAP topic
``/controller/signals`` (one protobuf ``double`` field per key, message
``arm_testbed.ControllerSignals`` built for the run's keys, one message per control tick) and the
Rerun series ``signals/controller/<key>``. The recorder holds them as columns
``signals/<key>`` (the episode's Python-controller path, arm_testbed/sim/episode.py). Keys
that are not identifiers are written with their other characters replaced by ``_``."""

from __future__ import annotations

import re

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

SIGNALS_TOPIC = "/controller/signals"
SIGNALS_MESSAGE = "ControllerSignals"
PREFIX = "signals/"  # the episode's column names of a Python controller's signals()
RERUN_PATH = "signals/controller"


def signal_columns(columns) -> list[str]:
    """The ``signals/<key>`` column names, in the order the run recorded them."""
    return [c for c in columns if c.startswith(PREFIX)]


def field_name(column: str) -> str:
    """The protobuf field (and Rerun path component) of a signal column."""
    name = re.sub(r"[^A-Za-z0-9_]", "_", column[len(PREFIX):]) or "_"
    return name if not name[0].isdigit() else "_" + name


def message_class(columns: list[str]) -> type:
    """A protobuf class with one double field per signal column (field names = the keys)."""
    F = descriptor_pb2.FieldDescriptorProto
    fdp = descriptor_pb2.FileDescriptorProto(name="arm_testbed/controller_signals.proto",
                                             package="arm_testbed", syntax="proto3")
    msg = fdp.message_type.add(name=SIGNALS_MESSAGE)
    for number, col in enumerate(columns, start=1):
        msg.field.add(name=field_name(col), number=number, type=F.TYPE_DOUBLE,
                      label=F.LABEL_OPTIONAL)
    pool = descriptor_pool.DescriptorPool()
    pool.Add(fdp)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(f"arm_testbed.{SIGNALS_MESSAGE}"))


def topic_fields(columns: list[str]) -> tuple[tuple[str, str, str], ...]:
    """(field, column, kind) triples in mcap_log's SIGNAL_TOPICS form."""
    return tuple((field_name(c), c, "double") for c in columns)


def read_columns(messages: list, shapes: dict, n: int) -> dict[str, np.ndarray]:
    """The signal columns back from decoded ``/controller/signals`` messages (first n); the
    keys are the fields of the schema stored in the log (``shapes`` is not needed)."""
    msgs = messages[:n]
    if not msgs:
        return {}
    names = [f.name for f in msgs[0].DESCRIPTOR.fields]
    return {PREFIX + name: np.array([getattr(m, name) for m in msgs], dtype=np.float64)
            for name in names}
