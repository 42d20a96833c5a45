"""Independent check of a gain set (K_i, L) against the paper's conditions.

For any controller file — the paper's printed gains included — report per mode the eigenvalues
of A_i + B_i K_i and of W_i + L B_i V_i (the observer-error matrix of §2), and whether the
conditions of Theorem 4 (44–46) and Theorem 2 (33–35) can be met **with the gains fixed**.
With K_i and L given, R1i = K_i X1i is linear in X1i and R2 = P2 L is linear in P2, so the
remaining problem in (X1i, S_i, P2[, τ_i, μ, Q]) is again an LMI: the same block builders as
the synthesis are used, with the same ε margins and the same numpy re-check.

- Theorem 4: feasibility at the claimed γ (the file's ``gamma``, else 1), and the smallest
  certified γ (γ² minimised; ``None`` when no γ works).
- Theorem 2: with the file's μ and Q when it uses the ``theorem2`` law with μ > 0 (a matrix Q
  enters through λmax(Q), the θ block being decoupled), otherwise μ, Q free; λ, q, μ_i given.

A Hurwitz observer matrix in every mode is necessary for both theorems (Ψ_i ≺ 0 contains
He(P2 (W_i + L B_i V_i)) ≺ 0), and a Hurwitz A_i + B_i K_i for Theorem 2 and 4 alike.

Verdicts: ``certified`` (the claimed theorem holds with these gains), ``weaker`` (Theorem 4
holds only for a γ larger than claimed), ``rejected`` (the claimed theorem cannot be met).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cvxpy as cp
import numpy as np

from arm_testbed.control.params import LAWS
from arm_testbed.errors import InputError
from arm_testbed.model.config import Table, load_toml
from arm_testbed.model.system import MJSystem
from arm_testbed.synthesis import theorem2, theorem4
from arm_testbed.synthesis.lmi import (
    EPSILON,
    SynthesisResult,
    hurwitz_report,
    make_vars,
)
from arm_testbed.synthesis.lmi_solve import run_synthesis


@dataclass(frozen=True)
class GainFile:
    """The parts of a controller file the checker needs (read leniently: K and L only need
    the right shapes; the rest of the file is :func:`load_controller`'s business)."""

    path: Path
    K: np.ndarray  # (s, n)
    L: np.ndarray  # (r, n)
    gamma: float | None
    law: str  # theorem4 | theorem2
    scenario: str
    mu: float  # σ-modification (0 for theorem4)
    Q_max: float | None  # λmax(Q)


def read_gain_file(path: Path, system: MJSystem | None = None) -> GainFile:
    src = str(path)
    if not Path(path).exists():
        raise InputError(src, None, "controller file not found")
    root = Table(load_toml(Path(path)), src)
    c = root.table("controller", required=True)
    law = c.str("adaptive_law", "theorem4", choices=LAWS)
    scen = c.str("scenario", "")
    g = root.table("gains", required=True)
    if system is None:
        K = g.array("K", (None, None))
        L = g.array("L", (None, K.shape[1]))
    else:
        K = g.array("K", (system.s, system.n))
        L = g.array("L", (system.r, system.n))
    gamma = g.optional_float("gamma", positive=True)
    a = root.table("adaptation")
    mu = a.float("mu", 0.0, nonnegative=True)
    raw_q = a.data.get("Q", 1.0)
    if isinstance(raw_q, list):
        Qm = a.array("Q", (None, None))
        q_max = float(np.linalg.eigvalsh(0.5 * (Qm + Qm.T)).max())
    else:
        q_max = a.float("Q", 1.0, positive=True)
    return GainFile(Path(path), K, L, gamma, law, scen, mu, q_max)


@dataclass
class Outcome:
    """One analysis LMI with the gains fixed."""

    name: str
    status: str
    feasible: bool  # optimal and the numpy re-check passed
    gamma: float | None = None
    min_margin: float | None = None
    failing: list[str] = field(default_factory=list)
    detail: str = ""
    params: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def of(cls, name: str, r: SynthesisResult, **params: Any) -> Outcome:
        return cls(name=name, status=r.status, feasible=r.ok,
                   gamma=r.gamma if r.ok else None, min_margin=r.min_margin,
                   failing=list(r.failing), detail=r.detail, params=params)

    def as_dict(self) -> dict[str, Any]:
        return dict(status=self.status, feasible=self.feasible, gamma=self.gamma,
                    min_margin=self.min_margin, failing=self.failing, detail=self.detail,
                    **self.params)


def analyse_theorem4(system: MJSystem, K: np.ndarray, L: np.ndarray | None, *,
                     gamma: float | None, mu_i: Sequence[float], eps: float = EPSILON,
                     solver: str = "clarabel") -> SynthesisResult:
    """Theorem 4 with K, L fixed: feasibility at ``gamma``, or min γ² when ``gamma`` is None.
    ``L=None`` leaves L free (R2 a variable): is K alone compatible with Theorem 4?"""
    gsq: Any = cp.Variable(nonneg=True, name="gamma_sq") if gamma is None else float(gamma) ** 2
    objective = cp.Minimize(gsq) if gamma is None else cp.Minimize(0)
    v = make_vars(system, K=K, L=L, gamma_sq=gsq)
    mu = list(mu_i)
    if L is None:
        return run_synthesis(
            system, theorem=4, v=v, build=lambda w: theorem4.blocks(system, w, w.gamma_sq, mu),
            objective=objective, eps=eps, solver=solver, max_gain=None, max_observer_gain=None,
            mu_i=mu,
        )
    return run_synthesis(
        system, theorem=4, v=v, build=lambda w: theorem4.blocks(system, w, w.gamma_sq, mu),
        objective=objective, eps=eps, solver=solver, max_gain=None, max_observer_gain=None,
        fixed=(K, L), mu_i=mu,
    )


def analyse_theorem2(system: MJSystem, K: np.ndarray, L: np.ndarray, *, lam: float, q: float,
                     mu_i: Sequence[float], mu: float | None = None, Q: float | None = None,
                     eps: float = EPSILON, solver: str = "clarabel") -> SynthesisResult:
    """Theorem 2 with K, L (and optionally μ, Q) fixed."""
    v = make_vars(system, K=K, L=L, theorem2=True)
    if mu is not None:
        v.mu = float(mu)
    if Q is not None:
        v.Q = float(Q)
    m = list(mu_i)
    return run_synthesis(
        system, theorem=2, v=v, build=lambda w: theorem2.blocks(system, w, m, lam, q),
        objective=cp.Minimize(0), eps=eps, solver=solver, max_gain=None,
        max_observer_gain=None, fixed=(K, L), mu_i=m, lam=lam, q=q,
    )


@dataclass
class GainCheck:
    path: str
    claimed_theorem: int
    claimed_gamma: float
    K: np.ndarray
    L: np.ndarray
    closed_loop_eig: list[np.ndarray]
    observer_eig: list[np.ndarray]
    closed_loop_hurwitz: list[bool]
    observer_hurwitz: list[bool]
    theorem4: Outcome  # at the claimed γ
    theorem4_min: Outcome  # γ² minimised
    theorem2: Outcome
    verdict: str
    reasons: list[str]
    # probes beyond the claim: K with L re-synthesized; the file's L with its sign flipped
    gamma_with_L_free: float | None = None
    negated_L_observer_hurwitz: list[bool] = field(default_factory=list)
    negated_L_certified_gamma: float | None = None
    # certified ellipsoids ε(P1i, c_i) (see arm_testbed.synthesis.ellipsoid); None without P1
    certified_levels: list[float] | None = None
    x0_in_certified_set: bool | None = None
    # the saturation-aware set (arm_testbed.synthesis.invariant_set); None when not analysed
    x0_in_linear_region: bool | None = None
    certified_set: dict[str, Any] | None = None
    compensation_bound_Nm: float | None = None
    certificate: str | None = None

    @property
    def observer_decay(self) -> float:
        """−max over modes of the largest real part of eig(W_i + L B_i V_i), 1/s."""
        return -max(float(e.real.max()) for e in self.observer_eig)

    @property
    def closed_loop_decay(self) -> float:
        """−max over modes of the largest real part of eig(A_i + B_i K_i), 1/s."""
        return -max(float(e.real.max()) for e in self.closed_loop_eig)

    @property
    def certified_gamma(self) -> float | None:
        return self.theorem4_min.gamma if self.theorem4_min.feasible else None

    def as_dict(self) -> dict[str, Any]:
        def eig(e: np.ndarray) -> list[list[float]]:
            return [[float(z.real), float(z.imag)] for z in e]

        return dict(
            file=self.path,
            verdict=self.verdict,
            reasons=self.reasons,
            claimed_theorem=self.claimed_theorem,
            claimed_gamma=self.claimed_gamma,
            observer_hurwitz=self.observer_hurwitz,
            closed_loop_hurwitz=self.closed_loop_hurwitz,
            certified_gamma=self.certified_gamma,
            observer_decay=self.observer_decay,
            closed_loop_decay=self.closed_loop_decay,
            certified_levels=self.certified_levels,
            x0_in_certified_set=self.x0_in_certified_set,
            x0_in_linear_region=self.x0_in_linear_region,
            certified_set=self.certified_set,
            compensation_bound_Nm=self.compensation_bound_Nm,
            certificate=self.certificate,
            observer_eigenvalues=[eig(e) for e in self.observer_eig],
            closed_loop_eigenvalues=[eig(e) for e in self.closed_loop_eig],
            K=self.K.tolist(),
            L=self.L.tolist(),
            theorem4_at_claimed_gamma=self.theorem4.as_dict(),
            theorem4_min_gamma=self.theorem4_min.as_dict(),
            theorem2=self.theorem2.as_dict(),
            probes=dict(
                gamma_with_L_free=self.gamma_with_L_free,
                negated_L=dict(observer_hurwitz=self.negated_L_observer_hurwitz,
                               certified_gamma=self.negated_L_certified_gamma),
            ),
        )


def _modes(flags: Sequence[bool]) -> str:
    return ", ".join(str(i + 1) for i, ok in enumerate(flags) if not ok)


def _gamma(r: SynthesisResult) -> float | None:
    return r.gamma if r.ok else None


def check(system: MJSystem, gf: GainFile, *, mu_i: Sequence[float], lam: float = theorem2.LAMBDA,
          q: float = theorem2.Q_DECAY, eps: float = EPSILON, solver: str = "clarabel",
          probes: bool = True, P1: np.ndarray | None = None, params: Any = None,
          disturbances: Any = None, condition: str = "polytopic") -> GainCheck:
    """Every check of the module docstring, and a verdict on the file's claim.

    With ``probes``, two diagnostics that do not enter the verdict: the smallest γ of
    Theorem 4 with K fixed and L free (is K alone compatible?), and the Hurwitz test and
    certified γ of the file's L with its sign flipped (a different observer sign convention,
    e.g. ω̂ = v + L x, would print −L). With ``P1`` (s, n, n) also the certified ellipsoid
    levels and whether the scenario's x(0) lies in its initial mode's ellipsoid. With the
    loaded ``params`` and the scenario's ``disturbances`` also the saturation-aware set of
    :mod:`arm_testbed.synthesis.invariant_set` (``condition`` polytopic | sector), the largest
    along z(0) = (x(0), ω(0)); ``x0_in_certified_set`` is then true when z(0) lies in it (or
    x(0) in the linear region, ``x0_in_linear_region``)."""
    K, L = gf.K, gf.L
    h = hurwitz_report(system, K, L)
    claimed_theorem = 2 if gf.law == "theorem2" else 4
    claimed_gamma = gf.gamma if gf.gamma is not None else 1.0
    t4 = Outcome.of("theorem4", analyse_theorem4(system, K, L, gamma=claimed_gamma, mu_i=mu_i,
                                                 eps=eps, solver=solver), mu_i=list(mu_i))
    t4min = Outcome.of("theorem4_min", analyse_theorem4(system, K, L, gamma=None, mu_i=mu_i,
                                                        eps=eps, solver=solver))
    fix = gf.law == "theorem2" and gf.mu > 0
    t2 = Outcome.of(
        "theorem2",
        analyse_theorem2(system, K, L, lam=lam, q=q, mu_i=mu_i, mu=gf.mu if fix else None,
                         Q=gf.Q_max if fix else None, eps=eps, solver=solver),
        lam=lam, q=q, mu_i=list(mu_i), mu=gf.mu if fix else None, Q=gf.Q_max if fix else None,
    )
    reasons: list[str] = []
    if not all(h["observer_hurwitz"]):
        reasons.append(f"observer W_i + L B_i V_i not Hurwitz in mode(s) "
                       f"{_modes(h['observer_hurwitz'])}")
    if not all(h["closed_loop_hurwitz"]):
        reasons.append(f"A_i + B_i K_i not Hurwitz in mode(s) {_modes(h['closed_loop_hurwitz'])}")
    if claimed_theorem == 4:
        if t4.feasible:
            verdict = "certified"
            reasons.append(f"Theorem 4 LMIs (44)-(46) feasible at gamma = {claimed_gamma:g} "
                           "with these gains")
        elif t4min.feasible:
            verdict = "weaker"
            reasons.append(f"Theorem 4 holds only for gamma >= {t4min.gamma:.4g} "
                           f"(claimed {claimed_gamma:g})")
        else:
            verdict = "rejected"
            reasons.append(f"Theorem 4 LMIs infeasible with these gains for every gamma "
                           f"(solver status {t4min.status})")
    else:
        if t2.feasible:
            verdict = "certified"
            reasons.append(f"Theorem 2 LMIs (33)-(35) feasible with these gains "
                           f"(lambda = {lam:g}, q = {q:g})")
        else:
            verdict = "rejected"
            reasons.append(f"Theorem 2 LMIs infeasible with these gains (lambda = {lam:g}, "
                           f"q = {q:g}; solver status {t2.status})")
    extra = _certified_sets(system, K, L, P1, params, disturbances, condition, eps, solver)
    if probes:
        extra["gamma_with_L_free"] = _gamma(
            analyse_theorem4(system, K, None, gamma=None, mu_i=mu_i, eps=eps, solver=solver))
        extra["negated_L_observer_hurwitz"] = hurwitz_report(system, K, -L)["observer_hurwitz"]
        extra["negated_L_certified_gamma"] = _gamma(
            analyse_theorem4(system, K, -L, gamma=None, mu_i=mu_i, eps=eps, solver=solver))
    return GainCheck(
        **extra,
        path=str(gf.path), claimed_theorem=claimed_theorem, claimed_gamma=claimed_gamma,
        K=K, L=L, closed_loop_eig=h["closed_loop_eig"], observer_eig=h["observer_eig"],
        closed_loop_hurwitz=h["closed_loop_hurwitz"], observer_hurwitz=h["observer_hurwitz"],
        theorem4=t4, theorem4_min=t4min, theorem2=t2, verdict=verdict, reasons=reasons,
    )


def _certified_sets(system: MJSystem, K: np.ndarray, L: np.ndarray, P1, params, disturbances,
                    condition: str, eps: float, solver: str) -> dict[str, Any]:
    """The certified ellipsoid levels of ``P1`` (the linear region) and, with the loaded
    ``params`` and ``disturbances``, the saturation-aware set and whether z(0) lies in it."""
    extra: dict[str, Any] = {}
    if P1 is not None:
        from arm_testbed.synthesis import ellipsoid

        lv = ellipsoid.levels(K, P1, system.torque_limit)
        extra["certified_levels"] = [float(c) for c in lv]
        extra["x0_in_certified_set"] = bool(
            ellipsoid.inside(system.x0, system.initial_mode, P1, lv))
        extra["x0_in_linear_region"] = extra["x0_in_certified_set"]
    if params is not None and disturbances is not None and params.uses_observer:
        from arm_testbed.synthesis import compensation, invariant_set

        spec = invariant_set.spec_of(system, disturbances, L, params.observer_input, condition)
        z0 = invariant_set.initial_point(system)
        sr = invariant_set.analyse(spec, K, compensation.law_of(params), params.P1, z0,
                                   eps=eps, solver=solver)
        extra["certified_set"] = sr.as_dict()
        extra["compensation_bound_Nm"] = sr.compensation_bound
        extra["certificate"] = invariant_set.CERTIFICATE if sr.ok else None
        inside = sr.ok and sr.contains(z0)
        extra["x0_in_certified_set"] = bool(inside or extra.get("x0_in_certified_set"))
    return extra
