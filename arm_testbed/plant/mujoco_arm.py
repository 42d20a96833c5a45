"""The single-link arm stepped in MuJoCo, with the payload switched per Markov mode.

One ``MjModel`` per mode is compiled from the MJCF at load time: the payload mass m_i, its
inertia and the link (rotor) inertia are set so that the total inertia about the axis is
exactly J_i and the gravity torque exactly m_i g L sin(x1); ``mj_setConst`` then recomputes
every derived quantity. A mode switch swaps the model stepped with the same ``MjData``, so the
state (qpos, qvel) does not jump. Saturation happens in the actuator (ctrlrange/forcerange ±ρ);
matched disturbances enter as applied generalised forces (``qfrc_applied``), never through the
motor.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from arm_testbed.errors import InputError
from arm_testbed.model.system import MJSystem
from arm_testbed.plant import actuation as actuation_stage
from arm_testbed.plant.mjcf import JOINT, LINK, MOTOR, PAYLOAD, _compile, check_mjcf, joint_sensors

if TYPE_CHECKING:
    from arm_testbed.model.scenario import Scenario

class MujocoArm:
    """MuJoCo plant for the arm. ``models[i]`` is the model of mode i (0-based)."""

    def __init__(self, model_path: Path, system: MJSystem, physics_dt_s: float,
                 actuation: actuation_stage.ActuationConfig = actuation_stage.IDEAL,
                 joint_range_rad: tuple[float, float] | None = None) -> None:
        """``actuation``: the scenario's ``[actuation]`` (motor lag and Coulomb friction are set
        on the per-mode models; its computation delay is the episode's). ``joint_range_rad``:
        the ``[limits]`` range (rad), set as ``jnt_limited``/``jnt_range`` on every mode's
        model so MuJoCo's limit constraint acts; None leaves the MJCF's joint as it is."""
        self.joint_range_rad = joint_range_rad
        if system.arm is None:
            raise InputError(system.source, None, "the MuJoCo backend needs an arm mode table")
        check_mjcf(model_path)
        self.actuation = actuation
        base = _compile_with_motor_lag(model_path, actuation.time_constant_s)
        self.joint_id = base.joint(JOINT).id
        self.payload_id = base.body(PAYLOAD).id
        self.link_id = base.body(LINK).id
        self.motor_id = base.actuator(MOTOR).id
        self.payload_geom = _first_geom(base, self.payload_id)
        arm = system.arm
        self.system = system
        self.rho = system.torque_limit
        self.dt = physics_dt_s
        self.L = arm.payload_distance_m
        self.models = [self._mode_model(base, i) for i in range(system.s)]
        self.data = mujoco.MjData(self.models[0])
        self.mode = 0

    def _mode_model(self, base: mujoco.MjModel, i: int) -> mujoco.MjModel:
        arm = self.system.arm
        assert arm is not None
        m = copy.deepcopy(base)
        J, mass = arm.inertia_kgm2[i], arm.payload_mass_kg[i]
        L, r = arm.payload_distance_m, arm.payload_radius_m
        # the payload sphere's radius scales with its mass (heavier looks bigger)
        radius = r * (mass / max(arm.payload_mass_kg)) ** (1.0 / 3.0)
        i_payload = 0.4 * mass * radius**2  # solid sphere about its centre
        i_link = J - mass * L**2 - i_payload  # rotor + link, centre of mass on the axis
        if i_link <= 0:
            raise InputError(self.system.source, f"modes[{i}].inertia_kgm2",
                             f"J = {J} is too small for the payload (needs > {mass * L**2 + i_payload:g})")
        m.opt.timestep = self.dt
        m.opt.gravity[:] = (0.0, 0.0, -arm.gravity_m_s2)
        m.body_pos[self.payload_id] = (0.0, 0.0, -L)
        m.body_ipos[self.payload_id] = 0.0
        m.body_mass[self.payload_id] = mass
        m.body_inertia[self.payload_id] = i_payload
        m.body_ipos[self.link_id] = 0.0
        m.body_inertia[self.link_id] = i_link
        m.dof_damping[m.jnt_dofadr[self.joint_id]] = arm.damping_Nms_per_rad
        m.dof_armature[m.jnt_dofadr[self.joint_id]] = 0.0
        m.actuator_ctrllimited[self.motor_id] = 1
        m.actuator_forcelimited[self.motor_id] = 1
        m.actuator_ctrlrange[self.motor_id] = (-self.rho, self.rho)
        m.actuator_forcerange[self.motor_id] = (-self.rho, self.rho)
        m.actuator_gear[self.motor_id, 0] = 1.0
        if self.payload_geom >= 0:
            m.geom_size[self.payload_geom, 0] = radius
        # [actuation]: Coulomb friction as the joint's frictionloss (MuJoCo's friction constraint)
        m.dof_frictionloss[m.jnt_dofadr[self.joint_id]] = self.actuation.coulomb_friction_Nm
        scratch = mujoco.MjData(m)
        if self.joint_range_rad is not None:  # [limits]: MuJoCo's limit constraint
            m.jnt_limited[self.joint_id] = 1
            m.jnt_range[self.joint_id] = self.joint_range_rad
        mujoco.mj_setConst(m, scratch)  # derived quantities (subtree mass, invweight, ...)
        return m

    # -- state ---------------------------------------------------------------------------
    def reset(self, x0: np.ndarray, mode: int) -> None:
        mujoco.mj_resetData(self.models[mode], self.data)
        self.data.qpos[0] = x0[0]
        self.data.qvel[0] = x0[1]
        self.mode = mode
        mujoco.mj_forward(self.models[mode], self.data)

    @property
    def x(self) -> np.ndarray:
        return np.array([self.data.qpos[0], self.data.qvel[0]])

    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        """World position (3,) and quaternion wxyz (4,) of the link frame and payload centre."""
        mujoco.mj_kinematics(self.models[self.mode], self.data)
        return self.data.xpos[self.payload_id].copy(), self.data.xquat[self.link_id].copy()


def _compile_with_motor_lag(model_path: Path, time_constant_s: float) -> mujoco.MjModel:
    """The MJCF compiled as is (no lag), or with the motor's activation dynamics set to MuJoCo's
    first-order filter act' = (ctrl − act)/τ, force = act (``dyntype="filterexact"``: the same
    filter as ``filter``, integrated exactly over each step, so accurate for τ near the step).
    Changing dyntype adds an activation state (na = 1), hence done on the spec before compiling."""
    if time_constant_s <= 0:
        return _compile(model_path)
    spec = mujoco.MjSpec.from_file(str(model_path))
    motor = spec.actuator(MOTOR)
    motor.dyntype = mujoco.mjtDyn.mjDYN_FILTEREXACT
    motor.dynprm[0] = time_constant_s
    motor.actlimited = 0  # act follows the clamped ctrl, so it stays within ±ρ
    try:
        return spec.compile()
    except ValueError as exc:
        raise InputError(str(model_path), MOTOR, f"MJCF does not compile with a motor lag: "
                         f"{' '.join(str(exc).split())}") from None


def _first_geom(model: mujoco.MjModel, body: int) -> int:
    for g in range(model.ngeom):
        if model.geom_bodyid[g] == body:
            return g
    return -1


class ArmPhysics:
    """The arm as the episode kernel drives it: one ``MjModel`` per mode and one ``MjData``.

    Per control period [t_k, t_{k+1}) the motor command u_k is held, and so is the matched
    torque τ_k = d0(t_k) + f(x_k) + F(t_k) J_i (M_i N_i x_k)_2 applied through ``qfrc_applied``
    (the plant's disturbance inputs are sampled at the control rate, 1 kHz by default); MuJoCo
    takes ``steps_per_tick`` physics steps in C (``mj_step1``/``mj_step2`` then ``mj_step``, see
    arm_testbed/sim/kernel.py). Mode switches take effect at the first control tick at or after
    the switch time (the path itself is sampled exactly in continuous time). The compiled
    kernel reads and writes the data through the bindings' numpy views (:meth:`views`) and
    steps it through the model and data addresses (:meth:`addresses`).
    """

    def __init__(self, sc: Scenario, data: mujoco.MjData | None = None) -> None:
        assert sc.model_path is not None
        self.sc = sc
        self.arm = MujocoArm(sc.model_path, sc.system, sc.physics_dt_s, sc.actuation,
                             sc.limits.joint_range_rad)
        self.dt = sc.physics_dt_s
        self.data = data if data is not None else self.arm.data
        base = self.arm.models[0]
        self.sensor_adr = joint_sensors(base, self.arm.joint_id)

    def fresh_data(self) -> mujoco.MjData:
        """Another MjData for the same models (one per concurrently running episode)."""
        return mujoco.MjData(self.arm.models[0])

    def reset(self, x0: np.ndarray, mode: int, data: mujoco.MjData | None = None) -> None:
        """Start an episode at x0 in ``mode`` (0-based): MuJoCo's warnings counters are zeroed."""
        d = self.data if data is None else data
        m = self.arm.models[mode]
        mujoco.mj_resetData(m, d)
        d.qpos[0] = x0[0]
        d.qvel[0] = x0[1]
        mujoco.mj_forward(m, d)

    @property
    def x(self) -> np.ndarray:
        return np.array([self.data.qpos[0], self.data.qvel[0]])

    def addresses(self, data: mujoco.MjData | None = None) -> tuple[int, np.ndarray]:
        """(mjData*, per-mode mjModel* as int64 (s,)) for the compiled kernel."""
        d = self.data if data is None else data
        return d._address, np.array([m._address for m in self.arm.models], dtype=np.int64)

    @staticmethod
    def views(d: mujoco.MjData) -> tuple:
        """The MjData arrays the kernel reads and writes (views, not copies)."""
        return (d.qpos, d.qvel, d.ctrl, d.qfrc_applied, d.sensordata, d.xpos, d.xquat,
                d.actuator_force, d.warning.number)
