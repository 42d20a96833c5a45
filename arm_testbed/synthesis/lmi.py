"""Shared pieces of the LMI synthesis (Theorems 2 and 4) and of the gain checker.

Every condition of a theorem is a named :class:`Block`: a symmetric matrix that must be
negative definite (``sign = -1``, e.g. Ψ_i ≺ 0 of eq. 46) or positive definite
(``sign = +1``, e.g. X1i ≻ 0). The *same* builder functions produce the blocks from cvxpy
variables (to impose them) and from plain numpy arrays (to re-check a solution): a solution is
accepted only when the solver reports ``optimal`` **and** the numpy eigenvalues of every block
have the right sign (:func:`recheck`).

Strictness margins. A strict LMI ``F ≺ 0`` is imposed as ``F ⪯ −εI`` and ``F ≻ 0`` as
``F ⪰ εI`` with ε = :data:`EPSILON` (1e-6, absolute, in the units of the block) unless the user
gives another value. The paper's non-strict conditions (33)/(44) ``≤ 0`` and (34)/(45) ``≥ 0``
get the same margin (harmless, and it keeps the a-posteriori check away from round-off).
The *margin* of a block is ``−λmax`` (negative-definite blocks) or ``λmin`` (positive-definite
blocks): positive means satisfied.

Gain bounds (``--max-gain κ``). With K_i = R1i X1i⁻¹ and a scalar β_i,

    X1i ⪰ β_i I   and   [[κ² β_i I, R1i], [R1iᵀ, X1i]] ⪰ 0
    ⇒  K_i K_iᵀ = R1i X1i⁻² R1iᵀ ⪯ β_i⁻¹ R1i X1i⁻¹ R1iᵀ ⪯ κ² I,  i.e. ‖K_i‖₂ ≤ κ,

and with L = P2⁻¹ R2 and a scalar β_L,

    P2 ⪰ β_L I   and   [[P2, R2], [R2ᵀ, κ_L² β_L I]] ⪰ 0   ⇒   ‖L‖₂ ≤ κ_L.

Both pairs are linear in (β, X or P2, R), so the problem stays an LMI; the bound is
conservative by at most the condition number of X1i (or P2).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import cvxpy as cp
import numpy as np

from arm_testbed.model.markov import RateMatrix
from arm_testbed.model.system import MJSystem, Mode

#: Default strictness margin ε of ``≺ 0`` / ``≻ 0`` (absolute).
EPSILON = 1e-6
#: Solvers the synthesis accepts, by CLI name.
SOLVERS = {"clarabel": cp.CLARABEL, "scs": cp.SCS}
#: Relative round-off tolerance of the numpy re-check (times the block's norm).
RECHECK_RTOL = 1e-12


# -- named blocks -------------------------------------------------------------------------
@dataclass(frozen=True)
class Block:
    """One condition: ``matrix ≺ 0`` (sign −1) or ``matrix ≻ 0`` (sign +1)."""

    name: str  # e.g. "Psi_2 (eq. 46)"
    matrix: Any  # symmetric by construction; cvxpy Expression or numpy array
    sign: int
    domain: bool = False  # a variable's domain (X1i ≻ 0, ...): never relaxed by diagnose()


def is_expr(x: Any) -> bool:
    return isinstance(x, cp.Expression)


def he(z: Any) -> Any:
    """He(Z) = Z + Zᵀ."""
    return z + z.T


def hcat(parts: Sequence[Any]) -> Any:
    """Horizontal concatenation of numpy arrays and/or cvxpy expressions."""
    if any(is_expr(p) for p in parts):
        return cp.hstack(list(parts))
    return np.hstack([np.asarray(p, dtype=float) for p in parts])


def sym_bmat(sizes: Sequence[int], upper: dict[tuple[int, int], Any]) -> Any:
    """Symmetric block matrix from its upper triangle (diagonal included); absent blocks are 0."""
    k = len(sizes)
    rows = []
    for a in range(k):
        row = []
        for b in range(k):
            if a <= b and (a, b) in upper:
                blk = upper[(a, b)]
            elif a > b and (b, a) in upper:
                blk = upper[(b, a)].T
            else:
                blk = np.zeros((sizes[a], sizes[b]))
            if not is_expr(blk):
                blk = np.asarray(blk, dtype=float).reshape(sizes[a], sizes[b])
            row.append(blk)
        rows.append(row)
    if any(is_expr(b) for row in rows for b in row):
        return cp.bmat(rows)
    return np.block(rows)


def symmetrize(m: Any) -> Any:
    return 0.5 * (m + m.T)


# -- the partially known transition-rate matrix --------------------------------------------
@dataclass(frozen=True)
class RateRow:
    """What row i of the TRM contributes to mode i's conditions (0-based indices)."""

    lam_ii: float | None  # λii when known (enters Υ11 as λii X_i), else None
    s_coef: float  # Σ_{j∈S_k^i} λij, the coefficient of S_i in Υ11 (0 for a fully known row)
    schur: list[tuple[int, float]]  # (j, √λij) for known j ≠ i with λij > 0: Υ17 and Υ77
    unknown_off: list[int]  # S_uk^i ∖ {i}: condition (44)/(33) for each
    diag_unknown: bool  # i ∈ S_uk^i: condition (45)/(34)


