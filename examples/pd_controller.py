"""A PD controller for the arm, written from the README alone: a plug-in for arm-testbed.

    arm-testbed run --controller examples/pd_controller.py:PD --controller-params examples/pd.toml
"""

import math


class PD:
    """u = −kp·x1 − kd·x2 + gravity compensation for the believed mode's payload (N·m)."""

    def __init__(self, kp: float = 8.0, kd: float = 6.0, period_s: float = 0.001,
                 payload_torque_Nm: list[float] | None = None) -> None:
        self.kp, self.kd = kp, kd  # N·m/rad, N·m·s/rad
        self.period_s = period_s  # control period (s), a multiple of the physics step
        self.mgl = payload_torque_Nm or []  # m_i g L per mode (N·m); empty: no compensation
        self.u = 0.0

    def reset(self, x0, mode: int) -> None:
        self.u = 0.0

    def step(self, t: float, x, mode: int) -> float:
        gravity = self.mgl[mode] * math.sin(x[0]) if self.mgl else 0.0
        self.u = -self.kp * x[0] - self.kd * x[1] + gravity
        return self.u

    def signals(self) -> dict[str, float]:
        return {"u_pd": self.u}
