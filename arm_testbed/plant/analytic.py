"""Analytic right-hand sides of the plant, used to cross-check MuJoCo and by the ODE backend.

Generic MJS form, eq. (1) with ΔA = M_i F(t) N_i (eq. 6), F(t) = F·I scalar-signal times identity:

    ẋ = (A_i + ΔA_i) x + B_i [sat(u) + d0 + f(x)] + E_i d1

and the arm's physical form, eq. (51):

    J_i ẍ1 = −D ẋ1 − m_i g L sin(x1) + sat(u) + d0 + f(x) + J_i (ΔA_i x)_2

On the arm only the acceleration row of ΔA_i x is physical (a torque cannot change dx1/dt = x2);
``realizable_rows`` masks the other rows (docs/paper.md §4: design with the full M_i, simulate what
is real).
"""

from __future__ import annotations

import math

import numpy as np

from arm_testbed.model.portable_linalg import matmul
from arm_testbed.model.system import MJSystem


def realizable_rows(system: MJSystem) -> np.ndarray:
    """Rows of ΔA x that the plant realises: on the arm, rows where B is non-zero."""
    if system.arm is None:
        return np.ones(system.n, dtype=bool)
    return system.modes[0].B[:, 0] != 0


def uncertainty_torque_gain(system: MJSystem) -> np.ndarray:
    """h_i (s, n) with the arm's uncertainty torque J_i (ΔA_i x)_2 = F(t) · h_i · x (N·m)."""
    assert system.arm is not None
    rows = []
    for i, m in enumerate(system.modes):
        MN = matmul(m.M, m.N)
        rows.append(system.arm.inertia_kgm2[i] * MN[1])
    return np.stack(rows)


def mjs_xdot(
    system: MJSystem, mode: int, x: np.ndarray, omega: np.ndarray, applied_u: float,
    F: float, d1: float, f: float,
) -> np.ndarray:
    """ẋ of eq. (1) with the unrealizable rows of ΔA x removed (see module doc)."""
    m = system.modes[mode]
    dA = F * matmul(m.M, m.N)
    dA[~realizable_rows(system)] = 0.0
    d0 = float(matmul(m.V, omega)[0])
    return matmul(m.A, x) + matmul(dA, x) + m.B[:, 0] * (applied_u + d0 + f) + m.E[:, 0] * d1


def arm_acceleration(
    system: MJSystem, mode: int, x: np.ndarray, applied_u: float, d0: float, f: float, F: float
) -> float:
    """ẍ1 of eq. (51) in physical units (rad/s²)."""
    arm = system.arm
    assert arm is not None
    J, m = arm.inertia_kgm2[mode], arm.payload_mass_kg[mode]
    mode_m = system.modes[mode]
    dA_row2 = F * float(matmul(matmul(mode_m.M, mode_m.N), x)[1])
    torque = (
        -arm.damping_Nms_per_rad * x[1]
        - m * arm.gravity_m_s2 * arm.payload_distance_m * math.sin(x[0])
        + applied_u + d0 + f + J * dA_row2
    )
    return float(torque / J)
