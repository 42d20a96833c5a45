"""Theorem 2 (stability without d̃, σ-modified adaptive law), eqs. (33)–(35).

Given λ, q, μ_i > 0, find τ_i > 0, μ > 0, Q ≻ 0, X1i ≻ 0, S_i = S_iᵀ, R1i, P2 ≻ 0, R2 with

- (33) [[S_i, X_i], [X_i, −X_j]] ⪯ 0 for j ∈ S_uk^i, j ≠ i,
- (34) X_i + S_i ⪰ 0 when λii is unknown,
- (35) Ψ_i ≺ 0 over the blocks (x | e_ω | θ | N | M | θ-coupling | X_j), i.e. Theorem 4's Ψ_i
  without the d̃ and z blocks, with q X_i added to Π11, q P2 to Π22, the θ block
  (λ τ_i − μ) I + q Q and Π66 = −τ_i I.

Choices (the paper gives λ = μ_i = 1 but not q):

- q = :data:`Q_DECAY` = 0.1 (1/s), the decay rate in A V ≤ −q V + p (eq. 30). It is feasible
  for both examples with and without a gain bound κ = 10 (q = 0.5 is not feasible for the arm
  with κ = 10; q = 1 not for Example 1 with κ = 10). Override with ``--q`` or ``q`` in the
  scenario's [synthesis] table.
- Q = Q·I is a scalar: the θ block is decoupled from the rest of Ψ_i, so a matrix Q gains
  nothing (the condition only involves λmax(Q)).
- The problem is solved as a pure feasibility problem, like the paper (objective 0; the
  interior-point solver returns a well-centred point: for Example 1 μ ≈ 48, Q ≈ 19, the same
  order as the paper's μ = 82.76, Q = 75.63). Minimising μ instead is degenerate: it drives
  τ_i, P2 and R2 to the ε-margin (an observer LMI satisfied only at round-off level).
- λ bounds ‖ξ(x)‖² (Assumption 1, used in eq. 23): λ = 1 holds for a normalised RBF network
  (Σ ξ_j = 1); for an unnormalised one it is conservative only if ‖ξ‖² ≤ 1 on the state set.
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
    he,
    is_expr,
    make_vars,
    positivity_blocks,
    rate_row,
    sym_bmat,
    unknown_rate_blocks,
    upsilon11,
)
from arm_testbed.synthesis.lmi_solve import run_synthesis

#: Default decay rate q (1/s) of Theorem 2 (not given by the paper).
Q_DECAY = 0.1
#: Default λ (paper: 1).
LAMBDA = 1.0


def psi(system: MJSystem, i: int, v: Vars, mu_i: float, lam: float, q: float) -> Any:
    """Ψ_i of eq. (35)."""
    m = system.modes[i]
    row = rate_row(system.rates, i)
    n, r = system.n, system.r
    X, S, R1, P2, R2 = v.X[i], v.S[i], v.R1[i], v.P2, v.R2
    qu = m.M.shape[1]
    sizes = [n, r, 1, qu, qu, 1] + [n] * len(row.schur)
    one = np.eye(1)
    u: dict[tuple[int, int], Any] = {
        (0, 0): upsilon11(m, row, X, S, R1, mu_i, q=q),  # Π11 (+ q X_i)
        (0, 1): m.B @ m.V + mu_i * (m.M @ m.M.T) @ R2.T,  # Π12
        (1, 1): he(P2 @ m.W + R2 @ m.B @ m.V) + q * P2,  # Π22
        (2, 2): (lam * v.tau[i] - v.mu + q * v.Q) * one,  # Π33 = (λτ_i − μ)I + qQ
        (0, 3): X @ m.N.T,  # Π14
        (3, 3): -mu_i * np.eye(qu),  # Π44 = −μ_i I
        (1, 4): R2 @ m.M,  # Π25
        (4, 4): -(1.0 / mu_i) * np.eye(qu),  # Π55 = −μ_i⁻¹ I
        (1, 5): R2 @ m.B,  # Π26
        (5, 5): -v.tau[i] * one,  # Π66 = −τ_i I
    }
    for k, (j, sq) in enumerate(row.schur):
        u[(0, 6 + k)] = sq * X  # Π17 = [√λij X_i]
        u[(6 + k, 6 + k)] = -v.X[j]  # Π77 = −diag(X_j)
    return sym_bmat(sizes, u)


def blocks(system: MJSystem, v: Vars, mu_i: Sequence[float], lam: float, q: float
           ) -> list[Block]:
    """All conditions of Theorem 2: (33), (34), (35), X1i, P2, τ_i, μ, Q ≻ 0."""
    out = unknown_rate_blocks(system, v, "eq. 33", "eq. 34")
    out += [Block(f"Psi_{i + 1} (eq. 35)", psi(system, i, v, mu_i[i], lam, q), -1)
            for i in range(system.s)]
    out += positivity_blocks(system, v)
    out += [Block(f"tau_{i + 1} > 0", t * np.eye(1), +1, domain=True)
            for i, t in enumerate(v.tau)]
    for name, x in (("mu > 0", v.mu), ("Q > 0", v.Q)):
        if is_expr(x) or x is not None:
            out.append(Block(name, x * np.eye(1), +1, domain=True))
    return out


def synthesize(
    system: MJSystem,
    *,
    lam: float = LAMBDA,
    q: float = Q_DECAY,
    mu_i: Sequence[float] | None = None,
    eps: float = EPSILON,
    max_gain: float | None = None,
    max_observer_gain: float | None = None,
    solver: str = "clarabel",
) -> SynthesisResult:
    """Theorem 2 gains K_i, L and the adaptive-law parameters μ, Q (feasibility problem)."""
    mu = [1.0] * system.s if mu_i is None else [float(x) for x in mu_i]
    v = make_vars(system, theorem2=True)
    objective = cp.Minimize(0)

    def build(w: Vars) -> list[Block]:
        return blocks(system, w, mu, lam, q)

    return run_synthesis(
        system, theorem=2, v=v, build=build, objective=objective, eps=eps, solver=solver,
        max_gain=max_gain, max_observer_gain=max_observer_gain,
        mu_i=mu, lam=lam, q=q, objective_kind="feasibility",
    )
