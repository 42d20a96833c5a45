"""Gains whose certified set contains given initial states, Theorem 4 kept (``synth --contain-x0``).

Two certificates for the same (K_i, L): Theorem 4 (γ, the decay regions, ‖K_i‖ ≤ κ) with its
own X1i, and the saturation-aware set of :mod:`arm_testbed.synthesis.invariant_set` with its own
X (no X1i ∝ X is imposed: with one X1 for every mode the observer decay region made Theorem 4
infeasible on the arm). The first stage's L stays fixed. Each piece alone is convex:

- the **set with K_i free** (X = diag(Xx, Xe), R_i = K_i Xx, ‖K_i‖ ≤ κ through R_i, Xx):
  the target gains K_set, the largest set the gain bound allows, whatever Theorem 4 says;
- **Theorem 4 with L fixed and K_i free** (R1i = K_i X1i, P2 with R2 = P2 L): convex in
  (X1i, R1i, S_i, P2); the *pull* minimises Σ_i ‖R1i − K_goal,i X1i‖_F with X1i ⪰ τ_f I
  (τ_f half the largest λmin(X1i) Theorem 4 admits, so that K_goal X1i is not made small by
  a small X1i), which gives the Theorem-4 gains nearest to K_goal in the X1i-weighted sense;
- **Theorem 4 with K_i and L fixed** (the checker's analysis): the X1i with the largest
  λmin(X1i) — P1i = X1i⁻¹ is the adaptive law's weight, and a small P1i makes the network's
  share of ρ small (:func:`arm_testbed.synthesis.compensation.network_bound`);
- **the set with K_i and L fixed** (:func:`invariant_set.analyse`): the largest β along the
  requested states.

The search: K_goal = (1 − w) K_first + w K_set for w in :data:`PULLS` (w = 0 is the first
stage's gains, Theorem-4 feasible by construction); each candidate is pulled, its X1i chosen,
its set analysed; the largest β is kept (the first with β ≥ 1 ends the search). The result is
certified only when Theorem 4's blocks (decay regions included) and the set's blocks pass the
numpy re-check with the gains written, and ‖K_i‖ ≤ κ holds on the gains.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import cvxpy as cp
import numpy as np

from arm_testbed.model.system import MJSystem
from arm_testbed.synthesis import compensation, invariant_set, theorem4
from arm_testbed.synthesis.lmi import (
    EPSILON,
    SynthesisResult,
    _val,
    check_gain_norms,
    gain_bound_constraints,
    make_vars,
    recover_gains,
    symmetrize,
    to_constraints,
)
from arm_testbed.synthesis.lmi_solve import run_synthesis, solve

#: Weights w of the pull targets (1 − w) K_first + w K_set, tried in order.
PULLS = (1.0, 0.75, 0.5, 0.25, 0.0)


@dataclass
class Candidate:
    """One pulled gain set and its two certificates."""

    weight: float
    K: np.ndarray
    theorem4: SynthesisResult
    set: invariant_set.SetResult

    @property
    def beta(self) -> float:
        return self.set.beta if self.set.ok and self.set.beta is not None else 0.0

    @property
    def ok(self) -> bool:
        return self.theorem4.ok and self.set.ok


@dataclass
class Search:
    """What the search tried: (weight, β or None, Theorem 4 ok) per candidate, and K_set."""

    tried: list[tuple[float, float | None, bool]] = field(default_factory=list)
    K_set: np.ndarray | None = None
    beta_set_alone: float | None = None


def set_target(spec: invariant_set.SetSpec, law: compensation.NetworkLaw, P1: np.ndarray,
               points: np.ndarray, max_gain: float | None, *, eps: float, solver: str,
               alphas: Sequence[float]) -> tuple[np.ndarray | None, float | None]:
    """K_set and its β: the set conditions with K_i free (‖K_i‖ ≤ max_gain), Theorem 4 ignored.
    ``P1`` (s, n, n) is the adaptive law's weight assumed for the network bound."""
    n = spec.system.n

    def hard(extra: dict[str, Any]) -> list:
        if max_gain is None:
            return []
        cons = []
        for R in extra["R"]:
            b = cp.Variable(nonneg=True)
            cons.append(extra["Xx"] - b * np.eye(n) >> 0)
            cons.append(symmetrize(cp.bmat([[max_gain**2 * b * np.eye(1), R],
                                            [R.T, extra["Xx"]]])) >> 0)
        return cons

    def numeric(extra: dict[str, Any]) -> dict[str, Any]:
        Xx = symmetrize(_val(extra["Xx"]))
        return {"K": np.vstack([np.linalg.solve(Xx, np.asarray(_val(r)).T).T
                                for r in extra["R"]])}

    res, ne = invariant_set._solve_set(spec, None, law, lambda nv, ne: P1, points, eps=eps,
                                       solver=solver, alphas=alphas, hard=hard,
                                       numeric_extra=numeric)
    if ne is None:
        return None, None
    return ne["K"], res.beta


