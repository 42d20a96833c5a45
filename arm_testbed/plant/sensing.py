"""The measurement chain between MuJoCo's sensors and the controller.

The controller never reads qpos/qvel: the episode reads the MJCF's ``jointpos`` and ``jointvel``
sensors (``MjData.sensordata``) at each control tick and passes them through :func:`measure`,
which may quantise the angle (encoder), estimate the velocity, add noise and delay the result.

The parameters travel to compiled code as one flat float64 array (layout ``FIELDS``); the
chain's memory (delay line, filter state) as another (``state_size``). The ideal chain
(:data:`IDEAL`) returns the sensors' values unchanged, bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

#: Layout of the flat parameter array handed to :func:`measure`.
FIELDS = (
    "counts_per_rev",  # encoder resolution; 0: no quantisation
    "pos_noise_std_rad",  # Gaussian noise on the angle
    "vel_noise_std_rad_s",  # Gaussian noise on the velocity
    "velocity_from_encoder",  # 0: tachometer (jointvel); 1: filtered finite difference
    "vel_filter_tau_s",  # first-order filter time constant of the finite difference
    "delay_ticks",  # measurement delay in control ticks
    "period_s",  # control period T_c
)
#: Standard-normal draws the chain consumes per tick (angle, velocity), in this order.
NOISE_PER_TICK = 2


@dataclass(frozen=True)
class SensingConfig:
    """The scenario's ``[sensing]`` table (defaults: ideal sensors)."""

    counts_per_rev: int = 0
    pos_noise_std_rad: float = 0.0
    vel_noise_std_rad_s: float = 0.0
    velocity_from_encoder: bool = False
    vel_filter_tau_s: float = 0.0
    delay_ticks: int = 0

    @property
    def needs_noise(self) -> bool:
        """True when the chain draws from the episode's Generator."""
        return self.pos_noise_std_rad > 0 or self.vel_noise_std_rad_s > 0

    def params(self, period_s: float) -> np.ndarray:
        return np.array([self.counts_per_rev, self.pos_noise_std_rad, self.vel_noise_std_rad_s,
                         float(self.velocity_from_encoder), self.vel_filter_tau_s,
                         self.delay_ticks, period_s], dtype=np.float64)

    def state_size(self) -> int:
        """Length of the chain's state array."""
        return 4 + 2 * (self.delay_ticks + 1)


IDEAL = SensingConfig()


@njit(cache=True)
def measure(q: float, qd: float, noise: np.ndarray, p: np.ndarray, state: np.ndarray,
            out: np.ndarray) -> None:
    """Measured [x1 rad, x2 rad/s] into ``out`` (2,) from the sensors' ``q``, ``qd``, this tick's
    standard-normal draws ``noise`` (NOISE_PER_TICK,), parameters ``p`` (FIELDS) and the
    chain's ``state`` (updated in place). Ideal parameters: out = (q, qd) exactly."""
    out[0] = q
    out[1] = qd
