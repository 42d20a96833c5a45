"""Linear active disturbance rejection control (Gao, "Scaling and bandwidth-parameterization
based controller tuning", ACC 2003) for the arm, a baseline plug-in.

The arm is written as a double integrator with a total disturbance φ (rad/s²):

    ẍ1 = φ + b0 u,   φ = −(D/J) x2 − (m g L/J) sin x1 + (d0 + f + ΔA x)/J + (1/J − b0) u

A third-order extended state observer (ESO) on the measured angle y = x1 estimates
z ≈ [x1, x2, φ]:

    ż = A z + B b0 u_o + L_o (y − z1),   L_o = [3 ω_o, 3 ω_o², ω_o³]   (observer poles at −ω_o)

discretised exactly for the period (zero-order hold of u_o and y), and the control law cancels
φ̂ and closes a PD loop with both poles at −ω_c:

    u = (ω_c² (0 − z1) − 2 ω_c z2 − z3) / b0

b0 = 1/J: with ``use_mode`` the believed mode's inertia J_i, otherwise one nominal inertia (the
mode is not used at all). The ESO is fed u_o = sat(u) with the actuator limit it is told
(``torque_limit_Nm``), so φ̂ does not absorb the saturation (the usual anti-windup for ADRC).
Parameters are in controllers/adrc*.toml; their tuning is measured in controllers/README.md.
"""

from __future__ import annotations

import numpy as np

from arm_testbed.control.feedforward import reference_of
from arm_testbed.model.discretize import zoh
from arm_testbed.model.portable_linalg import matmul


class LinearADRC:
    """Linear ADRC with a third-order ESO (Gao 2003). Units: ω_o, ω_c in rad/s, inertias in
    kg·m², torques in N·m, period in s."""

    def __init__(self, omega_o: float, omega_c: float, inertia_kgm2: list[float],
                 nominal_inertia_kgm2: float | None = None, use_mode: bool = True,
                 torque_limit_Nm: float | None = None, period_s: float = 0.001) -> None:
        if omega_o <= 0 or omega_c <= 0:
            raise ValueError("omega_o and omega_c must be positive (rad/s)")
        J = np.asarray(inertia_kgm2, dtype=float)
        if J.ndim != 1 or J.size == 0 or np.any(J <= 0):
            raise ValueError("inertia_kgm2 must list one positive inertia per mode")
        if not use_mode and nominal_inertia_kgm2 is None:
            raise ValueError("without use_mode, give nominal_inertia_kgm2")
        self.period_s = float(period_s)
        self.omega_o, self.omega_c = float(omega_o), float(omega_c)
        self.use_mode = bool(use_mode)
        self.b0_modes = 1.0 / J
        self.b0_nominal = 1.0 / float(nominal_inertia_kgm2) if nominal_inertia_kgm2 else None
        self.limit = float(torque_limit_Nm) if torque_limit_Nm else np.inf
        wo = self.omega_o
        A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
        Lo = np.array([3 * wo, 3 * wo**2, wo**3])
        C = np.array([1.0, 0.0, 0.0])
        # ż = (A − L_o C) z + [B, L_o] [b0 u_o; y]: exact for the inputs held over one period
        self.phi, gam = zoh(A - np.outer(Lo, C), np.column_stack(([0.0, 1.0, 0.0], Lo)),
                            self.period_s)
        self.gam_u, self.gam_y = gam[:, 0], gam[:, 1]
        self.z = np.zeros(3)
        self.u = 0.0
        self.b0 = self.b0_modes[0]

    def _b0(self, mode: int) -> float:
        return float(self.b0_modes[mode]) if self.use_mode else float(self.b0_nominal)

    def reset(self, x0: np.ndarray, mode: int) -> None:
        self.z = np.array([float(x0[0]), 0.0, 0.0])  # the angle is measured; rate, φ unknown
        self.u = 0.0
        self.b0 = self._b0(mode)

    def step(self, t: float, x: np.ndarray, mode: int, ref=None) -> float:
        """Tracking ``ref`` = (r, ṙ, r̈) (None or zeros: regulation to 0): the PD loop on the
        errors r − z1, z2 − ṙ, and r̈ added to the virtual input (Gao's tracking form)."""
        b0 = self._b0(mode)
        r, rd, rdd = reference_of(ref)
        self.b0 = b0
        y = float(x[0])
        # the ESO's estimate at t_k is z_k (predicted from t_{k-1}); correct with y_k by
        # stepping after computing u (a "predictor" ESO, one period of delay in φ̂)
        wc = self.omega_c
        z1, z2, z3 = self.z
        a = wc * wc * (r - z1) - 2.0 * wc * (z2 - rd) - z3
        u = (a + rdd if rdd else a) / b0
        u_o = min(max(u, -self.limit), self.limit)
        self.z = matmul(self.phi, self.z) + self.gam_u * (b0 * u_o) + self.gam_y * y
        self.u = u
        return u

    def signals(self) -> dict[str, float]:
        """ESO estimates: angle z1 (rad), rate z2 (rad/s), total disturbance z3 (rad/s²),
        and z3/b0 (N·m, the disturbance as a torque)."""
        z1, z2, z3 = self.z
        return {"eso_x1": float(z1), "eso_x2": float(z2), "eso_phi": float(z3),
                "eso_phi_Nm": float(z3 / self.b0)}
