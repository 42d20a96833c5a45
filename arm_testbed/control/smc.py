"""Sliding-mode control with a boundary layer (Slotine & Li, Applied Nonlinear Control, 1991,
ch. 7) for the arm, a baseline plug-in.

Sliding variable s = x2 + λ x1 (s = 0: x1 decays as e^{−λ t}). From the nominal model
J ẍ1 = −D x2 − m g L sin x1 + u + d, the equivalent control and the switching term give

    u = D x2 + m g L sin x1 − J λ x2 − k sat(s / φ)

with sat the unit saturation: inside the boundary layer |s| < φ the law is linear (no
chattering), outside it pushes s towards the layer with k (N·m) > the bound of the unmodelled
torque |d| (d0 + f + ΔA x). J, m g L are the believed mode's with ``use_mode``, otherwise one
nominal value. Parameters: controllers/smc*.toml; tuning measured in controllers/README.md.
"""

from __future__ import annotations

import math

from arm_testbed.control.feedforward import reference_of


class BoundaryLayerSMC:
    """Units: λ in 1/s, k in N·m, φ in rad/s, inertias in kg·m², torques in N·m, period in s."""

    def __init__(self, lambda_per_s: float, gain_Nm: float, boundary_layer: float,
                 inertia_kgm2: list[float], gravity_torque_Nm: list[float],
                 damping_Nms_per_rad: float, use_mode: bool = True,
                 nominal_inertia_kgm2: float | None = None,
                 nominal_gravity_torque_Nm: float | None = None, period_s: float = 0.001) -> None:
        if lambda_per_s <= 0 or gain_Nm < 0 or boundary_layer <= 0:
            raise ValueError("need lambda_per_s > 0, gain_Nm >= 0, boundary_layer > 0")
        if len(inertia_kgm2) != len(gravity_torque_Nm) or not inertia_kgm2:
            raise ValueError("inertia_kgm2 and gravity_torque_Nm need one value per mode")
        if not use_mode and (nominal_inertia_kgm2 is None or nominal_gravity_torque_Nm is None):
            raise ValueError("without use_mode, give nominal_inertia_kgm2 and "
                             "nominal_gravity_torque_Nm")
        self.period_s = float(period_s)
        self.lam, self.k, self.phi = float(lambda_per_s), float(gain_Nm), float(boundary_layer)
        self.J = [float(v) for v in inertia_kgm2]
        self.mgl = [float(v) for v in gravity_torque_Nm]
        self.D = float(damping_Nms_per_rad)
        self.use_mode = bool(use_mode)
        self.J_nom = nominal_inertia_kgm2
        self.mgl_nom = nominal_gravity_torque_Nm
        self.s = 0.0
        self.u = 0.0

    def reset(self, x0, mode: int) -> None:
        self.s = 0.0
        self.u = 0.0

    def step(self, t: float, x, mode: int, ref=None) -> float:
        """Tracking ``ref`` = (r, ṙ, r̈) (None or zeros: regulation): the sliding variable of
        the error, s = (x2 − ṙ) + λ (x1 − r), and the model's r̈ in the equivalent control."""
        J, mgl = (self.J[mode], self.mgl[mode]) if self.use_mode else (self.J_nom, self.mgl_nom)
        x1, x2 = float(x[0]), float(x[1])
        r, rd, rdd = reference_of(ref)
        e1, e2 = x1 - r, x2 - rd
        s = e2 + self.lam * e1
        switching = min(max(s / self.phi, -1.0), 1.0)
        self.s = s
        self.u = self.D * x2 + mgl * math.sin(x1) - J * self.lam * e2 - self.k * switching
        if rdd:
            self.u += J * rdd
        return self.u

    def signals(self) -> dict[str, float]:
        """The sliding variable s = x2 + λ x1 (rad/s)."""
        return {"s": self.s}
