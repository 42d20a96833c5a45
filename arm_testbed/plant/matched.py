"""The arm's exogenous inputs per control tick (computed in compiled code by
:func:`arm_testbed.plant.matched_kernel.inputs_tick`):

    τ_k = d0(t_k) + f(x_k) + F(t_k) h_i · x_k,   h_i = J_i (M_i N_i)_2   (matched torque, N·m)
    ω_{k+1} = Φ_i ω_k + Γ_i d2(t_k)                                       (eq. 2, exact ZOH)

d0 = V_i ω is the exosystem disturbance, f the unknown nonlinearity, h_i · x the physically
realizable (acceleration-row) part of ΔA_i x times J_i. The time signals F(t), d2(t) are
sampled per block of ticks (:meth:`MatchedInputs.signals`), never for the whole horizon.

The load torque d_load(t_k) (``[disturbance] load``) is added to τ_k in ``qfrc_applied``: no
design model has it and no controller sees it. An episode's stochastic signals (F, d2, the load,
the sensor noise signals) are drawn per block by :class:`EpisodeSignals` from the episode's
Generator (model/stochastic.py gives the order).
"""

from __future__ import annotations

import numpy as np

from arm_testbed.model import exosystem
from arm_testbed.model.scenario import Scenario
from arm_testbed.model.stochastic import BlockDraws
from arm_testbed.plant import sensing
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
        zero = np.zeros(k1 - k0)
        return (zero if self.dist.F.stochastic else np.asarray(self.dist.F(t), dtype=float).reshape(-1),
                zero if self.dist.d2.stochastic else np.asarray(self.dist.d2(t), dtype=float).reshape(-1))


class EpisodeSignals:
    """One episode's exogenous samples per block: F, d2 (deterministic: ``inputs.signals``;
    stochastic: drawn), the load torque, and the sensing stage's noise array."""

    def __init__(self, sc: Scenario, inputs: MatchedInputs) -> None:
        dist, sen = sc.disturbances, sc.sensing
        self.inputs = inputs
        slots = {k: v for k, v in (("F", dist.F), ("d2", dist.d2)) if v.stochastic}
        slots["load"] = dist.load
        for name in ("pos_noise", "vel_noise"):
            if getattr(sen, name) is not None:
                slots[name] = getattr(sen, name)
        self.needs_noise = sen.needs_noise
        self.draws = BlockDraws(slots, inputs.period_s,
                                sensing.NOISE_PER_TICK if sen.needs_noise else 0)

    def block(self, rng, k0: int, k1: int, noise: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(F, d2, load) at ticks k0 .. k1 − 1; ``noise[:k1 − k0]`` filled with the sensing
        stage's per-tick inputs when it has any."""
        F, d2 = self.inputs.signals(k0, k1)
        z, vals = self.draws.block(rng, k0, k1)
        n = k1 - k0
        if self.needs_noise:
            noise[:n] = z[:, :sensing.NOISE_PER_TICK]
        for c, name in enumerate(("pos_noise", "vel_noise")):
            if name in vals:
                noise[:n, c] = vals[name]
        return vals.get("F", F), vals.get("d2", d2), vals["load"]
