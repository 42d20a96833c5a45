"""Gains whose certified set contains given initial states (``synth --contain-x0 / --contain``).

Two stages. (1) The usual Theorem-4 design (with its γ, decay regions and gain bounds) gives
the observer gain L. (2) With L fixed, the gains K_i are designed again, jointly:

- the set conditions of :mod:`arm_testbed.synthesis.invariant_set` with X = diag(Xx, Xe) and
  R_i = K_i Xx (then [K_i V_i] X = [R_i, V_i Xe] is linear);
- Theorem 4's LMIs (46) and the decay-region blocks with X1i = c·Xx in every mode
  (R1i = c·R_i: the same K_i), P2 ≻ 0 free with R2 = P2 L, γ and μ_i as given, and the
  gain bound ‖K_i‖ ≤ κ by lmi's convex bound — all kept as constraints. With one X1 for all
  modes the generator terms of 𝓛V are Σ_j λij xᵀX1⁻¹x = 0 exactly (rows of Λ sum to 0,
  whatever the unknown rates), so Ψ_i is imposed without them and (44)/(45) — which with a
  common X1 would force S_i = −X1 and contradict their strict margins — are not needed;
- the objective: the largest β with β z_k ∈ ε(X⁻¹, 1) for every given z_k.

c > 0 is a scale between the two Lyapunov matrices, tried on a short grid. The adaptive law's
P1i = (c Xx)⁻¹ is the one the file carries, so the network bound is computed with it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import cvxpy as cp
import numpy as np

from arm_testbed.model.markov import RateMatrix
from arm_testbed.synthesis import compensation, invariant_set, theorem4
from arm_testbed.synthesis.lmi import (
    EPSILON,
    SynthesisResult,
    Vars,
    _val,
    check_gain_norms,
    gain_bound_constraints,
    symmetrize,
)

#: Scales c (X1i = c·Xx) tried, in order.
SCALES = (1.0, 0.3, 3.0, 0.1, 10.0)


def common_lyapunov_system(system):
    """The system with Λ = 0 (fully known): Theorem 4's blocks for one X1 in every mode
    (module docstring: the generator terms vanish exactly)."""
    zero = RateMatrix(np.zeros((system.s, system.s)))
    return dataclasses.replace(system, rates=zero)


def _thm4_vars(system, extra: dict[str, Any], c: float, L: np.ndarray, gamma_sq: float) -> Vars:
    s = system.s
    return Vars(X=[c * extra["Xx"]] * s, S=extra["S4"], R1=[c * r for r in extra["R"]],
                P2=extra["P2"], R2=extra["P2"] @ L, gamma_sq=gamma_sq)


def design(system, spec: invariant_set.SetSpec, law: compensation.NetworkLaw,
           points: np.ndarray, *, gamma: float, mu_i: Sequence[float], alpha_x: float = 0.0,
           alpha_o: float = 0.0, max_gain: float | None = None,
           max_observer_gain: float | None = None, eps: float = EPSILON,
           solver: str = "clarabel", scales: Sequence[float] = SCALES,
           alphas: Sequence[float] = invariant_set.ALPHAS
           ) -> tuple[SynthesisResult, invariant_set.SetResult]:
    """Stage (2) of the module docstring with ``spec.L`` fixed; the best β over ``scales``.
    The returned result is ``.ok`` only when every block (Theorem 4's and the set's) passes
    the numpy re-check and the gain bounds hold."""
    L = spec.L
    gsq = float(gamma) ** 2
    mu = [float(m) for m in mu_i]
    n, s = system.n, system.s
    sys0 = common_lyapunov_system(system)
    best: tuple[SynthesisResult, invariant_set.SetResult] | None = None
    last: tuple[SynthesisResult, invariant_set.SetResult] | None = None
    for c in scales:
        def blocks4(extra: dict[str, Any], c: float = c) -> list:
            if "S4" not in extra:
                extra["S4"] = [cp.Variable((n, n), symmetric=True, name=f"S_{i + 1}")
                               for i in range(s)]
                extra["P2"] = cp.Variable((system.r, system.r), symmetric=True, name="P2")
            return theorem4.blocks(sys0, _thm4_vars(system, extra, c, L, gsq), gsq, mu,
                                   alpha_x, alpha_o)

        def hard(extra: dict[str, Any], c: float = c) -> list:
            return gain_bound_constraints(_thm4_vars(system, extra, c, L, gsq), max_gain, None)

        def numeric(extra: dict[str, Any]) -> dict[str, Any]:
            Xx = symmetrize(_val(extra["Xx"]))
            K = np.vstack([np.linalg.solve(Xx, np.asarray(_val(r)).T).T for r in extra["R"]])
            return {"Xx": Xx, "K": K, "R": [K[i : i + 1] @ Xx for i in range(s)],
                    "S4": [np.zeros((n, n)) if _val(x) is None else symmetrize(_val(x))
                           for x in extra["S4"]],
                    "P2": symmetrize(_val(extra["P2"]))}

        res, ne = invariant_set._solve_set(
            spec, None, law, lambda nv, ne, c=c: np.stack([np.linalg.inv(c * ne["Xx"])] * s),
            np.atleast_2d(points), eps=eps, solver=solver, alphas=alphas,
            extra_blocks=blocks4, hard=hard, numeric_extra=numeric)
        if ne is None:
            r = SynthesisResult(theorem=4, status=res.status, K=None, L=None, X1=None, P2=None,
                                solver=solver, epsilon=eps, mu_i=mu, max_gain=max_gain,
                                max_observer_gain=max_observer_gain, failing=res.failing,
                                detail=res.detail or "no set found")
            last = (r, res)
            continue
        K = ne["K"]
        failing = list(res.failing) + check_gain_norms(K, L, max_gain, max_observer_gain)
        r = SynthesisResult(
            theorem=4, status=res.status, K=K, L=L, X1=np.stack([c * ne["Xx"]] * s),
            P2=ne["P2"], S=np.stack(ne["S4"]), gamma=float(gamma), solver=solver, epsilon=eps,
            margins=dict(res.margins), failing=failing, mu_i=mu, max_gain=max_gain,
            max_observer_gain=max_observer_gain,
            objective_kind=(f"maximize the certified set along the given initial state(s) "
                            f"({spec.condition} saturation condition; X1i = {c:g} Xs_x; "
                            f"beta = {res.beta:.6g})"),
            closed_loop_decay=float(alpha_x), observer_decay=float(alpha_o))
        res.ok = res.ok and not failing
        res.failing = failing
        if best is None or (r.ok and (not best[0].ok or res.beta > best[1].beta)):
            best = (r, res)
        last = (r, res)
        if r.ok and res.beta is not None and res.beta >= 1.0:
            break
    out = best if best is not None else last
    assert out is not None
    return out
