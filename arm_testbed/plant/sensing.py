"""The measurement chain between MuJoCo's sensors and the controller.

The controller never reads qpos/qvel: the episode reads the MJCF's ``jointpos`` and ``jointvel``
sensors (``MjData.sensordata``) at each control tick and passes them through :func:`measure`,
which may quantise the angle (encoder), estimate the velocity, add noise and delay the result.

The parameters travel to compiled code as one flat float64 array (layout ``FIELDS``); the
chain's memory (delay line, filter state) as another (``state_size``). The ideal chain
(:data:`IDEAL`) returns the sensors' values unchanged, bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from arm_testbed.model.disturbance import Signal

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
    #: Noise as a signal of model/disturbance.py (``pos_noise = { kind = ... }``), added in the
    #: place of ``std · noise`` (its values are passed as the tick's noise with a unit scale).
    pos_noise: Signal | None = None
    vel_noise: Signal | None = None

    @property
    def needs_noise(self) -> bool:
        """True when the chain draws its two Gaussian columns from the episode's Generator."""
        return self.pos_noise_std_rad > 0 or self.vel_noise_std_rad_s > 0

    def params(self, period_s: float) -> np.ndarray:
        pos = 1.0 if self.pos_noise is not None else self.pos_noise_std_rad
        vel = 1.0 if self.vel_noise is not None else self.vel_noise_std_rad_s
        return np.array([self.counts_per_rev, pos, vel,
                         float(self.velocity_from_encoder), self.vel_filter_tau_s,
                         self.delay_ticks, period_s], dtype=np.float64)

    def state_size(self) -> int:
        """Length of the chain's state array."""
        return 4 + 2 * (self.delay_ticks + 1)


IDEAL = SensingConfig()


#: Layout of the chain's state array (then the delay line, ``delay_ticks + 1`` rows of 2).
_STARTED, _PREV_ANGLE, _VEL_FILTERED, _TICK, _LINE = 0, 1, 2, 3, 4


@njit(cache=True)
def measure(q: float, qd: float, noise: np.ndarray, p: np.ndarray, state: np.ndarray,
            out: np.ndarray) -> None:
    """Measured [x1 rad, x2 rad/s] into ``out`` (2,) from the sensors' ``q``, ``qd``, this tick's
    standard-normal draws ``noise`` (NOISE_PER_TICK,), parameters ``p`` (FIELDS) and the
    chain's ``state`` (``state_size()``, zeros at the start of an episode; updated in place).
    Ideal parameters: out = (q, qd) exactly.

    The chain, in order:
    1. encoder: the angle rounded to the nearest count, step 2π/counts_per_rev (rad);
    2. angle noise: + pos_noise_std_rad · noise[0];
    3. velocity: the tachometer qd + vel_noise_std_rad_s · noise[1], or (velocity_from_encoder)
       the finite difference (y1_k − y1_{k−1})/T_c of the measured angle through the first-order
       low-pass 1/(τ s + 1) discretised exactly (zero-order hold: a = exp(−T_c/τ)); its first
       tick has no previous sample and reads 0;
    4. delay: the pair measured ``delay_ticks`` ticks ago (the first pair until then).
    """
    counts, pos_std, vel_std = p[0], p[1], p[2]
    from_encoder, tau, delay, period = p[3] != 0.0, p[4], int(p[5]), p[6]
    y1 = q
    if counts > 0.0:
        step = 2.0 * np.pi / counts
        y1 = np.floor(q / step + 0.5) * step
    if pos_std > 0.0:
        y1 = y1 + pos_std * noise[0]
    if from_encoder:
        if state[_STARTED] == 0.0:
            raw = 0.0
        else:
            raw = (y1 - state[_PREV_ANGLE]) / period
        if tau > 0.0 and state[_STARTED] != 0.0:
            a = math.exp(-period / tau)
            y2 = a * state[_VEL_FILTERED] + (1.0 - a) * raw
        else:
            y2 = raw
        state[_PREV_ANGLE] = y1
        state[_VEL_FILTERED] = y2
    else:
        y2 = qd
        if vel_std > 0.0:
            y2 = y2 + vel_std * noise[1]
    if delay > 0:
        n = delay + 1
        k = int(state[_TICK])
        if state[_STARTED] == 0.0:  # the line starts full of the first measurement
            for j in range(n):
                state[_LINE + 2 * j] = y1
                state[_LINE + 2 * j + 1] = y2
        slot = _LINE + 2 * (k % n)
        state[slot] = y1
        state[slot + 1] = y2
        old = _LINE + 2 * ((k + 1) % n)  # written delay ticks ago (k − delay ≡ k + 1 mod n)
        y1 = state[old]
        y2 = state[old + 1]
        state[_TICK] = k + 1
    state[_STARTED] = 1.0
    out[0] = y1
    out[1] = y2