def _thm4_problem(system: MJSystem, L: np.ndarray, gamma: float, mu: list[float],
                  alpha_x: float, alpha_o: float, K: np.ndarray | None = None):
    v = make_vars(system, K=K, L=L, gamma_sq=float(gamma) ** 2)
    blocks = theorem4.blocks(system, v, v.gamma_sq, mu, alpha_x, alpha_o)
    return v, blocks


def largest_floor(system: MJSystem, L: np.ndarray, *, gamma: float, mu: list[float],
                  alpha_x: float, alpha_o: float, max_gain: float | None, eps: float,
                  solver: str) -> float | None:
    """The largest τ with X1i ⪰ τ I for which Theorem 4 (L fixed, K_i free) is feasible."""
    v, blocks = _thm4_problem(system, L, gamma, mu, alpha_x, alpha_o)
    tau = cp.Variable(name="tau")
    cons = [*to_constraints(blocks, eps), *gain_bound_constraints(v, max_gain, None),
            *[x >> tau * np.eye(system.n) for x in v.X]]
    st = solve(cp.Problem(cp.Maximize(tau), cons), solver).status
    return float(tau.value) if st == "optimal" and tau.value is not None else None


def pull(system: MJSystem, L: np.ndarray, K_goal: np.ndarray, floor: float, *, gamma: float,
         mu: list[float], alpha_x: float, alpha_o: float, max_gain: float | None, eps: float,
         solver: str) -> np.ndarray | None:
    """Theorem-4 gains (L fixed) nearest to ``K_goal``: min Σ‖R1i − K_goal,i X1i‖_F with
    X1i ⪰ floor·I and the gain bound; None when infeasible."""
    v, blocks = _thm4_problem(system, L, gamma, mu, alpha_x, alpha_o)
    cons = [*to_constraints(blocks, eps), *gain_bound_constraints(v, max_gain, None),
            *[x >> floor * np.eye(system.n) for x in v.X]]
    obj = cp.Minimize(sum(cp.norm(v.R1[i] - K_goal[i : i + 1] @ v.X[i], "fro")
                          for i in range(system.s)))
    st = solve(cp.Problem(obj, cons), solver).status
    if st != "optimal" or any(_val(x) is None for x in v.X):
        return None
    K, _ = recover_gains(v)
    return K


def lyapunov_of(system: MJSystem, K: np.ndarray, L: np.ndarray, *, gamma: float,
                mu: list[float], alpha_x: float, alpha_o: float, max_gain: float | None,
                max_observer_gain: float | None, eps: float, solver: str) -> SynthesisResult:
    """Theorem 4 with K_i, L fixed (decay regions included): the X1i with the largest λmin,
    every block re-checked with these gains; the gain bounds checked on the gains."""
    v, _ = _thm4_problem(system, L, gamma, mu, alpha_x, alpha_o, K=K)
    tau = cp.Variable(name="tau")
    r = run_synthesis(
        system, theorem=4, v=v,
        build=lambda w: theorem4.blocks(system, w, w.gamma_sq, mu, alpha_x, alpha_o),
        objective=cp.Maximize(tau), eps=eps, solver=solver, max_gain=None,
        max_observer_gain=None, extra_hard=[x >> tau * np.eye(system.n) for x in v.X],
        fixed=(K, L), mu_i=mu, closed_loop_decay=float(alpha_x), observer_decay=float(alpha_o))
    r.gamma = float(gamma) if r.K is not None else None
    r.max_gain, r.max_observer_gain = max_gain, max_observer_gain
    r.failing = [*r.failing, *check_gain_norms(K, L, max_gain, max_observer_gain)]
    return r