def rate_row(rates: RateMatrix, i: int) -> RateRow:
    known = rates.known_set(i)
    unknown = rates.unknown_set(i)
    lam = rates.known
    lam_ii = float(lam[i, i]) if i in known else None
    s_coef = 0.0 if not unknown else float(sum(lam[i, j] for j in known))
    schur = [(j, math.sqrt(float(lam[i, j]))) for j in known if j != i and lam[i, j] > 0]
    return RateRow(
        lam_ii=lam_ii,
        s_coef=s_coef,
        schur=schur,
        unknown_off=[j for j in unknown if j != i],
        diag_unknown=i in unknown,
    )


# -- decision variables ---------------------------------------------------------------------
@dataclass
class Vars:
    """Decision variables (cvxpy) or their values (numpy); see docs/paper.md §3.

    X[i] = X1i (n×n), S[i] (n×n, symmetric), R1[i] = K_i X1i (1×n), P2 (r×r), R2 = P2 L (r×n),
    gamma_sq = γ² (Theorem 4), tau[i] = τ_i, mu = μ (σ-modification), Q (scalar; Theorem 2).
    """

    X: list[Any]
    S: list[Any]
    R1: list[Any]
    P2: Any
    R2: Any
    gamma_sq: Any = None
    tau: list[Any] = field(default_factory=list)
    mu: Any = None
    Q: Any = None


def make_vars(system: MJSystem, *, K: np.ndarray | None = None, L: np.ndarray | None = None,
              theorem2: bool = False, gamma_sq: Any = None) -> Vars:
    """cvxpy variables; with K (and/or L) fixed, R1i = K_i X1i and R2 = P2 L are linear."""
    n, r, s = system.n, system.r, system.s
    X = [cp.Variable((n, n), symmetric=True, name=f"X1_{i + 1}") for i in range(s)]
    S = [cp.Variable((n, n), symmetric=True, name=f"S_{i + 1}") for i in range(s)]
    if K is None:
        R1 = [cp.Variable((1, n), name=f"R1_{i + 1}") for i in range(s)]
    else:
        R1 = [np.asarray(K[i : i + 1], dtype=float) @ X[i] for i in range(s)]
    P2 = cp.Variable((r, r), symmetric=True, name="P2")
    R2 = cp.Variable((r, n), name="R2") if L is None else P2 @ np.asarray(L, dtype=float)
    v = Vars(X=X, S=S, R1=R1, P2=P2, R2=R2, gamma_sq=gamma_sq)
    if theorem2:
        v.tau = [cp.Variable(name=f"tau_{i + 1}") for i in range(s)]
        v.mu = cp.Variable(name="mu")
        v.Q = cp.Variable(name="Q")
    return v


def _val(x: Any) -> Any:
    if x is None:
        return None
    if is_expr(x):
        v = x.value
        if v is None:
            return None
        v = np.asarray(v, dtype=float)
        return float(v) if v.ndim == 0 else v
    return x


def numeric_vars(v: Vars, K: np.ndarray, L: np.ndarray) -> Vars:
    """Values of the solved variables, with R1i = K_i X1i and R2 = P2 L recomputed from the
    recovered gains (so that the re-check is of the gains actually written)."""
    X = [symmetrize(_val(x)) for x in v.X]
    S = [_val(s) for s in v.S]  # None when S_i enters no condition (fully known row)
    P2 = symmetrize(_val(v.P2))
    return Vars(
        X=X,
        S=[np.zeros_like(x) if s is None else symmetrize(s) for s, x in zip(S, X, strict=True)],
        R1=[K[i : i + 1] @ X[i] for i in range(len(X))],
        P2=P2,
        R2=P2 @ L,
        gamma_sq=_val(v.gamma_sq),
        tau=[_val(t) for t in v.tau],
        mu=_val(v.mu),
        Q=_val(v.Q),
    )


