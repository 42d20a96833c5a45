"""The /arm/scene message of the run's MCAP log (``foxglove.SceneUpdate``): how the arm is drawn
in Foxglove/Lichtblick at t = 0 and at each mode switch. Drawing sizes, not physics."""

from __future__ import annotations

import numpy as np
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

WORLD_FRAME, PAYLOAD_FRAME = "world", "payload"
#: Drawing sizes of the pivot in /arm/scene (not physics): the axle's radius (Rerun's pivot point
#: has the same), half its length along the hinge axis, its colour (MuJoCo's "base" material).
PIVOT_RADIUS_M, PIVOT_AXLE_LENGTH_M = 0.016, 0.03
PIVOT_COLOUR = (0.3, 0.3, 0.35, 1.0)


def payload_radii(geometry: dict) -> list[float]:
    return [float(r) for r in geometry.get("payload_radius_m", [])] or [0.05]


def scene_update(geometry: dict, ns: int, mode: int) -> SceneUpdate:
    """The /arm/scene message at log time ``ns``: the link and payload (its size shows the
    mode, its colour Rerun's mode colour) in the payload frame, the pivot's axle in the world
    frame."""
    radii = payload_radii(geometry)
    r = radii[min(max(mode, 1), len(radii)) - 1]
    L = float(geometry.get("link_length_m", 0.0))
    colour = _mode_colour(mode)
    msg = SceneUpdate()
    e = msg.entities.add(id="arm", frame_id=PAYLOAD_FRAME, frame_locked=True)
    e.timestamp.FromNanoseconds(ns)
    e.lifetime.FromNanoseconds(0)  # until replaced
    s = e.spheres.add()
    s.pose.position.x = s.pose.position.y = s.pose.position.z = 0.0
    s.pose.orientation.w = 1.0
    s.size.x = s.size.y = s.size.z = 2.0 * r
    s.color.r, s.color.g, s.color.b, s.color.a = colour
    if L > 0:  # the link, from the payload centre up to the axis (+z in the payload frame)
        c = e.cylinders.add()
        c.pose.position.z = L / 2
        c.pose.orientation.w = 1.0
        c.size.x = c.size.y = 2.0 * float(geometry.get("link_radius_m", 0.012))
        c.size.z = L
        c.bottom_scale = c.top_scale = 1.0
        c.color.r, c.color.g, c.color.b, c.color.a = (0.75, 0.75, 0.8, 1.0)
    e.metadata.add(key="mode", value=str(mode))
    e.metadata.add(key="payload_radius_m", value=repr(r))
    # the pivot: the hinge axle (MuJoCo's y axis) at the world origin, which the link turns about
    p = msg.entities.add(id="pivot", frame_id=WORLD_FRAME, frame_locked=True)
    p.timestamp.FromNanoseconds(ns)
    p.lifetime.FromNanoseconds(0)
    a = p.cylinders.add()
    a.pose.orientation.x = a.pose.orientation.w = np.sqrt(0.5)  # +z -> -y: along the hinge
    rp = float(geometry.get("pivot_radius_m", PIVOT_RADIUS_M))
    a.size.x = a.size.y = 2.0 * rp
    a.size.z = 2.0 * PIVOT_AXLE_LENGTH_M
    a.bottom_scale = a.top_scale = 1.0
    a.color.r, a.color.g, a.color.b, a.color.a = PIVOT_COLOUR
    return msg


def _mode_colour(mode: int) -> tuple[float, float, float, float]:
    from arm_testbed.telemetry.rerun_log import mode_colour

    return (*(c / 255.0 for c in mode_colour(mode)), 1.0)
