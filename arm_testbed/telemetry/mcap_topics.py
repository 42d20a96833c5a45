"""The layout of a run's MCAP log: its topics, the fields each carries and the column each field
holds, and the names of its metadata records (the table is in telemetry/mcap_log.py's
docstring). Data only, so that a reader that needs no encoder or decoder (``figures`` drawing
from the series a log carries, telemetry/figure_store.py) imports neither.
"""

from __future__ import annotations

import json

#: Metadata record names.
RUN_METADATA = "arm_testbed.run"
SUMMARY_METADATA = "arm_testbed.summary"

#: Per-tick signal topics: (topic, message, ((field, column, kind), ...)); kind is "double",
#: "fixed32" or "doubles" (a packed repeated double holding a vector column).
SIGNAL_TOPICS: tuple[tuple[str, str, tuple[tuple[str, str, str], ...]], ...] = (
    ("/arm/state", "ArmState", (
        ("t", "t", "double"), ("mode", "mode", "fixed32"), ("x", "x", "doubles"),
        ("z", "z", "doubles"))),
    ("/controller/inputs", "ControllerInputs", (
        ("sigma", "sigma", "fixed32"), ("y", "y", "doubles"))),
    ("/controller/observer", "Observer", (
        ("omega_hat", "omega_hat", "doubles"), ("d0_hat", "d0_hat", "double"),
        ("v", "v", "doubles"))),
    ("/controller/network", "Network", (
        ("nn", "nn", "double"), ("theta_norm", "theta_norm", "double"),
        ("theta", "theta", "doubles"))),
    ("/controller/command", "Command", (
        ("u", "u", "double"), ("sat_u", "sat_u", "double"), ("d3", "d3", "double"),
        ("u_sent", "u_applied_cmd", "double"))),
    ("/disturbance", "Disturbance", (
        ("omega", "omega", "doubles"), ("d0", "d0", "double"), ("d1", "d1", "double"),
        ("d2", "d2", "double"), ("F_t", "F", "double"), ("f_x", "f", "double"))),
)
#: The load torque's topic, in SIGNAL_TOPICS' form: written when the log's columns hold
#: ``d_load`` (a run that poses a load; the others' logs are as they were without it).
LOAD_TOPIC: tuple[str, str, tuple[tuple[str, str, str], ...]] = (
    "/disturbance/load", "DisturbanceLoad", (("d_load", "d_load", "double"),))
#: The reference's topic: written when the log's columns hold ``x_ref`` (a tracking run).
REF_TOPIC: tuple[str, str, tuple[tuple[str, str, str], ...]] = (
    "/reference", "Reference", (("x_ref", "x_ref", "doubles"),))
#: The optional tick topics, in channel order, and the column that poses each.
OPTIONAL_TOPICS = ((LOAD_TOPIC, "d_load"), (REF_TOPIC, "x_ref"))
POSE_TOPIC = "/arm/pose"  # foxglove.FrameTransform world -> payload
MODE_TOPIC = "/arm/mode"
SCENE_TOPIC = "/arm/scene"
LOG_TOPIC = "/run/log"

#: (topic, field) of every recorder column, for messages and ``replay --verify``.
COLUMN_FIELDS: dict[str, tuple[str, str]] = {
    col: (topic, fld) for topic, _, fields in SIGNAL_TOPICS for fld, col, _ in fields
}
COLUMN_FIELDS["payload_pos"] = (POSE_TOPIC, "translation")
COLUMN_FIELDS["link_quat"] = (POSE_TOPIC, "rotation")
COLUMN_FIELDS["d_load"] = (LOAD_TOPIC[0], "d_load")
COLUMN_FIELDS["x_ref"] = (REF_TOPIC[0], "x_ref")
TICK_TOPICS = tuple(t for t, _, _ in SIGNAL_TOPICS) + (POSE_TOPIC,)


def meta_json(meta: dict[str, str] | None, key: str, default):
    """A metadata record's JSON value (``default`` where it is missing or not JSON)."""
    if meta is None:
        return default
    try:
        return json.loads(meta[key])
    except (KeyError, ValueError, TypeError):
        return default
