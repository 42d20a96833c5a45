"""PID on the joint angle with back-calculation anti-windup and optional gravity feed-forward
(Åström & Hägglund, Advanced PID Control, 2006, §3.5), a baseline plug-in.

With the error e = 0 − x1 (the set point is the origin) and the measured rate as the derivative
(no derivative kick, no filter needed: x2 is measured),

    v = k_p e + I − k_d x2 + g_ff,   İ = k_i e + (sat_ρ(v) − v) / T_t,

where g_ff = m_σ g L sin x1 (the believed mode's payload, from the mode table in models/) when
``gravity_feedforward`` is on, else 0. The command returned is v; the actuator saturates it at ρ
(as for the other baselines), and ρ (``torque_limit_Nm``, default the mode table's) is what the
back-calculation assumes. While the actuator saturates, (u − v)/T_t bleeds the
integrator back towards the value that keeps v at the limit (back-calculation); T_t defaults to
√(T_i T_d) = √(k_d / k_i) (Åström & Hägglund's rule). The integrator is stepped forward (Euler)
over the period after the command is computed. Parameters: controllers/pid.toml; tuning measured
in controllers/README.md.
"""

from __future__ import annotations

import math

from arm_testbed.control.feedforward import reference_of
from arm_testbed.control.lqr import load_model


class AntiWindupPID:
    """Units: k_p in N·m/rad, k_i in N·m/(rad·s), k_d in N·m·s/rad, T_t and period in s,
    torques in N·m."""

    def __init__(self, kp: float, ki: float, kd: float, tracking_time_s: float | None = None,
                 gravity_feedforward: bool = True, model: str = "models/single_link_arm.toml",
                 torque_limit_Nm: float | None = None, period_s: float = 0.001) -> None:
        for name, v in (("kp", kp), ("ki", ki), ("kd", kd)):
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a non-negative number")
        if tracking_time_s is None:
            tracking_time_s = math.sqrt(kd / ki) if ki > 0 and kd > 0 else 1.0
        if not (math.isfinite(tracking_time_s) and tracking_time_s > 0):
            raise ValueError("tracking_time_s must be positive (s)")
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError("period_s must be positive (s)")
        system = load_model(model)
        arm = system.arm
        if arm is None:
            raise ValueError(f"{model} is not an arm mode table (no [arm])")
        self.mgl = [m * arm.gravity_m_s2 * arm.payload_distance_m for m in arm.payload_mass_kg]
        self.kp, self.ki, self.kd = float(kp), float(ki), float(kd)
        self.tt = float(tracking_time_s)
        self.ff = bool(gravity_feedforward)
        self.limit = float(torque_limit_Nm) if torque_limit_Nm else float(system.torque_limit)
        if self.limit <= 0:
            raise ValueError("torque_limit_Nm must be positive (N·m)")
        self.period_s = float(period_s)
        self.integral = 0.0
        self.u = 0.0

    def reset(self, x0, mode: int) -> None:
        self.integral = 0.0
        self.u = 0.0

    def step(self, t: float, x, mode: int, ref=None) -> float:
        """e = r − x1, the derivative on the rate error x2 − ṙ (``ref`` = (r, ṙ, r̈); None or
        zeros: regulation to 0)."""
        x1, x2 = float(x[0]), float(x[1])
        r, rd, _ = reference_of(ref)
        e = r - x1 if r else -x1  # (-x1: the regulation bits, signed zeros included)
        g = self.mgl[mode] * math.sin(x1) if self.ff else 0.0
        v = self.kp * e + self.integral - self.kd * (x2 - rd) + g
        u = min(max(v, -self.limit), self.limit)
        self.integral += self.period_s * (self.ki * e + (u - v) / self.tt)
        self.u = v
        return v

    def signals(self) -> dict[str, float]:
        """The integrator's torque I (N·m)."""
        return {"pid_integral": self.integral}
