"""Theorem 4 (H∞ composite design), eqs. (44)–(46), for a partially known TRM.

Given γ > 0 and μ_i > 0, find X1i ≻ 0, S_i = S_iᵀ, R1i, P2 ≻ 0, R2 with, for every mode i,

- (44) [[S_i, X_i], [X_i, −X_j]] ⪯ 0 for j ∈ S_uk^i, j ≠ i,
- (45) X_i + S_i ⪰ 0 when λii is unknown,
- (46) Ψ_i ≺ 0 over the blocks (x | e_ω | d̃ = [δ*, d1, d2, d3] | N | M | θ | X_j | z),

with the √λij Schur block of docs/paper.md §3 (the extracted text prints λij). Gains:
K_i = R1i X1i⁻¹, L = P2⁻¹ R2. μ_i is *given*, so Ψ_i is linear in the variables.

Two modes: feasibility at a prescribed γ (the paper's way; objective 0), or γ² as a variable
to minimise (``gamma=None``). Unbounded γ-minimisation drives the gains to very large values;
combine it with ``max_gain`` (see :mod:`arm_testbed.synthesis.lmi` for how the bounds are
formed). The same :func:`blocks` builder serves the synthesis, the numpy re-check and the
checker (K, L fixed).

Decay regions (not in the paper; half-plane LMI regions of Chilali & Gahinet, 1996). With
α_x, α_o ≥ 0 (1/s), Ψ_i is replaced by

    Ψ_i + diag(2 α_x X_i, 2 α_o P2, 0, …, 0) ≺ 0,

i.e. Υ11 gets + 2α_x X_i and Υ22 gets + 2α_o P2. Its principal sub-blocks give

- Υ22 + 2α_o P2 = He(P2 (W_i + L B_i V_i)) + 2α_o P2 ≺ 0 in every mode (one P2): every
  observer-error pole has real part < −α_o;
- Υ11 + 2α_x X_i ≺ 0: with V = xᵀP1i x, the generator of the nominal jump loop satisfies
  𝓛V ≤ −2α_x V (mean-square decay rate α_x of ‖x‖, before disturbances).

Both implied conditions are added as named blocks of their own (redundant for the solver, but
re-checked in numpy and recorded by name in the gain file's provenance). :func:`maximize_decay`
bisects on α within the gain bounds.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import cvxpy as cp
import numpy as np

from arm_testbed.model.system import MJSystem
from arm_testbed.synthesis.lmi import (
    EPSILON,
    Block,
    SynthesisResult,
    Vars,
    hcat,
    he,
    make_vars,
    positivity_blocks,
    rate_row,
    sym_bmat,
    unknown_rate_blocks,
    upsilon11,
)
from arm_testbed.synthesis.lmi_solve import run_synthesis


def psi(system: MJSystem, i: int, v: Vars, gamma_sq: Any, mu_i: float,
        alpha_x: float = 0.0, alpha_o: float = 0.0) -> Any:
    """Ψ_i of eq. (46) (symmetric; cvxpy expression or numpy array), with the decay regions
    + diag(2α_x X_i, 2α_o P2, 0, …) when α_x, α_o (1/s) are nonzero."""
    m = system.modes[i]
    row = rate_row(system.rates, i)
    n, r = system.n, system.r
    X, S, R1, P2, R2 = v.X[i], v.S[i], v.R1[i], v.P2, v.R2
    d1, d2 = m.E.shape[1], m.G.shape[1]
    nd = 1 + d1 + d2 + 1  # d̃ = [δ*, d1, d2, d3]
    qu = m.M.shape[1]  # uncertainty channels (ΔA = M F N)
    p = m.C1.shape[0]
    sizes = [n, r, nd, qu, qu, 1] + [n] * len(row.schur) + [p]
    u: dict[tuple[int, int], Any] = {
        (0, 0): upsilon11(m, row, X, S, R1, mu_i) + 2.0 * alpha_x * X,  # Υ11 (+ 2α_x X_i)
        (0, 1): m.B @ m.V + mu_i * (m.M @ m.M.T) @ R2.T,  # Υ12
        (0, 2): np.hstack([m.B, m.E, np.zeros((n, d2)), m.B]),  # Υ13
        (1, 1): he(P2 @ m.W + R2 @ m.B @ m.V) + 2.0 * alpha_o * P2,  # Υ22 (+ 2α_o P2)
        (1, 2): hcat([R2 @ m.B, R2 @ m.E, P2 @ m.G, R2 @ m.B]),  # Υ23
        (2, 2): -gamma_sq * np.eye(nd),  # Υ33 = −γ² I
        (0, 3): X @ m.N.T,  # Υ14
        (3, 3): -mu_i * np.eye(qu),  # Υ44 = −μ_i I
        (1, 4): R2 @ m.M,  # Υ25
        (4, 4): -(1.0 / mu_i) * np.eye(qu),  # Υ55 = −μ_i⁻¹ I
        (1, 5): R2 @ m.B,  # Υ26
        (5, 5): -np.eye(1),  # Υ66 = −I
    }
    for k, (j, sq) in enumerate(row.schur):
        u[(0, 6 + k)] = sq * X  # Υ17 = [√λij X_i]
        u[(6 + k, 6 + k)] = -v.X[j]  # Υ77 = −diag(X_j)
    z = len(sizes) - 1
    u[(0, z)] = X @ m.C1.T  # Υ18
    u[(1, z)] = m.C2.T  # Υ28
    u[(z, z)] = -np.eye(p)  # Υ88
    return sym_bmat(sizes, u)


def decay_blocks(system: MJSystem, v: Vars, mu_i: Sequence[float], alpha_x: float,
                 alpha_o: float) -> list[Block]:
    """The principal sub-blocks of the decay-region Ψ_i, named on their own (see module doc)."""
    out: list[Block] = []
    for i, m in enumerate(system.modes):
        if alpha_o > 0:
            obs = he(v.P2 @ m.W + v.R2 @ m.B @ m.V) + 2.0 * alpha_o * v.P2
            out.append(Block(f"observer decay region mode {i + 1}: He(P2(W+LBV)) + "
                             f"2*{alpha_o:.6g}*P2", obs, -1))
        if alpha_x > 0:
            row = rate_row(system.rates, i)
            cl = upsilon11(m, row, v.X[i], v.S[i], v.R1[i], mu_i[i]) + 2.0 * alpha_x * v.X[i]
            out.append(Block(f"closed-loop decay region mode {i + 1}: Upsilon11 + "
                             f"2*{alpha_x:.6g}*X1", cl, -1))
    return out


def blocks(system: MJSystem, v: Vars, gamma_sq: Any, mu_i: Sequence[float],
           alpha_x: float = 0.0, alpha_o: float = 0.0) -> list[Block]:
    """All conditions of Theorem 4: (44), (45), (46) and X1i ≻ 0, P2 ≻ 0; with α_x, α_o > 0
    Ψ_i carries the decay regions and their sub-blocks are listed too."""
    out = unknown_rate_blocks(system, v, "eq. 44", "eq. 45")
    tag = "" if not (alpha_x or alpha_o) else " + decay regions"
    out += [Block(f"Psi_{i + 1} (eq. 46{tag})",
                  psi(system, i, v, gamma_sq, mu_i[i], alpha_x, alpha_o), -1)
            for i in range(system.s)]
    out += decay_blocks(system, v, mu_i, alpha_x, alpha_o)
    return out + positivity_blocks(system, v)


def synthesize(
    system: MJSystem,
    *,
    gamma: float | None = 1.0,
    mu_i: Sequence[float] | None = None,
    eps: float = EPSILON,
    max_gain: float | None = None,
    max_observer_gain: float | None = None,
    solver: str = "clarabel",
    alpha_x: float = 0.0,
    alpha_o: float = 0.0,
) -> SynthesisResult:
    """Theorem 4 gains; ``gamma=None`` minimises γ² (report the achieved γ); α_x, α_o (1/s):
    closed-loop and observer decay regions."""
    mu = [1.0] * system.s if mu_i is None else [float(x) for x in mu_i]
    if gamma is None:
        gsq: Any = cp.Variable(nonneg=True, name="gamma_sq")
        objective = cp.Minimize(gsq)
        kind = "minimize gamma^2"
    else:
        gsq = float(gamma) ** 2
        objective = cp.Minimize(0)
        kind = "feasibility"
    v = make_vars(system, gamma_sq=gsq)
    return run_synthesis(
        system, theorem=4, v=v,
        build=lambda w: blocks(system, w, w.gamma_sq, mu, alpha_x, alpha_o),
        objective=objective, eps=eps, solver=solver, max_gain=max_gain,
        max_observer_gain=max_observer_gain, mu_i=mu, objective_kind=kind,
        closed_loop_decay=float(alpha_x), observer_decay=float(alpha_o),
    )


#: What :func:`maximize_decay` can push: the observer's α_o, the closed loop's α_x, or both
#: (one α for both).
DECAY_TARGETS = ("observer", "closed-loop", "both")


def maximize_decay(
    system: MJSystem,
    target: str,
    *,
    gamma: float | None = 1.0,
    mu_i: Sequence[float] | None = None,
    eps: float = EPSILON,
    max_gain: float | None = None,
    max_observer_gain: float | None = None,
    solver: str = "clarabel",
    alpha_x: float = 0.0,
    alpha_o: float = 0.0,
    upper: float = 50.0,
    rel_tol: float = 0.01,
    check: Any = None,
) -> SynthesisResult:
    """The largest decay rate α of ``target`` (1/s) for which the Theorem-4 LMIs with decay
    regions are feasible within the gain bounds, by bisection on α (feasibility is monotone:
    a region for α contains the one for any α' > α). The other rate stays at the given
    ``alpha_x`` / ``alpha_o``. Returns the certified result at the best α found (bisection
    stops when the bracket is within ``rel_tol`` of α); ``objective_kind`` records the bracket.
    ``check`` (for interrupts) is called between solves."""
    if target not in DECAY_TARGETS:
        raise ValueError(f"unknown decay target {target!r}")

    def at(a: float) -> SynthesisResult:
        ax = a if target in ("closed-loop", "both") else alpha_x
        ao = a if target in ("observer", "both") else alpha_o
        return synthesize(system, gamma=gamma, mu_i=mu_i, eps=eps, max_gain=max_gain,
                          max_observer_gain=max_observer_gain, solver=solver,
                          alpha_x=ax, alpha_o=ao)

    best = at(0.0)
    if not best.ok:
        return best  # not even the plain problem: report its failure
    lo, hi = 0.0, float(upper)
    top = at(hi)
    if top.ok:
        best, lo = top, hi
    else:
        solves = 2
        while hi - lo > rel_tol * max(lo, 1e-2) and solves < 40:
            if check is not None:
                check()
            mid = 0.5 * (lo + hi)
            r = at(mid)
            solves += 1
            if r.ok:
                best, lo = r, mid
            else:
                hi = mid
    best.objective_kind = (f"maximize {target} decay by bisection: feasible at {lo:.6g}, "
                           f"infeasible at {hi:.6g} 1/s" if lo < upper
                           else f"maximize {target} decay: feasible at the upper limit {upper:g}")
    best.decay_bracket = (lo, hi)
    return best
