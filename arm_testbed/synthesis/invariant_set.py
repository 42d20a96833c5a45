"""Saturation-aware invariant sets of the composite loop: one ellipsoid for every mode.

State z = (x, e_ω) ∈ R^{n+r} (e_ω = ω − ω̂, the observer error). With the command
u = [K_i V_i] z − c, c = d0 + θ̂ᵀξ, |c| ≤ c̄ (:mod:`arm_testbed.synthesis.compensation`), and
r = f − θ̂ᵀξ the matched residual, the loop is (controllers/README.md, "Certified sets")

    ẋ = (A_i + ΔA_i) x + B_i (sat(u) + c) + B_i (f − θ̂ᵀξ) + E_i d1
    ė = (W_i + L B_i V_i) e + L ΔA_i x + L B_i (f − θ̂ᵀξ) + L E_i d1 + G_i d2 (+ L B_i d3)

(the d3 = sat(u) − u term only when the observer is fed the command u).

Saturation, two conditions (``condition``):

- ``polytopic`` (Hu & Lin 2001, Ch. 7, with the auxiliary feedback H_i free): where
  |H_i z| ≤ ρ − c̄, sat(u) + c ∈ co{[K_i V_i] z, H_i z}; the vertices (K and H) enter the
  decrease condition, and ε(X⁻¹, 1) ⊂ {|H_i z| ≤ ρ − c̄} is [[(ρ−c̄)², Y_i], [Y_iᵀ, X]] ≻ 0
  with Y_i = H_i X.
- ``sector`` (generalised sector condition, Tarbouriech et al. 2011, Lemma 1.6): with
  ψ = dz(u) the dead zone, sat(u) + c = [K_i V_i] z − ψ, and ψ (ψ − G_i z) ≤ 0 where
  |([K_i V_i] − G_i) z| ≤ ρ − c̄; the S-procedure multiplier T_i = S_i⁻¹ > 0 and Z_i = G_i X.

Gravity and f as sectors in x1: on the arm d1 = sin x1 = φ x1, φ ∈ [sin a / a, 1] while
|x1| ≤ a; f = x1 sin x2 = ψ x1, ψ ∈ [−sin b, sin b] while |x2| ≤ b (sin x1 and x1² likewise).
The set is kept inside |x1| < a, |x2| < b. Bounded inputs w_k (|θ̂ᵀξ| + sup|f| for a bounded f,
d2, a non-gravity d1) enter by the S-procedure V̇ + αV − Σ α_k w_k²/w̄_k² ≤ 0 with Σ α_k ≤ α:
on the boundary V = 1, V̇ ≤ 0. ΔA = M F N (‖F‖ ≤ 1) by the usual multiplier μ_v.

One V(z) = zᵀX⁻¹z for every mode: a jump i → j does not change V, so the set is invariant
along **every** mode path (almost surely, not only in mean square), whatever the unknown rates.

Every condition is a named :class:`~arm_testbed.synthesis.lmi.Block` built by the same
function from cvxpy variables (to solve) and from numpy values (the re-check).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import cvxpy as cp
import numpy as np

from arm_testbed.model.system import MJSystem
from arm_testbed.synthesis import compensation
from arm_testbed.synthesis.lmi import (
    EPSILON,
    Block,
    _val,
    he,
    recheck,
    sym_bmat,
    symmetrize,
    to_constraints,
)
from arm_testbed.synthesis.lmi_solve import solve

CONDITIONS = ("polytopic", "sector")
#: Decay rates α (1/s) of the S-procedure tried, best containment kept.
ALPHAS = (0.01, 0.03, 0.1)
#: |x1| < a (rad), |x2| < b (rad/s) inside the set: the range of the gravity / f sectors.
X1_RANGE = 1.2
X2_RANGE = 0.6
#: Fixed-point iterations on the network bound (assumed → computed on the set).
NET_ITERATIONS = 6

CERTIFICATE = (
    "almost sure: for every mode path (one Lyapunov matrix for all modes, so a jump cannot "
    "leave the set; the unknown rates do not enter), z = (x, e_omega) starting in "
    "eps(X^-1, 1) stays in it while |F(t)| <= 1, |d2| <= its amplitude, theta_hat(0) = 0 and "
    "omega_hat(0) = 0; the compensation |d0 + theta_hat'xi| <= compensation_bound_Nm is part "
    "of it; continuous-time loop (the control period's sampling is not covered)")


@dataclass(frozen=True)
class SetSpec:
    """The data of the set conditions besides the decision variables (units: SI, N·m)."""

    system: MJSystem
    L: np.ndarray  # (r, n), fixed
    observer_applied: bool  # observer fed sat(u): no d3 in ė
    condition: str
    gravity: bool  # d1 = sin x1 (the arm)
    f_sector: tuple[float, float] | None  # f = ψ x1, ψ ∈ [lo, hi]
    f_needs_x2: bool  # the f sector holds only while |x2| < b
    f_bound: float  # sup|f| for a bounded f (else 0)
    d1_bound: float  # a non-gravity d1 signal's amplitude (0 on the arm)
    d2_bound: float
    d0_bar: float | None  # None: no bound on d0
    a: float = X1_RANGE
    b: float = X2_RANGE

    @property
    def m(self) -> int:
        return self.system.n + self.system.r


def spec_of(system: MJSystem, disturbances, L: np.ndarray, observer_input: str,
            condition: str = "polytopic", a: float = X1_RANGE, b: float = X2_RANGE) -> SetSpec:
    """:class:`SetSpec` from a system, its scenario's disturbances and the observer gain."""
    if condition not in CONDITIONS:
        raise ValueError(f"unknown saturation condition {condition!r}")
    f = disturbances.f
    sector, needs_x2, fb = None, False, 0.0
    if f.kind == "x1_sin_x2":
        s = 1.0 if b >= math.pi / 2 else math.sin(b)
        sector, needs_x2 = (-s, s), True
    elif f.kind == "x1_squared":
        sector = (-a, a)
    elif f.kind == "sin_x1":
        sector = (math.sin(a) / a, 1.0)
    elif f.kind != "zero":
        fb = f.bound if f.bound is not None else math.inf
    gravity = system.arm is not None
    d1b = 0.0 if gravity or disturbances.d1 is None else disturbances.d1.bound
    return SetSpec(system=system, L=np.asarray(L, dtype=float),
                   observer_applied=observer_input == "applied", condition=condition,
                   gravity=gravity, f_sector=sector, f_needs_x2=needs_x2, f_bound=fb,
                   d1_bound=d1b, d2_bound=disturbances.d2.bound,
                   d0_bar=compensation.d0_bound(system, disturbances.d2), a=a, b=b)


