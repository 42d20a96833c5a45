"""Mode-independent H∞ state feedback u = −K x, a baseline plug-in.

One gain for every mode, designed by the bounded-real-lemma LMI with a common Lyapunov matrix
(:mod:`arm_testbed.synthesis.hinf_design`): the L2 gain from the disturbance w = (d, sin x1) to
z = (C_q x, √r u) stays below γ along any mode path, so the law needs no mode estimate (the
believed mode is ignored). The gain is data in controllers/hinf.toml, written by the design's
command in the file's header; the design inputs sit beside it as a record (``gamma``, ``q_x1``,
``q_x2``, ``r``, ``max_gain``, ``model``, ``linearize_gravity``), which tests/test_baselines.py regenerates
and compares. The command returned is −K x; the actuator saturates it at ρ, as for the other
baselines (the certificate holds only where |K x| ≤ ρ). Units: K in N·m/rad and N·m·s/rad,
period in s, torques in N·m.
"""

from __future__ import annotations

import math

from arm_testbed.control.feedforward import design_feedforward, reference_of


class HinfStateFeedback:
    """u = −K x with one K for all modes."""

    def __init__(self, K, period_s: float = 0.001, gamma: float | None = None,
                 q_x1: float | None = None, q_x2: float | None = None, r: float | None = None,
                 max_gain: float | None = None,
                 model: str | None = None, linearize_gravity: bool = False) -> None:
        if not isinstance(K, list | tuple) or len(K) != 2 or not all(
                isinstance(k, int | float) and not isinstance(k, bool) and math.isfinite(k)
                for k in K):
            raise ValueError("K must be two finite numbers [k_x1, k_x2] (u = −K x)")
        if not (isinstance(period_s, int | float) and math.isfinite(period_s) and period_s > 0):
            raise ValueError("period_s must be positive (s)")
        if gamma is not None and not (math.isfinite(gamma) and gamma > 0):
            raise ValueError("gamma must be positive")
        self.K = (float(K[0]), float(K[1]))
        self.period_s = float(period_s)
        self.design = {"gamma": gamma, "q_x1": q_x1, "q_x2": q_x2, "r": r,
                       "max_gain": max_gain, "model": model,
                       "linearize_gravity": bool(linearize_gravity)}
        self.u = 0.0
        self._system = None  # the design model, loaded for the first tracking tick

    def reset(self, x0, mode: int) -> None:
        self.u = 0.0

    def step(self, t: float, x, mode: int, ref=None) -> float:
        """u = −K (x − x_ref), plus the feedforward of the believed mode's design model
        (control/feedforward.py, from ``model``) where a reference ``ref`` = (r, ṙ, r̈) is not
        zero: the one place the mode enters."""
        r, rd, rdd = reference_of(ref)
        self.u = -(self.K[0] * (float(x[0]) - r) + self.K[1] * (float(x[1]) - rd))
        if (r or rd or rdd) and self.design["model"]:
            if self._system is None:
                from arm_testbed.control.lqr import load_model

                self._system = load_model(self.design["model"])
            self.u += design_feedforward(self._system, mode, r, rd, rdd)
        return self.u

    def signals(self) -> dict[str, float]:
        """The command before the actuator (N·m)."""
        return {"u_hinf": self.u}
