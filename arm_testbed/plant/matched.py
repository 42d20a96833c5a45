"""The arm's exogenous inputs per control tick, vectorised over episodes (E, ·):

    τ_k = d0(t_k) + f(x_k) + F(t_k) h_i · x_k,   h_i = J_i (M_i N_i)_2   (matched torque, N·m)
    ω_{k+1} = Φ_i ω_k + Γ_i d2(t_k)                                       (eq. 2, exact ZOH)

d0 = V_i ω is the exosystem disturbance, f the unknown nonlinearity, h_i · x the physically
realizable (acceleration-row) part of ΔA_i x times J_i. One implementation serves the single
episode (E = 1) and the batched Monte Carlo path, so both give the same numbers.
"""

from __future__ import annotations

import numpy as np

from arm_testbed import exosystem, markov
from arm_testbed.plant.analytic import uncertainty_torque_gain
from arm_testbed.scenario import Scenario


class MatchedInputs:
    def __init__(self, sc: Scenario, period_s: float, n_ticks: int) -> None:
        system = sc.system
        self.period_s = period_s
        self.phi, self.gam = exosystem.discretize(system, period_s)
        self.V = system.stacked("V")[:, 0, :]  # (s, r)
        self.h = uncertainty_torque_gain(system)  # (s, n)
        self.f = sc.disturbances.f
        t = np.arange(n_ticks + 1) * period_s
        self.t = t
        self.F = np.asarray(sc.disturbances.F(t), dtype=float)  # same values for every episode
        self.d2 = np.asarray(sc.disturbances.d2(t), dtype=float)

    def tick_modes(self, path: markov.ModePath) -> np.ndarray:
        """r(t_k) for every tick (a switch takes effect at the first tick at or after it)."""
        return path.mode_at(self.t).astype(np.int64)

    def d0(self, omega: np.ndarray, mode: np.ndarray) -> np.ndarray:
        return (self.V[mode] * omega).sum(axis=1)

    def torque(self, omega: np.ndarray, x: np.ndarray, mode: np.ndarray, k: int) -> np.ndarray:
        """τ_k for each episode, (E,)."""
        return self.d0(omega, mode) + self.f(x) + self.F[k] * (self.h[mode] * x).sum(axis=1)

    def step_omega(self, omega: np.ndarray, mode: np.ndarray, k: int) -> np.ndarray:
        """ω(t_{k+1}) from ω(t_k), exact for d2 held over the period."""
        return np.matmul(self.phi[mode], omega[:, :, None])[:, :, 0] + self.gam[mode] * self.d2[k]