@dataclass
class SetVars:
    """X (m×m), KV[i] = [K_i V_i] X (1×m), Y[i] = H_i X or G_i X, S[i] (sector), one μ and
    one list of α_k per vertex, β (containment scale)."""

    X: Any
    KV: list[Any]
    Y: list[Any]
    S: list[Any]
    mu: list[Any]
    aw: list[list[Any]]
    beta: Any


def vertices(spec: SetSpec) -> list[tuple[int, str, float, float]]:
    """(mode, saturation vertex, φ, ψ) in a fixed order; saturation vertex "K", "H" (polytopic)
    or "sector"."""
    sat = ("K", "H") if spec.condition == "polytopic" else ("sector",)
    phis = (math.sin(spec.a) / spec.a, 1.0) if spec.gravity else (0.0,)
    psis = spec.f_sector if spec.f_sector is not None else (0.0,)
    return [(i, s, ph, ps) for i in range(spec.system.s) for s in sat for ph in phis
            for ps in psis]


def channels(spec: SetSpec, i: int) -> list[tuple[str, np.ndarray]]:
    """Bounded-input channels of mode i: (name, column of the z-dynamics)."""
    m = spec.system.modes[i]
    L = spec.L
    out = [("matched residual", np.vstack([m.B, L @ m.B]))]
    if spec.d2_bound > 0 and np.any(m.G):
        out.append(("d2", np.vstack([np.zeros((spec.system.n, 1)), m.G])))
    if spec.d1_bound > 0:
        out.append(("d1", np.vstack([m.E, L @ m.E])))
    return out


def channel_bounds(spec: SetSpec, nbar: float) -> dict[str, float]:
    return {"matched residual": nbar + spec.f_bound, "d2": spec.d2_bound, "d1": spec.d1_bound}


