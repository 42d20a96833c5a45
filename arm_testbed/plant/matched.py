"""The arm's exogenous inputs per control tick (computed in compiled code by
:func:`arm_testbed.plant.matched_kernel.inputs_tick`):

    τ_k = d0(t_k) + f(x_k) + F(t_k) h_i · x_k,   h_i = J_i (M_i N_i)_2   (matched torque, N·m)
    ω_{k+1} = Φ_i ω_k + Γ_i d2(t_k)                                       (eq. 2, exact ZOH)

d0 = V_i ω is the exosystem disturbance, f the unknown nonlinearity, h_i · x the physically
realizable (acceleration-row) part of ΔA_i x times J_i. The time signals F(t), d2(t) are
sampled per block of ticks (:meth:`MatchedInputs.signals`), never for the whole horizon.
"""

from __future__ import annotations

import numpy as np

from arm_testbed.model import exosystem
from arm_testbed.model.scenario import Scenario
from arm_testbed.plant.analytic import uncertainty_torque_gain


class MatchedInputs:
    def __init__(self, sc: Scenario, period_s: float) -> None:
        system = sc.system
        self.period_s = period_s
        self.dist = sc.disturbances
        self.phi, self.gam = exosystem.discretize(system, period_s)
        self.V = system.stacked("V")[:, 0, :]  # (s, r)
        self.h = uncertainty_torque_gain(system)  # (s, n)
        self.fcode = sc.disturbances.f.code
        self.fpar = np.ascontiguousarray(sc.disturbances.f.param_array)  # (N_PARAMS,) float64
        self.V, self.h = np.ascontiguousarray(self.V), np.ascontiguousarray(self.h)
        self.phi, self.gam = np.ascontiguousarray(self.phi), np.ascontiguousarray(self.gam)

    def signals(self, k0: int, k1: int) -> tuple[np.ndarray, np.ndarray]:
        """(F(t_k), d2(t_k)) for ticks k0 .. k1 − 1, t_k = k T_c (the same for every episode)."""
        t = np.arange(k0, k1) * self.period_s
        return (np.asarray(self.dist.F(t), dtype=float).reshape(-1),
                np.asarray(self.dist.d2(t), dtype=float).reshape(-1))