def recover_gains(v: Vars) -> tuple[np.ndarray, np.ndarray]:
    """K_i = R1i X1i⁻¹, L = P2⁻¹ R2 from solved variables; K is (s, n), L is (r, n)."""
    K = np.vstack([np.linalg.solve(symmetrize(_val(x)), np.asarray(_val(r1)).T).T
                   for x, r1 in zip(v.X, v.R1, strict=True)])
    L = np.linalg.solve(symmetrize(_val(v.P2)), np.asarray(_val(v.R2)))
    return K, L


# -- condition pieces common to Theorems 2 and 4 --------------------------------------------
def unknown_rate_blocks(system: MJSystem, v: Vars, eq_off: str, eq_diag: str) -> list[Block]:
    """(44)/(33): [[S_i, X_i], [X_i, −X_j]] ⪯ 0 for j ∈ S_uk^i, j ≠ i;
    (45)/(34): X_i + S_i ⪰ 0 when λii is unknown."""
    n = system.n
    out: list[Block] = []
    for i in range(system.s):
        row = rate_row(system.rates, i)
        for j in row.unknown_off:
            m = sym_bmat([n, n], {(0, 0): v.S[i], (0, 1): v.X[i], (1, 1): -v.X[j]})
            out.append(Block(f"unknown-rate condition mode {i + 1}, j = {j + 1} ({eq_off})", m, -1))
        if row.diag_unknown:
            out.append(Block(f"X1_{i + 1} + S_{i + 1} ({eq_diag})", v.X[i] + v.S[i], +1))
    return out


def upsilon11(m: Mode, row: RateRow, X: Any, S: Any, R1: Any, mu_i: float, q: float = 0.0) -> Any:
    """Υ11 (eq. 46) / Π11 (eq. 35): He(A X + B R1) + λii X (λii known) + Σ_{S_k^i} λij S
    + μ_i M Mᵀ (+ q X for Theorem 2)."""
    out = he(m.A @ X + m.B @ R1) + mu_i * (m.M @ m.M.T)
    if row.lam_ii is not None and row.lam_ii != 0.0:
        out = out + row.lam_ii * X
    if row.s_coef != 0.0:
        out = out + row.s_coef * S
    if q:
        out = out + q * X
    return out


def positivity_blocks(system: MJSystem, v: Vars) -> list[Block]:
    """X1i ≻ 0, P2 ≻ 0."""
    out = [Block(f"X1_{i + 1} > 0", v.X[i], +1, domain=True) for i in range(system.s)]
    out.append(Block("P2 > 0", v.P2, +1, domain=True))
    return out


def gain_bound_constraints(v: Vars, max_gain: float | None,
                           max_observer_gain: float | None) -> list[cp.Constraint]:
    """‖K_i‖₂ ≤ κ and ‖L‖₂ ≤ κ_L through the convex bounds in the module docstring."""
    cons: list[cp.Constraint] = []
    if max_gain is not None:
        for X, R1 in zip(v.X, v.R1, strict=True):
            n = X.shape[0]
            beta = cp.Variable(nonneg=True)
            cons.append(X - beta * np.eye(n) >> 0)
            big = cp.bmat([[max_gain**2 * beta * np.eye(1), R1], [R1.T, X]])
            cons.append(symmetrize(big) >> 0)
    if max_observer_gain is not None:
        r, n = v.R2.shape
        beta = cp.Variable(nonneg=True)
        cons.append(v.P2 - beta * np.eye(r) >> 0)
        big = cp.bmat([[v.P2, v.R2], [v.R2.T, max_observer_gain**2 * beta * np.eye(n)]])
        cons.append(symmetrize(big) >> 0)
    return cons


def to_constraints(blocks: Sequence[Block], eps: float, slacks: Sequence[Any] | None = None
                   ) -> list[cp.Constraint]:
    """``≺ 0`` as ``⪯ −εI`` and ``≻ 0`` as ``⪰ εI``; with a slack t_b per block:
    ``⪯ (t_b − ε)I`` and ``⪰ (ε − t_b)I`` (``None`` entries: not relaxed)."""
    cons = []
    for idx, b in enumerate(blocks):
        if not is_expr(b.matrix):
            continue  # a constant block (e.g. μ fixed by the checker): re-checked in numpy
        k = b.matrix.shape[0]
        t = None if slacks is None else slacks[idx]
        shift = eps if t is None else eps - t
        sym = symmetrize(b.matrix)
        if b.sign < 0:
            cons.append(sym << -shift * np.eye(k))
        else:
            cons.append(sym >> shift * np.eye(k))
    return cons