def make_vars(spec: SetSpec, K: np.ndarray | None) -> tuple[SetVars, dict[str, Any]]:
    """cvxpy variables. K given: X full; K None: X = diag(Xx, Xe), R_i = K_i Xx free
    (returned in the dict with Xx, Xe)."""
    sy = spec.system
    n, r, s, mdim = sy.n, sy.r, sy.s, spec.m
    extra: dict[str, Any] = {}
    if K is None:
        Xx = cp.Variable((n, n), symmetric=True, name="Xs_x")
        Xe = cp.Variable((r, r), symmetric=True, name="Xs_e")
        X = cp.bmat([[Xx, np.zeros((n, r))], [np.zeros((r, n)), Xe]])
        R = [cp.Variable((1, n), name=f"Rs_{i + 1}") for i in range(s)]
        KV = [cp.hstack([R[i], sy.modes[i].V @ Xe]) for i in range(s)]
        extra.update(Xx=Xx, Xe=Xe, R=R)
    else:
        X = cp.Variable((mdim, mdim), symmetric=True, name="Xs")
        KV = [np.hstack([K[i : i + 1], sy.modes[i].V]) @ X for i in range(s)]
    Y = [cp.Variable((1, mdim), name=f"Ys_{i + 1}") for i in range(s)]
    S = ([cp.Variable(name=f"Ss_{i + 1}") for i in range(s)] if spec.condition == "sector"
         else [])
    vs = vertices(spec)
    mu = [cp.Variable(name=f"mus_{k}") for k in range(len(vs))]
    aw = [[cp.Variable(name=f"aw_{k}_{j}") for j in range(len(channels(spec, v[0])))]
          for k, v in enumerate(vs)]
    return SetVars(X, KV, Y, S, mu, aw, cp.Variable(name="beta")), extra


def _e1(spec: SetSpec) -> np.ndarray:
    e = np.zeros((1, spec.m))
    e[0, 0] = 1.0
    return e


def decrease(spec: SetSpec, v: SetVars, k: int, vertex: tuple[int, str, float, float],
             alpha: Any, inv_wsq: dict[str, Any]) -> Any:
    """The vertex's decrease LMI (≺ 0), module docstring; symmetric."""
    i, sat, phi, psi = vertex
    sy = spec.system
    m = sy.modes[i]
    n, r, L = sy.n, sy.r, spec.L
    X = v.X
    cmd = 0.0 if spec.observer_applied else 1.0
    A0 = np.block([[m.A, np.zeros((n, r))], [np.zeros((r, n)), m.W + L @ m.B @ m.V]])
    sect = np.vstack([phi * m.E + psi * m.B, L @ (phi * m.E + psi * m.B)]) @ _e1(spec)
    Bsat = np.vstack([m.B, cmd * (L @ m.B)])  # sat(u) + c enters x (and e with u fed)
    Bkv = np.vstack([np.zeros((n, 1)), cmd * (L @ m.B)])  # − L B u in ė when fed u
    feed = v.Y[i] if sat == "H" else v.KV[i]
    AX = (A0 + sect) @ X + Bsat @ feed - Bkv @ v.KV[i]
    Mz = np.vstack([m.M, L @ m.M])
    Nz = np.hstack([m.N, np.zeros((m.N.shape[0], r))])
    q = Mz.shape[1]
    ch = channels(spec, i)
    Bw = np.hstack([c for _, c in ch])
    nw = Bw.shape[1]
    wdiag = [-v.aw[k][j] * inv_wsq[name] for j, (name, _) in enumerate(ch)]
    top = he(AX) + alpha * X + v.mu[k] * (Mz @ Mz.T)
    wblk = (cp.diag(cp.hstack(wdiag)) if any(isinstance(w, cp.Expression) for w in wdiag)
            else np.diag(np.asarray(wdiag, dtype=float)))
    if sat == "sector":  # rows (z | ψ | w | N)
        return sym_bmat([spec.m, 1, nw, q], {
            (0, 0): top, (0, 1): -Bsat * v.S[i] + v.Y[i].T, (1, 1): -2.0 * v.S[i] * np.eye(1),
            (0, 2): Bw, (2, 2): wblk, (0, 3): X @ Nz.T, (3, 3): -v.mu[k] * np.eye(q)})
    return sym_bmat([spec.m, nw, q], {  # rows (z | w | N)
        (0, 0): top, (0, 1): Bw, (1, 1): wblk, (0, 2): X @ Nz.T, (2, 2): -v.mu[k] * np.eye(q)})


