"""What happens to a command between the controller and the motor.

The computation delay is a delay line in control ticks (u_k applied at t_{k+d}); the motor's
bandwidth and the joint's Coulomb friction are MuJoCo's own (the actuator's ``dyntype="filter"``
and the joint's ``frictionloss``), set on the per-mode models, not here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit


@dataclass(frozen=True)
class ActuationConfig:
    """The scenario's ``[actuation]`` table (defaults: ideal actuator)."""

    computation_delay_ticks: int = 0  # u_k applied at t_{k + delay}
    time_constant_s: float = 0.0  # first-order motor lag (MuJoCo dyntype="filter"); 0: none
    coulomb_friction_Nm: float = 0.0  # joint frictionloss

    def state_size(self) -> int:
        return self.computation_delay_ticks + 1


IDEAL = ActuationConfig()


@njit(cache=True)
def delayed_command(k: int, u: float, delay: int, line: np.ndarray) -> float:
    """The command to apply at tick ``k`` given this tick's ``u``: u itself when ``delay`` is 0,
    else the command of tick k − delay (0 before the first one); ``line`` (delay + 1,) holds the
    recent commands."""
    if delay == 0:
        return u
    n = line.shape[0]
    line[k % n] = u
    return line[(k - delay) % n] if k >= delay else 0.0
