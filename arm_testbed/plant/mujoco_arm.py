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
import math
from pathlib import Path
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from arm_testbed.errors import InputError
from arm_testbed.model import markov
from arm_testbed.model.system import MJSystem
from arm_testbed.plant import actuation as actuation_stage
from arm_testbed.plant.matched import MatchedInputs
from arm_testbed.plant.mjcf import JOINT, LINK, MOTOR, PAYLOAD, _compile, check_mjcf

if TYPE_CHECKING:
    from arm_testbed.model.scenario import Scenario

class MujocoArm:
    """MuJoCo plant for the arm. ``models[i]`` is the model of mode i (0-based)."""

    def __init__(self, model_path: Path, system: MJSystem, physics_dt_s: float,
                 actuation: actuation_stage.ActuationConfig = actuation_stage.IDEAL) -> None:
        """``actuation``: the scenario's ``[actuation]`` (motor lag and Coulomb friction are set
        on the per-mode models; its computation delay is the episode's)."""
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


#: MuJoCo warnings raised since the current episode began (MuJoCo reports them through one
#: process-wide callback; an episode checks this list once per control tick, at no cost).
_WARNINGS: list[str] = []


class ArmPhysics:
    """The arm driven over whole control periods, with the exogenous inputs of one episode.

    Per control period [t_k, t_{k+1}): the motor command u_k is held, and so is the matched
    torque τ_k = d0(t_k) + f(x_k) + F(t_k) J_i (M_i N_i x_k)_2 applied through ``qfrc_applied``
    (the plant's disturbance inputs are sampled at the control rate, 1 kHz by default); MuJoCo
    then takes ``steps_per_tick`` physics steps in C (``mj_step(..., nstep)``). Mode switches take
    effect at the first control tick at or after the switch time (the path itself is sampled
    exactly in continuous time). The exosystem ω is advanced exactly over each period.
    The per-tick arithmetic is :class:`~arm_testbed.plant.matched.MatchedInputs`, shared with the
    batched Monte Carlo path so that both give the same numbers.
    """

    def __init__(self, sc: Scenario) -> None:
        assert sc.model_path is not None
        self.sc = sc
        self.arm = MujocoArm(sc.model_path, sc.system, sc.physics_dt_s, sc.actuation)
        self.dt = sc.physics_dt_s
        self.steps_per_tick = 1

    def begin(self, path: markov.ModePath, nsteps: int, steps_per_tick: int) -> None:
        sc = self.sc
        self.steps_per_tick = steps_per_tick
        n_ticks = nsteps // steps_per_tick
        self.inputs = MatchedInputs(sc, self.dt * steps_per_tick, n_ticks)
        self.modes = self.inputs.tick_modes(path)
        self.k = 0
        self.mode_arr = self.modes[:1].copy()
        self.omega_arr = np.asarray(sc.system.omega0, dtype=float)[None, :].copy()
        mujoco.set_mju_user_warning(_WARNINGS.append)  # collect, instead of printing
        _WARNINGS.clear()
        self.arm.reset(sc.system.x0, int(self.modes[0]))

    @property
    def x(self) -> np.ndarray:
        return self.arm.x

    def observe(self) -> tuple[np.ndarray, np.ndarray, int, float, float]:
        """At t_k: x_k, ω(t_k), r_k, d0(t_k), f(x_k); also fixes this period's inputs."""
        d, k = self.arm.data, self.k
        self.mode_arr[0] = m = self.modes[k]
        x = np.array([[d.qpos[0], d.qvel[0]]])
        self._tick = self.inputs.tick(self.omega_arr, x, self.mode_arr, k)
        _, d0, f, _ = self._tick
        return x[0], self.omega_arr[0], int(m), float(d0[0]), float(f[0])

    def advance(self, u: float) -> float:
        """One control period with u held (after ``observe``); returns the applied torque (N·m)."""
        arm, d, k = self.arm, self.arm.data, self.k
        tau, _, _, omega_next = self._tick
        d.ctrl[0] = u
        d.qfrc_applied[0] = tau[0]
        mujoco.mj_step(arm.models[self.mode_arr[0]], d, self.steps_per_tick)
        self.omega_arr = omega_next
        self.k = k + 1
        arm.mode = int(self.modes[self.k])
        return float(d.actuator_force[0])

    def warning(self) -> str | None:
        """The first MuJoCo warning (bad qacc/qpos/qvel/ctrl, instability) since ``begin``."""
        return f"MuJoCo warning: {_WARNINGS[0]}" if _WARNINGS else None

    def exogenous_at(self, t: float, x: np.ndarray) -> tuple[float, float, float]:
        """(d1, d2, F) at t_k; on the arm d1 = sin(x1) is gravity's signal."""
        inp, k = self.inputs, self.k
        return math.sin(x[0]), float(inp.d2[k]), float(inp.F[k])

    def pose_at_tick(self) -> tuple[np.ndarray, np.ndarray]:
        return self.arm.pose()