def set_blocks(spec: SetSpec, v: SetVars, alpha: Any, budget_sq: Any, inv_wsq: dict[str, Any],
               points: np.ndarray) -> list[Block]:
    """Every condition of the set: decrease per vertex, level per mode, ranges, containment of
    β·p for every point p, and the multipliers' signs."""
    sy = spec.system
    out: list[Block] = [Block("Xs > 0 (certified set)", v.X, +1, domain=True)]
    vs = vertices(spec)
    for k, vert in enumerate(vs):
        i, sat, phi, psi = vert
        tag = f"mode {i + 1}, {sat} vertex, phi = {phi:.4g}, psi = {psi:.4g}"
        out.append(Block(f"set decrease ({tag})", decrease(spec, v, k, vert, alpha, inv_wsq),
                         -1))
        out.append(Block(f"set multiplier mu ({tag})", v.mu[k] * np.eye(1), +1, domain=True))
        rest = alpha - sum(v.aw[k]) if v.aw[k] else alpha
        out.append(Block(f"set S-procedure alpha - sum alpha_k ({tag})", rest * np.eye(1), +1))
    for i in range(sy.s):
        lim = v.Y[i] if spec.condition == "polytopic" else v.KV[i] - v.Y[i]
        what = "|H_i z|" if spec.condition == "polytopic" else "|(K_i V_i - G_i) z|"
        out.append(Block(f"set level mode {i + 1}: {what} <= rho - compensation",
                         sym_bmat([1, spec.m], {(0, 0): budget_sq * np.eye(1), (0, 1): lim,
                                                (1, 1): v.X}), +1))
        if spec.condition == "sector":
            out.append(Block(f"sector multiplier S_{i + 1} > 0", v.S[i] * np.eye(1), +1,
                             domain=True))
    e = np.zeros((spec.m, 1))
    e[0, 0] = 1.0
    if spec.gravity or spec.f_sector is not None:
        out.append(Block(f"set range |x1| < {spec.a:g}",
                         spec.a**2 * np.eye(1) - e.T @ v.X @ e, +1))
    if spec.f_needs_x2:
        e2 = np.zeros((spec.m, 1))
        e2[1, 0] = 1.0
        out.append(Block(f"set range |x2| < {spec.b:g}",
                         spec.b**2 * np.eye(1) - e2.T @ v.X @ e2, +1))
    for j, p in enumerate(np.atleast_2d(points)):
        col = p.reshape(-1, 1)
        out.append(Block(f"set contains beta * point {j + 1}",
                         sym_bmat([1, spec.m], {(0, 0): np.eye(1), (0, 1): v.beta * col.T,
                                                (1, 1): v.X}), +1))
    return out


