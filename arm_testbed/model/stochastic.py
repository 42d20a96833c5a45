"""The stochastic signal kinds (model/disturbance.py ``STOCHASTIC_KINDS``) as processes sampled at
the control ticks t_k = k T_c, drawn one block of ticks at a time (bounded memory, any horizon).

Draws. Every value comes from the episode's one ``numpy.random.Generator``: per block of ticks
k0 .. k1 − 1, one call ``rng.standard_normal((k1 − k0, width))``, row k − k0 holding tick k's
draws side by side in this column order:

1. the sensing stage's two Gaussian noise draws (angle, velocity), when ``[sensing]`` sets
   ``pos_noise_std_rad`` or ``vel_noise_std_rad_s`` (as before stochastic signals existed);
2. then, for each stochastic signal in slot order ``F``, ``d2``, ``load``, ``[sensing]
   pos_noise``, ``[sensing] vel_noise``: its :data:`DRAWS` columns.

A whole row is consumed every tick, so the stream does not depend on the block size, and a
scenario without stochastic signals draws exactly what it drew before. Uniform variates are
made from the normal ones, u = Φ(z) = erfc(−z/√2)/2 (scalar libm, the same bits on every CPU).

Processes, per tick k (T = T_c; each kind's state carries over between blocks):

- ``white_noise``: std · z_k, held for h = max(1, round(hold_s / T)) ticks (a new value at the
  ticks k ≡ 0 mod h; 1 draw per tick, used at those ticks);
- ``colored_noise``: x_0 = std · z_0, x_k = a x_{k−1} + std √(1 − a²) z_k, a = e^(−T/τ): the exact
  discretisation of the stationary first-order Gauss–Markov process (autocorrelation a^lag);
- ``random_walk``: W_0 = 0, W_k = W_{k−1} + σ √T z_k (σ = std_per_sqrt_s, Var W_k = σ² t_k),
  reflected at ±bound when one is given;
- ``random_steps``: 0 until the first arrival; a Poisson arrival in (t_{k−1}, t_k] (probability
  1 − e^(−λT), from u_1 = Φ(z_1)) sets a new level amplitude · (2 u_2 − 1) (2 draws per tick);
- ``random_pulses``: the same arrivals; each starts a pulse of amplitude · (2 u_2 − 1) for
  w = max(1, round(width_s / T)) ticks (a new arrival during a pulse restarts it); else 0.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from arm_testbed.model.disturbance import SIGNAL_KINDS, Signal, signal_values

#: Standard-normal draws a stochastic kind consumes per tick.
DRAWS = {"white_noise": 1, "colored_noise": 1, "random_walk": 1, "random_steps": 2,
         "random_pulses": 2}
#: The slots a signal can fill, in the order of their draws.
SLOTS = ("F", "d2", "load", "pos_noise", "vel_noise")
_WHITE, _COLORED, _WALK, _STEPS, _PULSES = (SIGNAL_KINDS.index(k) for k in DRAWS)
N_STATE = 3  # value, started flag / pulse ticks left, spare


@njit(cache=True)
def _uniform(z: float) -> float:
    return 0.5 * math.erfc(-z / math.sqrt(2.0))


@njit(cache=True)
def process_block(code: int, scale: float, hold_ticks: int, a: float, bound: float,
                  p_arrival: float, width_ticks: int, period_s: float, k0: int, z: np.ndarray,
                  col: int, state: np.ndarray, out: np.ndarray) -> None:
    """``out[j]`` = the process of kind ``SIGNAL_KINDS[code]`` at tick k0 + j, from the draws
    ``z[j, col:]`` and the carried ``state`` (N_STATE, zeros at the start of an episode)."""
    for j in range(out.shape[0]):
        k = k0 + j
        z1 = z[j, col]
        if code == _WHITE:
            if k % hold_ticks == 0:
                state[0] = scale * z1
            v = state[0]
        elif code == _COLORED:
            if state[1] == 0.0:
                v = scale * z1
                state[1] = 1.0
            else:
                v = a * state[0] + scale * math.sqrt(1.0 - a * a) * z1
            state[0] = v
        elif code == _WALK:
            if state[1] == 0.0:
                v = 0.0
                state[1] = 1.0
            else:
                v = state[0] + scale * math.sqrt(period_s) * z1
                if v > bound:
                    v = 2.0 * bound - v
                elif v < -bound:
                    v = -2.0 * bound - v
                v = min(max(v, -bound), bound)
            state[0] = v
        elif code == _STEPS:
            arrived = state[1] != 0.0 and _uniform(z1) < p_arrival
            state[1] = 1.0
            if arrived:
                state[0] = scale * (2.0 * _uniform(z[j, col + 1]) - 1.0)
            v = state[0]
        else:  # random_pulses: state[2] = ticks of the pulse left
            arrived = state[1] != 0.0 and _uniform(z1) < p_arrival
            state[1] = 1.0
            if arrived:
                state[0] = scale * (2.0 * _uniform(z[j, col + 1]) - 1.0)
                state[2] = width_ticks
            if state[2] > 0.0:
                v = state[0]
                state[2] -= 1.0
            else:
                v = 0.0
        out[j] = v


class SignalProcess:
    """One signal of one episode at control period ``period_s``: a deterministic kind evaluated
    at t_k, or a stochastic one drawn from its columns of the block's normals."""

    def __init__(self, signal: Signal, period_s: float) -> None:
        self.signal = signal
        self.period_s = period_s
        self.draws = DRAWS.get(signal.kind, 0)
        self.state = np.zeros(N_STATE)
        s, T = signal, period_s
        self.hold_ticks = max(1, int(round(s.hold_s / T))) if s.hold_s > 0 else 1
        self.width_ticks = max(1, int(round(s.width_s / T))) if s.width_s > 0 else 1
        self.a = math.exp(-T / s.time_constant_s) if s.time_constant_s > 0 else 0.0
        self.p_arrival = -math.expm1(-s.rate_per_s * T)

    def values(self, k0: int, n: int, z: np.ndarray, col: int) -> np.ndarray:
        """The signal at ticks k0 .. k0 + n − 1 (float64 (n,)); ``z`` the block's normals."""
        out = np.empty(n)
        s = self.signal
        if self.draws:
            bound = s.walk_bound if s.walk_bound > 0 else math.inf
            process_block(s.code, s.amplitude, self.hold_ticks, self.a, bound,
                          self.p_arrival, self.width_ticks, self.period_s, k0, z, col,
                          self.state, out)
        else:
            t = np.arange(k0, k0 + n) * self.period_s
            signal_values(s.code, s.amplitude, s.freq_rad_s, s.phase_rad, s.decay_per_s,
                          s.t_on_s, s.t_off_s, t, out)
        return out


