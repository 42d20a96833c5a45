"""The MJCF contract: the arm's file must compile and name the joint, bodies and motor the
plant drives. Checked when a scenario is read, before any plant is built."""

from __future__ import annotations

from pathlib import Path

import mujoco

from arm_testbed.errors import InputError

JOINT = "shoulder"
PAYLOAD = "payload"
LINK = "link"
MOTOR = "shoulder_motor"


def _compile(path: Path) -> mujoco.MjModel:
    try:
        return mujoco.MjModel.from_xml_path(str(path))
    except ValueError as exc:  # MuJoCo reports XML/compile errors as ValueError
        msg = " ".join(str(exc).split())
        raise InputError(str(path), None, f"MJCF does not compile: {msg}") from None


def _require(model: mujoco.MjModel, obj: mujoco.mjtObj, name: str, what: str, src: str) -> int:
    idx = mujoco.mj_name2id(model, obj, name)
    if idx < 0:
        raise InputError(src, name, f"MJCF has no {what} named {name!r}")
    return idx


def joint_sensors(model: mujoco.MjModel, joint: int) -> tuple[int, int]:
    """``sensordata`` addresses of the ``jointpos`` and ``jointvel`` sensors on ``joint``
    (-1 where the MJCF has none)."""
    found = {mujoco.mjtSensor.mjSENS_JOINTPOS: -1, mujoco.mjtSensor.mjSENS_JOINTVEL: -1}
    for s in range(model.nsensor):
        kind = mujoco.mjtSensor(model.sensor_type[s])
        if kind in found and model.sensor_objid[s] == joint and found[kind] < 0:
            found[kind] = int(model.sensor_adr[s])
    return found[mujoco.mjtSensor.mjSENS_JOINTPOS], found[mujoco.mjtSensor.mjSENS_JOINTVEL]


def check_mjcf(path: Path) -> None:
    """Raise InputError unless the MJCF compiles and has the joint, bodies, motor and joint
    sensors (``jointpos``, ``jointvel``) the testbed drives and reads."""
    model = _compile(path)
    src = str(path)
    joint = _require(model, mujoco.mjtObj.mjOBJ_JOINT, JOINT, "joint", src)
    _require(model, mujoco.mjtObj.mjOBJ_BODY, PAYLOAD, "body", src)
    _require(model, mujoco.mjtObj.mjOBJ_BODY, LINK, "body", src)
    motor = _require(model, mujoco.mjtObj.mjOBJ_ACTUATOR, MOTOR, "actuator", src)
    if model.jnt_type[joint] != mujoco.mjtJoint.mjJNT_HINGE or model.nv != 1:
        raise InputError(src, JOINT, "must be the model's only joint, a hinge")
    if model.actuator_trnid[motor, 0] != joint:
        raise InputError(src, MOTOR, f"must drive joint {JOINT!r}")
    pos, vel = joint_sensors(model, joint)
    for adr, what in ((pos, "jointpos"), (vel, "jointvel")):
        if adr < 0:
            raise InputError(src, "sensor", f"MJCF has no <{what}> sensor on joint {JOINT!r} "
                             "(the controller reads the sensors, never qpos/qvel)")
