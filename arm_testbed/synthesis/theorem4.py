"""Theorem 4 (H∞ composite design), eqs. (44)–(46), for a partially known TRM.

Given γ > 0 and μ_i > 0, find X1i ≻ 0, S_i = S_iᵀ, R1i, P2 ≻ 0, R2 with, for every mode i,

- (44) [[S_i, X_i], [X_i, −X_j]] ⪯ 0 for j ∈ S_uk^i, j ≠ i,
- (45) X_i + S_i ⪰ 0 when λii is unknown,
- (46) Ψ_i ≺ 0 over the blocks (x | e_ω | d̃ = [δ*, d1, d2, d3] | N | M | θ | X_j | z),

with the √λij Schur block of READING.md §3 (the extracted text prints λij). Gains:
K_i = R1i X1i⁻¹, L = P2⁻¹ R2. μ_i is *given*, so Ψ_i is linear in the variables.

Two modes: feasibility at a prescribed γ (the paper's way; objective 0), or γ² as a variable
to minimise (``gamma=None``). Unbounded γ-minimisation drives the gains to very large values;
combine it with ``max_gain`` (see :mod:`arm_testbed.synthesis.lmi` for how the bounds are
formed). The same :func:`blocks` builder serves the synthesis, the numpy re-check and the
checker (K, L fixed).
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
    run_synthesis,
    sym_bmat,
    unknown_rate_blocks,
    upsilon11,
)


def psi(system: MJSystem, i: int, v: Vars, gamma_sq: Any, mu_i: float) -> Any:
    """Ψ_i of eq. (46) (symmetric; cvxpy expression or numpy array)."""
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
        (0, 0): upsilon11(m, row, X, S, R1, mu_i),  # Υ11
        (0, 1): m.B @ m.V + mu_i * (m.M @ m.M.T) @ R2.T,  # Υ12
        (0, 2): np.hstack([m.B, m.E, np.zeros((n, d2)), m.B]),  # Υ13
        (1, 1): he(P2 @ m.W + R2 @ m.B @ m.V),  # Υ22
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


def blocks(system: MJSystem, v: Vars, gamma_sq: Any, mu_i: Sequence[float]) -> list[Block]:
    """All conditions of Theorem 4: (44), (45), (46) and X1i ≻ 0, P2 ≻ 0."""
    out = unknown_rate_blocks(system, v, "eq. 44", "eq. 45")
    out += [Block(f"Psi_{i + 1} (eq. 46)", psi(system, i, v, gamma_sq, mu_i[i]), -1)
            for i in range(system.s)]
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
) -> SynthesisResult:
    """Theorem 4 gains; ``gamma=None`` minimises γ² (report the achieved γ)."""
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
        system, theorem=4, v=v, build=lambda w: blocks(system, w, w.gamma_sq, mu),
        objective=objective, eps=eps, solver=solver, max_gain=max_gain,
        max_observer_gain=max_observer_gain, mu_i=mu, objective_kind=kind,
    )