class BlockDraws:
    """An episode's per-block draws: the sensing noise columns and the stochastic signals
    (module docstring for the order). ``signals`` maps a slot name to its Signal; slots whose
    signal is deterministic take no draws."""

    def __init__(self, signals: dict[str, Signal], period_s: float, noise_columns: int) -> None:
        self.noise_columns = noise_columns
        self.procs: dict[str, tuple[SignalProcess, int]] = {}
        col = noise_columns
        for slot in SLOTS:
            sig = signals.get(slot)
            if sig is None:
                continue
            proc = SignalProcess(sig, period_s)
            self.procs[slot] = (proc, col)
            col += proc.draws
        self.width = col
        self.stochastic = col > noise_columns

    def block(self, rng: np.random.Generator, k0: int, k1: int
              ) -> tuple[np.ndarray | None, dict[str, np.ndarray]]:
        """(the block's normals (k1 − k0, width), or None when nothing is drawn; each slot's
        values at ticks k0 .. k1 − 1)."""
        n = k1 - k0
        z = rng.standard_normal((n, self.width)) if self.width else None
        return z, {slot: p.values(k0, n, z, col) for slot, (p, col) in self.procs.items()}


def sample(signal: Signal, period_s: float, n_ticks: int, rng: np.random.Generator,
           block_ticks: int = 1000) -> np.ndarray:
    """``n_ticks`` samples of one signal alone (its draws the only ones), block by block: for
    tests and studies of a kind's statistics."""
    draws = BlockDraws({"load": signal}, period_s, 0)
    out = np.empty(n_ticks)
    for k0 in range(0, n_ticks, block_ticks):
        k1 = min(k0 + block_ticks, n_ticks)
        out[k0:k1] = draws.block(rng, k0, k1)[1]["load"]
    return out