@dataclass
class SetResult:
    """A certified set (or why there is none). X (m×m): ε(X⁻¹, 1) in z = (x, e_ω)."""

    ok: bool
    condition: str
    status: str
    X: np.ndarray | None = None
    beta: float | None = None
    alpha: float | None = None
    aux: list[list[float]] = field(default_factory=list)  # H_i or G_i (1×m each)
    multipliers: list[float] = field(default_factory=list)  # sector T_i = S_i⁻¹
    d0_bound: float | None = None
    network_bound: float | None = None  # assumed in the conditions
    network_bound_on_set: float | None = None  # computed on the result (≤ assumed)
    f_bound: float = 0.0
    budget: float | None = None
    margins: dict[str, float] = field(default_factory=dict)
    failing: list[str] = field(default_factory=list)
    detail: str = ""
    x_range: tuple[float, float] = (X1_RANGE, X2_RANGE)

    @property
    def compensation_bound(self) -> float | None:
        if self.d0_bound is None or self.network_bound is None:
            return None
        return self.d0_bound + self.network_bound

    @property
    def P_x(self) -> np.ndarray | None:
        """The projection onto x: {x : xᵀ (X_xx)⁻¹ x ≤ 1} ⊇ the x's of the set."""
        if self.X is None:
            return None
        n = self.X.shape[0] - (self.X.shape[0] // 2)
        return np.linalg.inv(symmetrize(self.X[:n, :n]))

    def contains(self, z: np.ndarray) -> bool:
        if self.X is None:
            return False
        z = np.asarray(z, dtype=float)
        return bool(z @ np.linalg.solve(self.X, z) <= 1.0)

    def as_dict(self, kind_names: Sequence[str] = ("x1", "x2", "e_omega1", "e_omega2")) -> dict:
        aux_key = "H" if self.condition == "polytopic" else "G"
        return {
            "kind": f"single ellipsoid z'X^-1 z <= 1 in z = ({', '.join(kind_names)}), "
                    f"{self.condition} saturation condition",
            "condition": self.condition,
            "certified": self.ok,
            "status": self.status,
            "levels": [1.0] if self.X is not None else None,
            "X": None if self.X is None else self.X.tolist(),
            "P_x": None if self.X is None else self.P_x.tolist(),
            aux_key: self.aux,
            "sector_multipliers": self.multipliers if self.condition == "sector" else None,
            "beta": self.beta,
            "alpha": self.alpha,
            "d0_bound_Nm": self.d0_bound,
            "network_bound_Nm": self.network_bound,
            "network_bound_on_set_Nm": self.network_bound_on_set,
            "f_bound_Nm": self.f_bound,
            "feedback_budget_Nm": self.budget,
            "x_range": list(self.x_range),
            "min_margin": min(self.margins.values()) if self.margins else None,
            "failing": self.failing,
            "detail": self.detail,
        }


def s_bar(X: np.ndarray, P1: np.ndarray, system: MJSystem) -> float:
    """sup over ε(X⁻¹, 1) of |xᵀ P1i B_i|, max over modes: √(cᵢᵀ X_xx cᵢ), cᵢ = P1i B_i."""
    n = system.n
    Xx = symmetrize(np.asarray(X)[:n, :n])
    best = 0.0
    for i, m in enumerate(system.modes):
        c = np.asarray(P1[i]) @ m.B[:, 0]
        best = max(best, math.sqrt(max(float(c @ Xx @ c), 0.0)))
    return best


class _Problem:
    """One compiled set problem (α, ρ − c̄, 1/w̄² as parameters): solve many times."""

    def __init__(self, spec: SetSpec, K: np.ndarray | None, points: np.ndarray,
                 extra_blocks: Any = None, hard: Any = (), eps: float = EPSILON) -> None:
        self.spec = spec
        self.points = points
        self.v, self.extra = make_vars(spec, K)
        self.alpha = cp.Parameter(nonneg=True, name="alpha")
        self.budget_sq = cp.Parameter(nonneg=True, name="budget_sq")
        self.inv_wsq = {k: cp.Parameter(nonneg=True, name=f"inv_wsq_{k.replace(' ', '_')}")
                        for k in ("matched residual", "d2", "d1")}
        self.extra_blocks = extra_blocks
        blocks = set_blocks(spec, self.v, self.alpha, self.budget_sq, self.inv_wsq, points)
        if extra_blocks is not None:
            blocks = blocks + extra_blocks(self.extra)
        self.blocks = blocks
        if callable(hard):
            hard = hard(self.extra)
        self.prob = cp.Problem(cp.Maximize(self.v.beta), [*to_constraints(blocks, eps), *hard])

    def run(self, alpha: float, budget: float, wb: dict[str, float], solver: str) -> str:
        self.alpha.value = alpha
        self.budget_sq.value = budget**2
        for k, p in self.inv_wsq.items():
            p.value = 1.0 / max(wb[k], 1e-9) ** 2
        return solve(self.prob, solver).status


def _numeric(v: SetVars, K: np.ndarray | None, spec: SetSpec, extra: dict) -> SetVars:
    sy = spec.system
    X = symmetrize(_val(v.X))
    if K is None:
        n = sy.n
        Kx = np.vstack([np.linalg.solve(X[:n, :n], _val(r).T).T for r in extra["R"]])
    else:
        Kx = K
    KV = [np.hstack([Kx[i : i + 1], sy.modes[i].V]) @ X for i in range(sy.s)]
    return SetVars(X=X, KV=KV, Y=[np.asarray(_val(y)).reshape(1, -1) for y in v.Y],
                   S=[_val(s) for s in v.S], mu=[_val(m) for m in v.mu],
                   aw=[[_val(a) for a in row] for row in v.aw], beta=_val(v.beta))


def _solve_set(spec: SetSpec, K: np.ndarray | None, law: compensation.NetworkLaw,
               P1_of: Any, points: np.ndarray, *, eps: float, solver: str,
               alphas: Sequence[float], extra_blocks: Any = None,
               hard: Any = (), numeric_extra: Any = None
               ) -> tuple[SetResult, Any]:
    """Maximise β over the α grid and the network bound's fixed point. ``P1_of(values)``
    gives the adaptive law's P1 (s, n, n) for a solution (fixed, or from the synthesis)."""
    sy = spec.system
    rho = sy.torque_limit
    base = SetResult(ok=False, condition=spec.condition, status="not solved",
                     d0_bound=spec.d0_bar, f_bound=spec.f_bound, x_range=(spec.a, spec.b))
    if spec.d0_bar is None:
        base.detail = "no bound on d0 (the exosystem input is persistent): no certified set"
        return base, None
    if not math.isfinite(spec.f_bound):
        base.detail = "f has no known bound: no certified set"
        return base, None
    if law.uses_network and law.mu <= 0 and law.projection_bound is None:
        base.detail = ("the leakage-free law without projection has no bound on theta_hat: "
                       "no certified set")
        return base, None
    prob = _Problem(spec, K, points, extra_blocks, hard, eps)
    nbar = 0.05 * rho if law.uses_network else 0.0
    best: tuple[SetResult, Any] | None = None
    last = base
    for _ in range(NET_ITERATIONS):
        budget = rho - spec.d0_bar - nbar - 0.0
        if budget <= 0:
            last.detail = (f"the compensation bound {spec.d0_bar + nbar:.4g} N*m leaves no "
                           f"saturation budget of rho = {rho:g} N*m")
            break
        wb = channel_bounds(spec, nbar)
        cand: tuple[float, float, Any] | None = None
        for a in alphas:
            st = prob.run(a, budget, wb, solver)
            if st in ("optimal", "optimal_inaccurate") and prob.v.beta.value is not None:
                b = float(prob.v.beta.value)
                if cand is None or b > cand[0]:
                    cand = (b, a, _numeric(prob.v, K, spec, prob.extra),
                            numeric_extra(prob.extra) if numeric_extra else None, st)
        if cand is None:
            last = SetResult(ok=False, condition=spec.condition, status="infeasible",
                             d0_bound=spec.d0_bar, network_bound=nbar, f_bound=spec.f_bound,
                             budget=budget, x_range=(spec.a, spec.b),
                             detail="the set conditions are infeasible at every alpha tried")
            break
        beta, a, nv, ne, st = cand
        P1 = P1_of(nv, ne)
        need = compensation.network_bound(law, s_bar(nv.X, P1, sy)) or 0.0
        blocks = set_blocks(spec, nv, a, budget**2,
                            {k: 1.0 / max(w, 1e-9) ** 2 for k, w in wb.items()}, points)
        if extra_blocks is not None and ne is not None:
            blocks = blocks + extra_blocks(ne)
        chk = recheck(blocks)
        failing = list(chk.failing)
        if need > nbar * (1 + 1e-9) + 1e-12:
            failing.append(f"network bound on the set {need:.4g} N*m > assumed {nbar:.4g} N*m")
        res = SetResult(
            ok=(st == "optimal" and not failing), condition=spec.condition, status=st,
            X=nv.X, beta=beta, alpha=a, d0_bound=spec.d0_bar, network_bound=nbar,
            network_bound_on_set=need, f_bound=spec.f_bound, budget=budget,
            margins=chk.margins, failing=failing, x_range=(spec.a, spec.b),
            aux=[(np.linalg.solve(nv.X, y.T).T)[0].tolist() for y in nv.Y],
            multipliers=[1.0 / float(s) for s in nv.S] if nv.S else [])
        if res.ok and (best is None or beta > best[0].beta):
            best = (res, ne)
        last = res
        if not law.uses_network:
            break
        if res.ok and need > 0.9 * nbar:
            break  # consistent and tight enough
        nbar = max(need * 1.05, 1e-6)
    if best is not None:
        return best
    return last, None


def analyse(spec: SetSpec, K: np.ndarray, law: compensation.NetworkLaw, P1: np.ndarray,
            points: np.ndarray, *, eps: float = EPSILON, solver: str = "clarabel",
            alphas: Sequence[float] = ALPHAS) -> SetResult:
    """The largest certified set along ``points`` (rows of z) for fixed gains K_i (and the
    spec's L): the H_i (or G_i, T_i), X and the level free."""
    res, _ = _solve_set(spec, np.asarray(K, dtype=float), law, lambda nv, ne: P1,
                        np.atleast_2d(points), eps=eps, solver=solver, alphas=alphas)
    return res


def initial_point(system: MJSystem, x0: np.ndarray | None = None) -> np.ndarray:
    """z(0) = (x(0), e_ω(0)) with ω̂(0) = 0 (v0 = L x0, the controller's start): e_ω(0) = ω(0)."""
    x = system.x0 if x0 is None else np.asarray(x0, dtype=float)
    return np.concatenate([x, system.omega0])


