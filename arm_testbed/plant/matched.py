"""The arm's exogenous inputs per control tick, vectorised over episodes (E, ·):

    τ_k = d0(t_k) + f(x_k) + F(t_k) h_i · x_k,   h_i = J_i (M_i N_i)_2   (matched torque, N·m)
    ω_{k+1} = Φ_i ω_k + Γ_i d2(t_k)                                       (eq. 2, exact ZOH)

d0 = V_i ω is the exosystem disturbance, f the unknown nonlinearity, h_i · x the physically
realizable (acceleration-row) part of ΔA_i x times J_i. One implementation serves the single
episode (E = 1) and the batched Monte Carlo path, so both give the same numbers.
"""

from __future__ import annotations

import numpy as np

from arm_testbed.model import exosystem, markov
from arm_testbed.model.scenario import Scenario
from arm_testbed.plant.analytic import uncertainty_torque_gain
from arm_testbed.plant.matched_kernel import inputs_tick


class MatchedInputs:
    def __init__(self, sc: Scenario, period_s: float, n_ticks: int) -> None:
        system = sc.system
        self.period_s = period_s
        self.phi, self.gam = exosystem.discretize(system, period_s)
        self.V = system.stacked("V")[:, 0, :]  # (s, r)
        self.h = uncertainty_torque_gain(system)  # (s, n)
        self.fcode = sc.disturbances.f.code
        self.V, self.h = np.ascontiguousarray(self.V), np.ascontiguousarray(self.h)
        t = np.arange(n_ticks + 1) * period_s
        self.t = t
        self.F = np.asarray(sc.disturbances.F(t), dtype=float)  # same values for every episode
        self.d2 = np.asarray(sc.disturbances.d2(t), dtype=float)

    def tick_modes(self, path: markov.ModePath) -> np.ndarray:
        """r(t_k) for every tick (a switch takes effect at the first tick at or after it)."""
        return path.mode_at(self.t).astype(np.int64)

    def tick(self, omega: np.ndarray, x: np.ndarray, mode: np.ndarray, k: int
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(τ_k, d0(t_k), f(x_k), ω(t_{k+1})) for each episode, from ω(t_k), x_k and r_k."""
        E = x.shape[0]
        tau, d0, f = np.empty(E), np.empty(E), np.empty(E)
        omega_next = np.empty_like(omega)
        inputs_tick(omega, x, mode, self.F[k], self.d2[k], self.V, self.h, self.phi, self.gam,
                    self.fcode, tau, d0, f, omega_next)
        return tau, d0, f, omega_next
