"""E arms stepped in lockstep by ``mujoco.rollout`` (its C++ thread pool), one call per tick.

Each episode has its own mode, hence its own compiled per-mode ``MjModel`` (the same models as
the single-episode plant); the motor command and the matched torque are held over the control
period through rollout's control spec (ctrl + qfrc_applied), exactly as the single-episode
plant does with ``mj_step(model, data, nstep)``.
"""

from __future__ import annotations

import mujoco
import numpy as np
from mujoco import rollout

from arm_testbed.model.scenario import Scenario
from arm_testbed.plant.mujoco_arm import MujocoArm

STATE_SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS
CONTROL_SPEC = mujoco.mjtState.mjSTATE_CTRL | mujoco.mjtState.mjSTATE_QFRC_APPLIED


class BatchArm:
    def __init__(self, sc: Scenario, E: int, steps_per_tick: int, nthread: int,
                 x0: np.ndarray | None = None) -> None:
        """``x0`` (E, 2): per-episode initial states (default: the scenario's for all)."""
        assert sc.model_path is not None
        self.arm = MujocoArm(sc.model_path, sc.system, sc.physics_dt_s, sc.actuation)
        m0 = self.arm.models[0]
        self.nstate = mujoco.mj_stateSize(m0, STATE_SPEC)
        self.ncontrol = mujoco.mj_stateSize(m0, CONTROL_SPEC)
        assert self.ncontrol == 2  # one motor, one dof
        self.E, self.spt = E, steps_per_tick
        self.pool = rollout.Rollout(nthread=nthread)
        self.datas = [mujoco.MjData(m0) for _ in range(max(1, nthread))]
        x0 = np.tile(sc.system.x0, (E, 1)) if x0 is None else np.asarray(x0, dtype=float)
        d = mujoco.MjData(m0)
        self.state = np.empty((E, self.nstate))
        for e in range(E):
            d.qpos[0], d.qvel[0] = x0[e]
            mujoco.mj_getState(m0, d, self.state[e], STATE_SPEC)
        self.initial_state = self.state.copy()
        self.control = np.zeros((E, steps_per_tick, self.ncontrol))
        self.out = np.zeros((E, steps_per_tick, self.nstate))
        self.dt = sc.physics_dt_s
        self.k = 0
        self.chunk = max(1, -(-E // max(1, nthread)))  # one contiguous chunk per thread
        self.modes = np.zeros(E, dtype=np.int64)
        self.models = [self.arm.models[0]] * E

    @property
    def x(self) -> np.ndarray:
        """(E, 2): x1 = qpos, x2 = qvel (state layout: time, qpos, qvel, ...)."""
        return self.state[:, 1:3].copy()

    def advance(self, u: np.ndarray, tau: np.ndarray, modes: np.ndarray) -> None:
        self.control[:, :, 0] = u[:, None]
        self.control[:, :, 1] = tau[:, None]
        for e in np.flatnonzero(modes != self.modes):  # a switch swaps that episode's model
            self.models[e] = self.arm.models[modes[e]]
        self.modes[:] = modes
        self.pool.rollout(self.models, self.datas, self.state, self.control,
                          control_spec=CONTROL_SPEC, skip_checks=True, nstep=self.spt,
                          state=self.out, chunk_size=self.chunk)
        self.state = self.out[:, -1, :].copy()
        self.k += 1

    def park(self, mask: np.ndarray) -> None:
        """Hold finished episodes at a finite state so they cannot disturb the batch."""
        if mask.any():
            self.state[mask] = self.initial_state[mask]
            self.state[mask, 0] = self.k * self.spt * self.dt

    def close(self) -> None:
        self.pool.close()