def design(system: MJSystem, spec: invariant_set.SetSpec, law: compensation.NetworkLaw,
           points: np.ndarray, *, K_first: np.ndarray, P1_first: np.ndarray, gamma: float,
           mu_i: Sequence[float], alpha_x: float = 0.0, alpha_o: float = 0.0,
           max_gain: float | None = None, max_observer_gain: float | None = None,
           eps: float = EPSILON, solver: str = "clarabel", pulls: Sequence[float] = PULLS,
           alphas: Sequence[float] = invariant_set.ALPHAS
           ) -> tuple[SynthesisResult, invariant_set.SetResult, Search]:
    """The search of the module docstring with ``spec.L`` fixed. Returns the best candidate's
    Theorem-4 result (the file's K, L, X1, P2, margins of both certificates), its set and what
    was tried. ``.ok`` of the result only when both certificates hold."""
    L = spec.L
    mu = [float(m) for m in mu_i]
    pts = np.atleast_2d(points)
    kw = dict(gamma=gamma, mu=mu, alpha_x=alpha_x, alpha_o=alpha_o, eps=eps, solver=solver)
    search = Search()
    K_set, b_set = set_target(spec, law, P1_first, pts, max_gain, eps=eps, solver=solver,
                              alphas=alphas)
    search.K_set, search.beta_set_alone = K_set, b_set
    floor = largest_floor(system, L, max_gain=max_gain, **kw)
    best: Candidate | None = None
    for w in pulls:
        if w > 0 and (K_set is None or floor is None):
            continue
        if w == 0:
            K = np.asarray(K_first, dtype=float)
        else:
            K = pull(system, L, (1 - w) * K_first + w * K_set, 0.5 * floor,
                     max_gain=max_gain, **kw)
            if K is None:
                search.tried.append((w, None, False))
                continue
        t4 = lyapunov_of(system, K, L, max_gain=max_gain, max_observer_gain=max_observer_gain,
                         **kw)
        if t4.K is None:
            search.tried.append((w, None, False))
            continue
        sr = invariant_set.analyse(spec, K, law, np.linalg.inv(t4.X1), pts, eps=eps,
                                   solver=solver, alphas=alphas)
        c = Candidate(w, K, t4, sr)
        search.tried.append((w, sr.beta if sr.ok else None, t4.ok))
        if c.ok and (best is None or c.beta > best.beta):
            best = c
        if best is not None and best.beta >= 1.0:
            break
    if best is None:
        r = SynthesisResult(theorem=4, status="infeasible", K=None, L=None, X1=None, P2=None,
                            solver=solver, epsilon=eps, mu_i=mu, max_gain=max_gain,
                            max_observer_gain=max_observer_gain,
                            failing=["certified set: no candidate holds both certificates"],
                            detail="no gain set holds Theorem 4 and a certified set")
        sr = invariant_set.SetResult(ok=False, condition=spec.condition, status="infeasible",
                                     d0_bound=spec.d0_bar, detail=r.detail)
        return r, sr, search
    r, sr = best.theorem4, best.set
    r.margins = {**r.margins, **sr.margins}
    r.failing = [*r.failing, *sr.failing]
    tried = ", ".join(f"w={w:g}: " + ("no Theorem-4 gains" if b is None else f"beta={b:.4g}")
                      for w, b, _ in search.tried)
    r.objective_kind = (
        f"maximize the certified set along the given initial state(s) ({spec.condition} "
        f"saturation condition; Theorem 4 kept with its own X1i): pull towards "
        f"(1-w) K_first + w K_set, beta = {sr.beta:.6g} at w = {best.weight:g} ({tried}; "
        f"the set alone with K free reaches beta = "
        f"{'none' if b_set is None else format(b_set, '.4g')})")
    return r, sr, search