# -- a-posteriori check in plain numpy --------------------------------------------------------
@dataclass(frozen=True)
class Recheck:
    margins: dict[str, float]  # block name -> margin (> 0: satisfied)
    failing: list[str]

    @property
    def ok(self) -> bool:
        return not self.failing

    @property
    def min_margin(self) -> float:
        return min(self.margins.values()) if self.margins else math.inf

    @property
    def worst(self) -> str:
        return min(self.margins, key=self.margins.__getitem__)


def block_margin(b: Block) -> float:
    m = np.asarray(b.matrix, dtype=float)
    if not np.all(np.isfinite(m)):
        return -math.inf
    eig = np.linalg.eigvalsh(symmetrize(m))
    return float(-eig.max()) if b.sign < 0 else float(eig.min())


def recheck(blocks: Sequence[Block]) -> Recheck:
    """Eigenvalues of every block in numpy: λmax < 0 for ≺ 0, λmin > 0 for ≻ 0 (beyond
    round-off, RECHECK_RTOL × ‖block‖)."""
    margins: dict[str, float] = {}
    failing: list[str] = []
    for b in blocks:
        mg = block_margin(b)
        margins[b.name] = mg
        scale = float(np.linalg.norm(np.asarray(b.matrix, dtype=float), 2)) if math.isfinite(mg) \
            else 1.0
        if not mg > RECHECK_RTOL * max(1.0, scale):
            failing.append(b.name)
    return Recheck(margins=margins, failing=failing)


def check_gain_norms(K: np.ndarray, L: np.ndarray, max_gain: float | None,
                     max_observer_gain: float | None) -> list[str]:
    """Names of violated gain bounds (‖K_i‖₂ ≤ κ, ‖L‖₂ ≤ κ_L), checked on the gains."""
    bad = []
    tol = 1e-6
    if max_gain is not None:
        for i, k in enumerate(K):
            if np.linalg.norm(k) > max_gain * (1 + tol):
                bad.append(f"gain bound ||K_{i + 1}|| <= {max_gain:g}")
    if max_observer_gain is not None and np.linalg.norm(L, 2) > max_observer_gain * (1 + tol):
        bad.append(f"gain bound ||L|| <= {max_observer_gain:g}")
    return bad


# -- results -----------------------------------------------------------------------------
@dataclass
class SynthesisResult:
    """A certified gain set (or why there is none)."""

    theorem: int
    status: str
    K: np.ndarray | None  # (s, n)
    L: np.ndarray | None  # (r, n)
    X1: np.ndarray | None  # (s, n, n)
    P2: np.ndarray | None
    S: np.ndarray | None = None  # (s, n, n); zeros where S_i enters no condition
    gamma: float | None = None  # achieved γ (Theorem 4)
    solve_s: float = 0.0
    solver: str = ""
    epsilon: float = EPSILON
    margins: dict[str, float] = field(default_factory=dict)
    failing: list[str] = field(default_factory=list)
    mu_i: list[float] = field(default_factory=list)
    max_gain: float | None = None
    max_observer_gain: float | None = None
    objective_kind: str = "feasibility"
    lam: float | None = None  # Theorem 2: λ
    q: float | None = None  # Theorem 2: q
    mu: float | None = None  # Theorem 2: σ-modification μ
    Q: float | None = None  # Theorem 2: adaptation gain Q (scalar, Q·I)
    tau: list[float] = field(default_factory=list)
    detail: str = ""
    closed_loop_decay: float = 0.0  # α_x imposed by the decay region (1/s; 0: none)
    observer_decay: float = 0.0  # α_o imposed by the decay region (1/s; 0: none)
    decay_bracket: tuple[float, float] | None = None  # bisection: (feasible, infeasible) α
    certified_set: dict[str, Any] | None = None  # a saturation-aware set (invariant_set.py)

    @property
    def ok(self) -> bool:
        return self.status == "optimal" and not self.failing and self.K is not None

    @property
    def min_margin(self) -> float | None:
        return min(self.margins.values()) if self.margins else None


def hurwitz_report(system: MJSystem, K: np.ndarray, L: np.ndarray) -> dict[str, list]:
    """Eigenvalues of A_i + B_i K_i and of W_i + L B_i V_i, and whether each is Hurwitz."""
    cl, ob = [], []
    for i, m in enumerate(system.modes):
        cl.append(np.linalg.eigvals(m.A + m.B @ K[i : i + 1]))
        ob.append(np.linalg.eigvals(m.W + L @ m.B @ m.V))
    return {
        "closed_loop_eig": cl,
        "observer_eig": ob,
        "closed_loop_hurwitz": [bool(np.all(e.real < 0)) for e in cl],
        "observer_hurwitz": [bool(np.all(e.real < 0)) for e in ob],
    }
